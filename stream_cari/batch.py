"""Many clips through ``process`` at once: a batch's clips, their manifests, and what a worker runs.

:func:`find_clips` turns a folder (searched recursively) or a text list of
paths into :class:`BatchClip` records, each with its output under the output
folder in the input's own relative layout. :func:`run_task` is one task's
work, in whatever process an engine (:mod:`stream_cari.batch_engines`) gives
it: a whole clip (:func:`run_clip`, the same job as ``stream-cari process``)
with a manifest beside its output that records what the output was made from
(:func:`manifest_for`), so that a rerun skips what is up to date
(:func:`up_to_date`) and redoes the rest; or one segment of a long clip
(:mod:`stream_cari.batch_segments`). :mod:`stream_cari.batch_runner` drives
an engine over the tasks and gathers the report.
"""

from __future__ import annotations

import json
import os
import re
import stat
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

from stream_cari import __version__
from stream_cari.errors import InputError, OutputError
from stream_cari.io.atomic import Output, check_paths, lies_inside, remove_temporaries
from stream_cari.io.image_sinks import IMAGE_SUFFIXES as WRITABLE_IMAGE_SUFFIXES
from stream_cari.io.image_sources import IMAGE_SUFFIXES
from stream_cari.io.video_source import VIDEO_INPUT_SUFFIXES, media_span_s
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
    duration_s, start_s : float
        How long its picture lasts and where its time starts, as the file
        says (:func:`~stream_cari.io.video_source.media_span_s`; 0 for a
        picture or where unknown): the longest clips start first, and a long
        one's segments are cut by them.
    """

    index: int
    input: Path
    output: Path
    name: str
    duration_s: float = 0.0
    start_s: float = 0.0

    @property
    def video_s(self) -> float:
        """Its share of a batch's work, in seconds of video (a picture counts as a frame's worth)."""
        return max(self.duration_s, 1 / 30)


@dataclass(frozen=True)
class BatchOptions:
    """What every clip of a batch is processed with: ``process``'s options, and ``whole_clips`` to process
    a long clip whole rather than as segments at once (its output then the very file ``process`` writes)."""

    config: PipelineConfig = field(default_factory=PipelineConfig)
    max_frames: int | None = None
    whole_clips: bool = False

    def __post_init__(self) -> None:
        check_frame_count("max_frames", self.max_frames)

    def as_json(self) -> dict:
        """The options as the manifest records them (JSON types only, keys sorted)."""
        return json.loads(json.dumps({"config": asdict(self.config), "max_frames": self.max_frames,
                                      "whole_clips": self.whole_clips}, sort_keys=True, default=str))


def _listed_paths(list_file: Path) -> list[Path]:
    """The paths a text list names, one a line (blank lines and ``#`` comments skipped), relative ones
    from the list's own folder."""
    try:
        # A byte-order mark, as some editors write one, is no part of the first path.
        lines = list_file.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"batch input {list_file}: neither a folder nor a text list of paths (not UTF-8 text)") \
            from None
    except OSError as exc:
        raise InputError(f"batch input {list_file}: cannot be read ({exc.strerror or exc})") from None
    paths, lines_of = [], {}
    for number, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        path = Path(os.path.abspath(list_file.parent / text))
        if not path.is_file():
            what = ("does not exist" if not os.path.lexists(path) else "is a folder (list its files)" if path.is_dir()
                    else "is not a plain file")
            raise InputError(f"batch input {list_file}, line {number}: {text} {what}")
        if path.resolve() in lines_of:
            raise InputError(f"batch input {list_file}: lines {lines_of[path.resolve()]} and {number} name the same "
                             f"file, {text}")
        lines_of[path.resolve()] = number
        paths.append(path)
    if not paths:
        raise InputError(f"batch input {list_file}: the list names no file")
    return paths


def _is_special(path: Path) -> bool:
    """A pipe, socket or device (a link to one too): not a file a job can read twice."""
    try:
        return not stat.S_ISREG(os.stat(path).st_mode)
    except OSError:  # a link to nothing, a file gone: its job says what is wrong
        return False


def _found_paths(folder: Path) -> list[Path]:
    """The videos and pictures under ``folder`` and its subfolders, hidden ones (a writer's temporary
    files among them) left out, in name order."""
    media = VIDEO_INPUT_SUFFIXES | IMAGE_SUFFIXES
    found = []
    for root, folders, files in os.walk(folder):
        folders[:] = sorted(name for name in folders if not name.startswith("."))
        # Plain files only: reading a named pipe would wait for a writer.
        found.extend(Path(root) / name for name in sorted(files)
                     if not name.startswith(".") and Path(name).suffix.lower() in media
                     and not _is_special(Path(root) / name))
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
        if lies_inside(out_dir, root):
            raise InputError(f"batch output {out_dir}: is inside the input folder {root}; a batch would take its "
                             f"outputs for inputs: choose an output folder outside it")
        paths = _found_paths(root)
    else:
        paths = _listed_paths(inputs)
        root = Path(os.path.commonpath([path.parent for path in paths]))
        for path in paths:
            if lies_inside(path, out_dir):
                raise InputError(f"batch input {inputs}: lists {path}, which is inside the output folder {out_dir}; "
                                 f"a batch would write over its inputs: choose an output folder outside theirs")
    clips, written_by = [], {}
    for index, path in enumerate(paths):
        relative = path.relative_to(root)
        output = out_dir / output_name(relative)
        if output in written_by:
            raise InputError(f"batch input {inputs}: {written_by[output]} and {relative} would both be written to "
                             f"{output}; rename one")
        written_by[output] = relative
        start_s, duration_s = media_span_s(path) if path.suffix.lower() not in IMAGE_SUFFIXES else (0.0, 0.0)
        clips.append(BatchClip(index, path, output, str(relative), duration_s, start_s))
    return clips


def check_report_path(report: Path, clips: list[BatchClip], inputs: Path, out_dir: Path) -> None:
    """Refuse, before any clip runs, a ``--report`` that would replace an input (the list, a clip, by a
    link too), an output or its manifest, or that cannot be written (a missing folder, a folder at its
    name). Its folder may be the output folder the batch is to make.

    Raises
    ------
    OutputError
        One line naming ``--report`` and what is wrong.
    """
    report, out_dir = Path(os.path.abspath(report)), Path(os.path.abspath(out_dir))
    written = {path for clip in clips for path in (clip.output, manifest_path(clip.output))}
    if report in written or report.resolve() in {path.resolve() for path in written}:
        raise OutputError(f"output {report} (--report): is one of the batch's outputs or their manifests")
    if report.parent == out_dir and not out_dir.exists():
        return  # made with the outputs; nothing in it yet to collide with
    listed = [("list", inputs)] if inputs.is_file() else []
    check_paths([*listed, *(("input", clip.input) for clip in clips)], [Output("--report", report)])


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
    return _completed(record, clip) if complete else record


def _completed(record: dict, clip: BatchClip) -> dict:
    """``record`` saying that ``clip``'s output, now in place, is complete, with its size and time."""
    return record | {"complete": True, "output_file": _file_stamp(clip.output)}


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


def part_path(output: Path, number: int) -> Path:
    """Where segment ``number``'s video of ``output`` waits, hidden beside it, until the segments are
    joined (:mod:`stream_cari.batch_segments`)."""
    return output.with_name(f".{output.name}.segment-{number:04d}{output.suffix}")


def remove_parts(output: Path) -> None:
    """Every segment's video of ``output`` (by :func:`part_path`'s names exactly), and what their writers
    left under temporary names, from this run or an earlier one that was killed."""
    part = re.escape(f".{output.name}.segment-") + r"(\d{4})" + re.escape(output.suffix)
    named = re.compile(rf"{part}|\.{part}\..*")
    try:
        names = [entry.name for entry in output.parent.iterdir()]
    except OSError:
        return
    for number in {int(next(group for group in match.groups() if group)) for match in map(named.fullmatch, names)
                   if match}:
        remove_temporaries(part_path(output, number))
        part_path(output, number).unlink(missing_ok=True)


def claim_output(clip: BatchClip, options: BatchOptions) -> dict:
    """Make ``clip``'s output this batch's to write: its folder made, what a killed earlier run left
    under temporary names or as segments removed, its manifest saying "being made" (returned).

    The manifest says so before the job starts and "complete" once the
    output is in place (:func:`complete_output`), so an output left by a
    run killed in between is known as a batch's and redone.

    Raises
    ------
    OutputError
        A file under the output's name that no batch made: it is never replaced.
    InputError
        The input cannot be read any more.
    """
    clip.output.parent.mkdir(parents=True, exist_ok=True)
    manifest = manifest_path(clip.output)
    for path in (clip.output, manifest):
        remove_temporaries(path)
    remove_parts(clip.output)
    if clip.output.exists() and _read_manifest(clip.output) is None:
        raise OutputError(f"output {clip.output}: exists and no batch made it (there is no {manifest.name} beside "
                          f"it); move it away or choose another output folder: it is never replaced")
    try:
        pending = manifest_for(clip, options, complete=False)
    except OSError as exc:  # the input (or the background picture) went since the batch was planned
        raise InputError(f"input {clip.input}: cannot be read ({exc.strerror or exc})") from None
    write_json_atomic(manifest, pending)
    return pending


def complete_output(clip: BatchClip, pending: dict) -> None:
    """Record ``clip``'s output, now in place, as complete: ``pending``, the manifest
    :func:`claim_output` wrote, with the output's own size and time. The input is recorded as it was
    before the job: one changed meanwhile is redone by the next run."""
    write_json_atomic(manifest_path(clip.output), _completed(pending, clip))


def give_up_output(clip: BatchClip) -> None:
    """A clip that failed: its manifest goes where no output of it is left to own."""
    if not clip.output.exists():
        manifest_path(clip.output).unlink(missing_ok=True)


def run_clip(clip: BatchClip, options: BatchOptions, progress: Progress | None = None) -> dict:
    """Process one clip as ``stream-cari process`` would; the manifest beside its output says what it is
    (:func:`claim_output`).

    Returns
    -------
    dict
        The job's report (:meth:`~stream_cari.job_driver.JobReport.summary`).

    Raises
    ------
    InputError, OutputError, RenderError
        As ``process`` raises them; the output is not replaced.
    """
    pending = claim_output(clip, options)
    try:
        report = run_process(clip.input, output_path=clip.output, config=options.config,
                             max_frames=options.max_frames, progress=progress)
    except BaseException:
        give_up_output(clip)
        raise
    complete_output(clip, pending)
    return report.summary()


@dataclass(frozen=True)
class Segment:
    """One of the parts a long clip is processed in at once (:mod:`stream_cari.batch_segments`).

    Attributes
    ----------
    number, count : int
        Which part, of how many (from 0).
    start_s, end_s : float
        The frames it takes, by their times on the input's clock (``end_s``
        not included; ``math.inf`` for the last).
    part : Path
        Its video, hidden beside the clip's output until they are joined.
    """

    number: int
    count: int
    start_s: float
    end_s: float
    part: Path


@dataclass(frozen=True)
class BatchTask:
    """What one worker runs: a whole clip, or one segment of one (``options`` then hold the clip's
    identity, fitted once for all its segments). ``index`` is unique in the batch."""

    index: int
    clip: BatchClip
    options: BatchOptions
    segment: Segment | None = None

    @property
    def video_s(self) -> float:
        """Its share of the work, in seconds of video (:attr:`BatchClip.video_s`, a segment's part of it)."""
        return self.clip.video_s / (1 if self.segment is None else self.segment.count)

    def leftovers(self) -> list[Path]:
        """The files whose temporaries a worker killed outright may leave."""
        if self.segment is not None:
            return [self.segment.part]
        return [self.clip.output, manifest_path(self.clip.output)]


def run_task(task: BatchTask, progress: Progress | None = None) -> dict:
    """What a worker runs: the clip (:func:`run_clip`), or its segment into the segment's part (no
    sound, no manifest: the batch joins the parts and records the output). Returns the job's report."""
    if task.segment is None:
        return run_clip(task.clip, task.options, progress)
    segment = task.segment
    remove_temporaries(segment.part)
    report = run_process(task.clip.input, output_path=segment.part, config=task.options.config,
                         progress=progress, segment_s=(segment.start_s, segment.end_s))
    return report.summary()


def remove_leftovers(task: BatchTask) -> list[Path]:
    """What a worker killed outright left for ``task``: files under temporary names, and the manifest of
    an output it did not get to write. Returns what was removed."""
    removed = [path for leftover in task.leftovers() for path in remove_temporaries(leftover)]
    if task.segment is None:
        give_up_output(task.clip)
    return removed


@dataclass
class TaskResult:
    """How one task ended: ``status`` one of :data:`STATUSES`; ``report`` the job's summary when it ran
    to its end; ``error`` the reason it failed."""

    task: BatchTask
    status: str
    report: dict | None = None
    error: str | None = None
    wall_s: float = 0.0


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
                "warnings": report.get("warnings", []), "segments": report.get("segments", 1), "wall_s": self.wall_s}


#: Per running task (by index): frames done and frames expected (0 when not known yet).
FrameCounts = dict[int, tuple[int, int]]


class Engine(Protocol):
    """Runs tasks somewhere: :class:`~stream_cari.batch_engines.LocalPool` or
    :class:`~stream_cari.batch_engines.RayCluster`."""

    name: str
    workers: int
    address: str | None

    def run(self, tasks: list[BatchTask], on_frames: Callable[[FrameCounts], None]) -> Iterator[TaskResult]:
        """Each task's result as it ends, started in the order given; ``on_frames`` is called now and then
        with the running tasks' frame counts. Closing the iterator early stops the tasks still running."""


