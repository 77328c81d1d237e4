"""What every job shares: its report, the checks of its paths and limits, and the file jobs' frame driver.

:func:`drive` decodes a source into the frame loop (:func:`stream_cari.loop.run_frames`),
its output finished into the job's :class:`~stream_cari.io.atomic.Publication`,
and reports what the input did not give (damaged frames, a missing end).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from itertools import islice
from pathlib import Path
from typing import TypeVar

from stream_cari.config import TrackingConfig
from stream_cari.errors import InputError
from stream_cari.io.atomic import Output, Publication, write_file_atomic
from stream_cari.io.background_sink import BackgroundSink
from stream_cari.io.protocols import FrameSource
from stream_cari.io.sinks import check_sink_suffix, is_folder_output, open_sink
from stream_cari.io.sources import input_files
from stream_cari.loop import FrameTally, Latency, Outputs, Stream, run_frames
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.types import Frame
from stream_cari.vision.tracking import STILL_SETTLE_PASSES

Progress = Callable[[int, int, float], None]
#: What :func:`build` makes.
T = TypeVar("T")


@dataclass(kw_only=True)
class JobReport(FrameTally):
    """What a run read, wrote and how long each stage and frame took (each series in constant memory)."""

    input: str
    frames_in: int = 0
    frames_out: int = 0
    frames_in_header: int = 0
    #: Damaged frames the decoder could not read and the job went past.
    frames_skipped: int = 0
    warnings: list[str] = field(default_factory=list)
    latency: Latency = field(default_factory=Latency)
    wall_s: float = 0.0
    #: The first frame's time on the input's clock (where a segment of a clip starts in it).
    first_timestamp_s: float | None = None

    def summary(self) -> dict:
        """JSON-ready figures: counts, per-stage median and p95 ms (in pipeline order), latency, fps."""
        return {"input": self.input, "frames_in": self.frames_in, "frames_out": self.frames_out,
                "frames_with_face": self.frames_with_face, "detections": self.detections,
                "frames_in_header": self.frames_in_header, "frames_skipped": self.frames_skipped,
                "warnings": self.warnings, "stages": self.stages_summary(), **self.latency.summary(),
                "first_timestamp_s": self.first_timestamp_s, "wall_s": self.wall_s,
                "fps": self.frames_in / self.wall_s if self.wall_s > 0 else 0.0}


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON under a temporary name and rename it into place."""
    write_file_atomic(path, json.dumps(data).encode())


def output_of(role: str, path: Path | None, frames: bool = False) -> Output | None:
    """``path`` as an :class:`Output` for :func:`check_paths` (None stays None); ``frames``: written
    by :func:`open_sink`, so its suffix must be one it knows, and a name without one is a folder."""
    if path is None:
        return None
    if frames:
        check_sink_suffix(path)
    return Output(role, Path(path), folder=frames and is_folder_output(path))


def job_inputs(input_path: str | Path | None, config: PipelineConfig | None = None) -> list[tuple[str, Path]]:
    """What a job reads, as the inputs of :func:`check_paths`: the input (a folder's pictures too) and
    the avatar's background picture."""
    inputs = [("input", path) for path in input_files(input_path)]
    if config is not None and config.render.background_image is not None:
        inputs.append(("--background", Path(config.render.background_image)))
    return inputs


def check_frame_count(name: str, count: int | None) -> None:
    """A limit on frames (``max_frames``, ``frames``) must let at least one through; None is no limit."""
    if count is not None and count < 1:
        raise ValueError(f"{name} must be >= 1 (or None for every frame), got {count}")


def _timed_frames(source: FrameSource, report: JobReport, outputs: Outputs,
                  stop: threading.Event | None) -> Iterator[Frame]:
    """The frames of ``source`` until ``stop`` is set, their decode times into ``report``, each's
    arrival into ``outputs``."""
    frames = iter(source)
    # A video file's first frame decodes from its opening on; what the job waited for it before this
    # is counted here (a wait inside the iteration is timed with it).
    decoded_before_s = source.first_frame_wait_s
    while stop is None or not stop.is_set():
        start = time.perf_counter()
        frame = next(frames, None)
        if frame is None:
            return
        ready = time.perf_counter()
        outputs.arrived(frame, ready)
        report.stage_ms["decode"].add((ready - start + decoded_before_s) * 1e3)
        decoded_before_s = 0.0
        yield frame


def drive(source: FrameSource, report: JobReport, stream: Stream, video_path: Path | None, max_frames: int | None,
          progress: Progress | None, outputs: Publication, stop: threading.Event | None = None,
          replace_folder: bool = False) -> None:
    """Every frame of ``source`` through ``stream``; its images to ``video_path`` with the audio kept.

    ``stream`` is as :func:`stream_cari.loop.run_frames` takes it. The
    video is finished into ``outputs``, to be published with the job's other
    outputs; nothing is left under ``video_path`` when anything fails. A
    source that yields no frame is an :class:`InputError`; a container that
    claims more frames than decode is reported as a warning. ``stop``, once
    set, ends the input there as its end would (a camera's job is finished,
    its output kept); with one given, the sound ends with the picture, as
    with ``max_frames``. A frame folder under ``video_path`` is replaced only
    with ``replace_folder`` (see :class:`PngSequenceSink`).
    """
    started = time.perf_counter()
    waited_before_s = source.first_frame_wait_s
    with source:
        recording = None
        if video_path is not None:
            # Encoded on a thread of its own, overlapping the next frames' tracking and rendering.
            # A job told to stop after some frames keeps the sound of those frames only.
            recording = outputs.add(BackgroundSink(open_sink(
                video_path, source.size, source.fps, audio_from=source.audio_path, single_frame=source.is_still,
                sound_ends_with_picture=max_frames is not None or stop is not None, replace_folder=replace_folder)))
        fan_out = Outputs(report.latency, recording)
        frames = islice(_timed_frames(source, report, fan_out, stop), max_frames)

        def count() -> None:
            report.frames_in += 1
            if progress is not None:
                progress(report.frames_in, report.frames_in_header, time.perf_counter() - started)

        run_frames(frames, stream, fan_out, count)
        if report.frames_in == 0:
            raise InputError(f"input {source.path}: no frame could be decoded")
        report.frames_out = fan_out.frames_written
        report.first_timestamp_s = fan_out.first_timestamp_s
        report.stage_ms["encode"].extend(fan_out.finish_recording())
    report.frames_skipped = source.frames_skipped
    if report.frames_skipped:
        count = report.frames_skipped
        report.warnings.append(f"{count} damaged frame{'s' if count != 1 else ''} could not be decoded and "
                               f"{'were' if count != 1 else 'was'} skipped")
    decode_error = source.decode_error
    if decode_error:
        report.warnings.append(f"decoding stopped after {report.frames_in} frames: {decode_error}")
    stopped = stop is not None and stop.is_set()
    if max_frames is None and not stopped:
        _warn_of_a_missing_end(report, source, fan_out)
    accounted = report.frames_in + report.frames_skipped
    if max_frames is None and not stopped and report.frames_in_header and accounted != report.frames_in_header:
        report.warnings.append(f"the container claims {report.frames_in_header} frames; "
                               f"{report.frames_in} decoded and processed")
    # With the wait for the first frame before the start, as _timed_frames counts it.
    report.wall_s = time.perf_counter() - started + waited_before_s


#: A video whose frames end this much before the file says it does (seconds, or this share of its
#: length if more) warns that its end could not be read: an audio track may outlast the picture a little.
MISSING_END_S = 1.0
MISSING_END_SHARE = 0.1


def _warn_of_a_missing_end(report: JobReport, source: FrameSource, delivered: Outputs) -> None:
    """Warn when the frames stopped well before the end the container gives (damage that the
    demuxer could not get past, in a file with no frame count to compare with)."""
    duration = source.duration_s
    if not duration or delivered.last_timestamp_s is None:
        return
    until = delivered.last_timestamp_s - delivered.first_timestamp_s + 1.0 / source.fps
    if duration - until > max(MISSING_END_S, MISSING_END_SHARE * duration):
        report.warnings.append(f"the frames stop at {until:.2f} s of the {duration:.2f} s the file says it lasts: "
                               f"about {round((duration - until) * source.fps)} frames past them could not be read")


def for_source(config: TrackingConfig, source: FrameSource) -> TrackingConfig:
    """``config`` for a still image (:func:`for_stills`) when ``source`` is one, else ``config``."""
    return for_stills(config) if source.is_still else config


def for_stills(config: TrackingConfig) -> TrackingConfig:
    """``config`` with the thorough detection a still image can afford (every face, small ones too) and
    its single crop refinement (:data:`~stream_cari.vision.tracking.STILL_SETTLE_PASSES`)."""
    return replace(config, detector=replace(config.detector, thorough=True),
                   tracker=replace(config.tracker, settle_passes=STILL_SETTLE_PASSES))


def build(source: FrameSource, make: Callable[[], T]) -> T:
    """``make()``, closing ``source`` if it fails (a missing model, no OpenGL): the job never started."""
    try:
        return make()
    except BaseException:
        source.close()
        raise


def warm_up(pipeline: Pipeline, source: FrameSource) -> None:
    """Compile the renderer's shaders at the source's size before its first frame (a still's one frame
    would wait as long either way)."""
    if not source.is_still:
        pipeline.warm_up(source.size)


def report_for(source: FrameSource) -> JobReport:
    return JobReport(input=str(source.path), frames_in_header=source.frames_in_header)
