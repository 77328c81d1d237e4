"""Many clips through ``process`` at once: what ``stream-cari batch`` plans, runs and reports.

:func:`find_clips` turns a folder (searched recursively) or a text list of
paths into :class:`BatchClip` records, each with its output under the output
folder in the input's own relative layout. :func:`run_clip` is one clip's
work, in whatever process an engine (:mod:`stream_cari.batch_engines`) gives
it: the same job as ``stream-cari process`` with a manifest beside its output
that records what the output was made from (:func:`manifest_for`), so that a
rerun skips what is up to date (:func:`up_to_date`) and redoes the rest.
:func:`run_batch` drives an engine over the clips and gathers the report.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

from stream_cari import __version__
from stream_cari.errors import InputError, OutputError
from stream_cari.io.atomic import remove_temporaries
from stream_cari.io.image_sinks import IMAGE_SUFFIXES as WRITABLE_IMAGE_SUFFIXES
from stream_cari.io.image_sources import IMAGE_SUFFIXES
from stream_cari.io.video_source import VIDEO_INPUT_SUFFIXES, media_duration_s
from stream_cari.job_driver import Progress, check_frame_count, write_json_atomic
from stream_cari.jobs import run_process
from stream_cari.pipeline import PipelineConfig

#: What is written beside each output: ``clip.mp4`` → ``clip.mp4.stream-cari.json``.
MANIFEST_SUFFIX = ".stream-cari.json"
#: Every video becomes an MP4 (H.264, its index first, ready for the web).
VIDEO_OUTPUT_SUFFIX = ".mp4"
#: A picture keeps its format where one can be written, else becomes a PNG.
IMAGE_OUTPUT_SUFFIX = ".png"
#: The states a clip ends a batch in.
STATUSES = ("done", "skipped", "failed", "interrupted")


@dataclass(frozen=True)
class BatchClip:
    """One input of a batch and where its caricature goes.

    Attributes
    ----------
    index : int
        Its place in the batch (the report's order).
    input, output : Path
        Absolute paths, so that a worker in another folder or on another
        machine (sharing the file system) finds them.
    name : str
        The input's path under the batch's input folder, for messages.
    duration_s : float
        How long the file says it lasts (0 for a picture or where unknown):
        the longest clips start first.
    """

    index: int
    input: Path
    output: Path
    name: str
    duration_s: float = 0.0


@dataclass(frozen=True)
class BatchOptions:
    """What every clip of a batch is processed with: ``process``'s options."""

    config: PipelineConfig = field(default_factory=PipelineConfig)
    max_frames: int | None = None

    def __post_init__(self) -> None:
        check_frame_count("max_frames", self.max_frames)

    def as_json(self) -> dict:
        """The options as the manifest records them (JSON types only, keys sorted)."""
        return json.loads(json.dumps({"config": asdict(self.config), "max_frames": self.max_frames},
                                     sort_keys=True, default=str))


def _is_inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _listed_paths(list_file: Path) -> list[Path]:
    """The paths a text list names, one a line (blank lines and ``#`` comments skipped), relative ones
    from the list's own folder."""
    try:
        lines = list_file.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"batch input {list_file}: neither a folder nor a text list of paths (not UTF-8 text)") \
            from None
    except OSError as exc:
        raise InputError(f"batch input {list_file}: cannot be read ({exc.strerror or exc})") from None
    paths = []
    for number, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        path = Path(os.path.abspath(list_file.parent / text))
        if not path.is_file():
            what = "a folder (list its files)" if path.is_dir() else "not a file"
            raise InputError(f"batch input {list_file}, line {number}: {text} is {what}")
        paths.append(path)
    if not paths:
        raise InputError(f"batch input {list_file}: the list names no file")
    return paths


def _found_paths(folder: Path) -> list[Path]:
    """The videos and pictures under ``folder`` and its subfolders, hidden ones (a writer's temporary
    files among them) left out, in name order."""
    media = VIDEO_INPUT_SUFFIXES | IMAGE_SUFFIXES
    found = []
    for root, folders, files in os.walk(folder):
        folders[:] = sorted(name for name in folders if not name.startswith("."))
        found.extend(Path(root) / name for name in sorted(files)
                     if not name.startswith(".") and Path(name).suffix.lower() in media)
    if not found:
        raise InputError(f"batch input {folder}: no videos or pictures found in it or its subfolders "
                         f"({', '.join(sorted(media))})")
    return sorted(found)


def output_name(relative: Path) -> Path:
    """The output's path under the output folder for an input at ``relative`` under the input folder."""
    suffix = relative.suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return relative if suffix in WRITABLE_IMAGE_SUFFIXES else relative.with_suffix(IMAGE_OUTPUT_SUFFIX)
    return relative.with_suffix(VIDEO_OUTPUT_SUFFIX)


def find_clips(inputs: str | Path, out_dir: str | Path) -> list[BatchClip]:
    """The clips of a batch: each video and picture of ``inputs`` with its output under ``out_dir``.

    Parameters
    ----------
    inputs : str or Path
        A folder, searched recursively (outputs keep its layout), or a text
        file listing paths (outputs keep their layout under the folder the
        listed files have in common).
    out_dir : str or Path
        The output folder; it need not exist yet. It may not lie inside an
        input folder: a later batch would take its outputs for inputs.

    Returns
    -------
    list of BatchClip
        In the input's order.

    Raises
    ------
    InputError
        A missing input, an empty folder or list, a listed path that is not
        a file, an output folder inside the input folder, or two inputs that
        would be written to one output.
    OutputError
        ``out_dir`` is a file.
    """
    # Absolute but not resolved: a linked file keeps its place in the folder's layout.
    inputs, out_dir = Path(inputs), Path(os.path.abspath(out_dir))
    if not inputs.exists():
        raise InputError(f"batch input {inputs}: no such folder or list file")
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"batch output {out_dir}: is a file, not a folder")
    if inputs.is_dir():
        root = Path(os.path.abspath(inputs))
        if _is_inside(out_dir.resolve(), root.resolve()):
            raise InputError(f"batch output {out_dir}: is inside the input folder {root}; a batch would take its "
                             f"outputs for inputs: choose an output folder outside it")
        paths = _found_paths(root)
    else:
        paths = _listed_paths(inputs)
        root = Path(os.path.commonpath([path.parent for path in paths]))
    clips, written_by = [], {}
    for index, path in enumerate(paths):
        relative = path.relative_to(root)
        output = out_dir / output_name(relative)
        if output in written_by:
            raise InputError(f"batch input {inputs}: {written_by[output]} and {relative} would both be written to "
                             f"{output}; rename one")
        written_by[output] = relative
        duration = media_duration_s(path) if path.suffix.lower() not in IMAGE_SUFFIXES else 0.0
        clips.append(BatchClip(index, path, output, str(relative), duration))
    return clips


def manifest_path(output: Path) -> Path:
    return output.with_name(output.name + MANIFEST_SUFFIX)


def _file_stamp(path: Path) -> dict:
    status = path.stat()
    return {"size": status.st_size, "mtime_ns": status.st_mtime_ns}


def manifest_for(clip: BatchClip, options: BatchOptions, complete: bool) -> dict:
    """What an output was (``complete``) or is being made from: the input's and the background picture's
    size and time, the options, the version; a complete one adds the output's own size and time, so an
    output replaced or cut short since is redone too."""
    background = options.config.render.background_image
    record = {"written_by": "stream-cari batch", "version": __version__, "input": str(clip.input),
              "input_file": _file_stamp(clip.input),
              "background_file": _file_stamp(Path(background)) if background else None,
              "options": options.as_json(), "complete": complete}
    if complete:
        record["output_file"] = _file_stamp(clip.output)
    return record


def _read_manifest(output: Path) -> dict | None:
    try:
        record = json.loads(manifest_path(output).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and record.get("written_by") == "stream-cari batch" else None


def up_to_date(clip: BatchClip, options: BatchOptions) -> bool:
    """Whether ``clip``'s output exists, complete, made by this version from the same input and options."""
    if not clip.output.is_file():
        return False
    try:
        return _read_manifest(clip.output) == manifest_for(clip, options, complete=True)
    except OSError:  # the input or background went since the batch was planned: the clip's job will say so
        return False


def run_clip(clip: BatchClip, options: BatchOptions, progress: Progress | None = None) -> dict:
    """Process one clip as ``stream-cari process`` would; the manifest beside its output says what it is.

    The manifest says "being made" before the job starts and "complete" once
    the output is in place, so an output left by a run killed in between is
    known as a batch's and redone. A file under the output's name that no
    batch made is never replaced. What a killed earlier run left under
    temporary names is removed first.

    Returns
    -------
    dict
        The job's report (:meth:`~stream_cari.job_driver.JobReport.summary`).

    Raises
    ------
    InputError, OutputError, RenderError
        As ``process`` raises them; the output is not replaced.
    """
    clip.output.parent.mkdir(parents=True, exist_ok=True)
    manifest = manifest_path(clip.output)
    for path in (clip.output, manifest):
        remove_temporaries(path)
    if clip.output.exists() and _read_manifest(clip.output) is None:
        raise OutputError(f"output {clip.output}: exists and no batch made it (there is no {manifest.name} beside "
                          f"it); move it away or choose another output folder: it is never replaced")
    write_json_atomic(manifest, manifest_for(clip, options, complete=False))
    try:
        report = run_process(clip.input, output_path=clip.output, config=options.config,
                             max_frames=options.max_frames, progress=progress)
    except BaseException:
        if not clip.output.exists():  # nothing of this clip's is left to own
            manifest.unlink(missing_ok=True)
        raise
    write_json_atomic(manifest, manifest_for(clip, options, complete=True))
    return report.summary()


@dataclass
class ClipResult:
    """How one clip of a batch ended: ``status`` one of :data:`STATUSES`; ``report`` the job's summary
    when it ran to its end; ``error`` the reason it failed."""

    clip: BatchClip
    status: str
    report: dict | None = None
    error: str | None = None
    wall_s: float = 0.0

    def as_json(self) -> dict:
        report = self.report or {}
        return {"input": str(self.clip.input), "output": str(self.clip.output), "status": self.status,
                "error": self.error, "frames_in": report.get("frames_in", 0), "frames_out": report.get("frames_out", 0),
                "frames_with_face": report.get("frames_with_face", 0), "fps": report.get("fps", 0.0),
                "warnings": report.get("warnings", []), "wall_s": self.wall_s}


#: Per running clip (by index): frames done and frames expected (0 when not known yet).
FrameCounts = dict[int, tuple[int, int]]


class Engine(Protocol):
    """Runs clips somewhere: :class:`~stream_cari.batch_engines.LocalPool` or
    :class:`~stream_cari.batch_engines.RayCluster`."""

    name: str
    workers: int
    address: str | None

    def run(self, clips: list[BatchClip], options: BatchOptions,
            on_frames: Callable[[FrameCounts], None]) -> Iterator[ClipResult]:
        """Each clip's result as it ends; ``on_frames`` is called now and then with the running clips'
        frame counts. Closing the iterator early stops the clips still running."""


@dataclass
class BatchReport:
    """The whole batch: each clip's result in the input's order, the engine, the time it took."""

    engine: str
    workers: int
    address: str | None = None
    results: list[ClipResult] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def failed(self) -> list[ClipResult]:
        return [result for result in self.results if result.status == "failed"]

    def summary(self) -> dict:
        """JSON-ready: per clip, the totals, the engine and its workers."""
        clips = [result.as_json() for result in sorted(self.results, key=lambda result: result.clip.index)]
        frames_in = sum(clip["frames_in"] for clip in clips)
        totals = {"clips": len(clips), **{status: sum(clip["status"] == status for clip in clips) for status in STATUSES},
                  "frames_in": frames_in, "frames_out": sum(clip["frames_out"] for clip in clips),
                  "frames_with_face": sum(clip["frames_with_face"] for clip in clips),
                  "fps": frames_in / self.wall_s if self.wall_s > 0 else 0.0, "wall_s": self.wall_s}
        return {"engine": self.engine, "workers": self.workers, "address": self.address, "clips": clips,
                "totals": totals}


@dataclass
class BatchProgress:
    """What the batch has done so far, for a progress display.

    ``video_s_done`` counts the seconds of video processed (running clips
    in proportion to their frames), ``video_s_total`` those of every clip
    to run: their ratio to the time taken gives the time left.
    """

    clips_total: int
    clips_ended: int = 0
    frames_done: int = 0
    video_s_done: float = 0.0
    video_s_total: float = 0.0
    elapsed_s: float = 0.0

    @property
    def fps(self) -> float:
        """Frames a second, summed over the workers."""
        return self.frames_done / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def seconds_left(self) -> float | None:
        if self.video_s_done <= 0 or self.elapsed_s <= 0:
            return None
        return max(0.0, self.video_s_total - self.video_s_done) * self.elapsed_s / self.video_s_done


def run_batch(clips: list[BatchClip], options: BatchOptions, engine: Engine,
              on_progress: Callable[[BatchProgress], None] | None = None,
              on_result: Callable[[ClipResult], None] | None = None) -> BatchReport:
    """Every clip of ``clips`` through ``engine``, skipping those whose output is up to date.

    A clip that fails (its input, a worker that dies) fails alone: the rest
    go on and the report lists it with its error. The longest clips start
    first, so that no worker is left waiting on one long clip at the end.

    Parameters
    ----------
    clips : list of BatchClip
        From :func:`find_clips`.
    options : BatchOptions
    engine : Engine
    on_progress : callable, optional
        Called with a :class:`BatchProgress` as frames are done.
    on_result : callable, optional
        Called with each clip's :class:`ClipResult` as it ends (skipped ones
        first).

    Returns
    -------
    BatchReport
        Interrupted (Ctrl-C), it is not returned: the clips still running
        drop their outputs and :class:`KeyboardInterrupt` goes on.
    """
    started = time.perf_counter()
    report = BatchReport(engine=engine.name, workers=engine.workers, address=engine.address)
    to_run = []
    for clip in clips:
        if up_to_date(clip, options):
            report.results.append(ClipResult(clip, "skipped"))
            if on_result is not None:
                on_result(report.results[-1])
        else:
            to_run.append(clip)
    progress = BatchProgress(clips_total=len(clips), clips_ended=len(report.results),
                             video_s_total=sum(_video_s(clip) for clip in to_run))
    ended_frames = ended_video_s = 0.0
    by_index = {clip.index: clip for clip in to_run}
    # The running clips' frame counts as the engine last gave them.
    running: FrameCounts = {}

    def show(counts: FrameCounts | None = None) -> None:
        if counts is not None:
            running.clear()
            running.update(counts)
        if on_progress is None:
            return
        progress.elapsed_s = time.perf_counter() - started
        progress.frames_done = int(ended_frames) + sum(done for done, _ in running.values())
        progress.video_s_done = ended_video_s + sum(
            _video_s(by_index[index]) * min(1.0, done / expected)
            for index, (done, expected) in running.items() if expected)
        on_progress(progress)

    longest_first = sorted(to_run, key=lambda clip: -clip.duration_s)
    results = engine.run(longest_first, options, show)
    try:
        for result in results:
            report.results.append(result)
            running.pop(result.clip.index, None)
            ended_frames += (result.report or {}).get("frames_in", 0)
            ended_video_s += _video_s(result.clip)
            progress.clips_ended += 1
            if on_result is not None:
                on_result(result)
            show()
    finally:
        results.close()
    report.wall_s = time.perf_counter() - started
    return report


def _video_s(clip: BatchClip) -> float:
    """A clip's share of the work, in seconds of video: a picture counts as a frame's worth."""
    return max(clip.duration_s, 1 / 30)
