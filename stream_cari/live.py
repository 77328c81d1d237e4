"""Live mode: frames from a camera — or a file paced like one — through the pipeline as they come.

A capture thread (:mod:`stream_cari.io.capture`) reads the source into a
one-frame slot: the newest frame wins and any frame replaced before it was
taken is counted as dropped. The frame loop of :mod:`stream_cari.loop` takes
the newest frame, runs it through the :class:`Pipeline`, and hands it to the
recording, the virtual camera and the panel, timing it from its capture. An exception inside one
frame is logged with its traceback and counted, and the loop goes on; a
camera that disappears is reopened as often as configured, then the run ends
with the recording closed and valid. Settings changed in the browser panel
(:mod:`stream_cari.io.preview`) apply from the next frame.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

from stream_cari.controls import LiveControls, LiveSettings
from stream_cari.errors import InputError, OutputError
from stream_cari.io.atomic import Publication, check_paths
from stream_cari.io.background_sink import BackgroundSink
from stream_cari.io.capture import RETRY_DELAY_S, CaptureThread, FrameSlot
from stream_cari.io.preview import PreviewServer
from stream_cari.io.protocols import FrameSource
from stream_cari.io.sinks import open_sink
from stream_cari.io.sources import open_source
from stream_cari.io.virtualcam import VirtualCameraSink
from stream_cari.job_driver import check_frame_count, job_inputs, output_of
from stream_cari.loop import FrameTally, Latency, Outputs, caricature_stream, run_frames
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.types import Frame

log = logging.getLogger(__name__)

#: How long closing waits for the capture thread to notice.
JOIN_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class VirtualCamera:
    """Where and how to show the output as a webcam; None fields take the input's."""

    device: str | None = None
    size: tuple[int, int] | None = None
    fps: float | None = None


@dataclass(kw_only=True)
class LiveReport(FrameTally):
    """What a live run captured, processed and dropped, how long each stage took, and each frame's latency
    from its capture (see :mod:`stream_cari.loop`)."""

    input: str
    frames_captured: int = 0
    frames_dropped: int = 0
    frame_errors: int = 0
    ended_because: str = ""
    reopened: int = 0
    preview_url: str | None = None
    latency: Latency = field(default_factory=Latency)
    wall_s: float = 0.0

    def summary(self) -> dict:
        return {"input": self.input, "frames_captured": self.frames_captured,
                "frames_processed": self.frames_processed, "frames_dropped": self.frames_dropped,
                "frames_with_face": self.frames_with_face, "detections": self.detections,
                "frame_errors": self.frame_errors, "ended_because": self.ended_because, "reopened": self.reopened,
                "preview_url": self.preview_url, "stages": self.stages_summary(), **self.latency.summary(),
                "wall_s": self.wall_s, "fps": self.frames_processed / self.wall_s if self.wall_s > 0 else 0.0}


def run_live(input_path: str | Path | None = None, camera: int | None = None, *, realtime: bool = False,
             record_path: Path | None = None, virtual_camera: VirtualCamera | None = None,
             preview: tuple[str, int] | None = None, config: PipelineConfig = PipelineConfig(),
             max_frames: int | None = None, loop: bool = False, retries: int = 0,
             retry_delay_s: float = RETRY_DELAY_S, stop: threading.Event | None = None,
             announce: Callable[[str], None] = log.info, report_path: Path | None = None,
             replace_folder: bool = False) -> LiveReport:
    """Process a camera (or a file, paced with ``realtime``) as it delivers frames.

    Parameters
    ----------
    input_path, camera
        The source (see :func:`stream_cari.io.sources.open_source`).
    realtime : bool
        Deliver a file's frames at their own rate, as a camera would; without
        it, each frame as soon as the last one was taken: every frame is
        processed, as fast as the pipeline goes.
    record_path : Path, optional
        Record the processed frames, each at its time (a dropped one leaves a
        gap), with a file's sound up to the last frame; left out where the
        file may start over (``loop``, ``retries``), which its sound would not.
    virtual_camera : VirtualCamera, optional
        Send the frames to a virtual webcam as well.
    preview : (host, port), optional
        Serve the browser control panel there (see :mod:`stream_cari.io.preview`);
        its settings apply from the next frame.
    config : PipelineConfig
    max_frames : int, optional
        Stop after processing this many frames.
    loop : bool
        Start a file over when it ends (an image repeats: a still camera).
    retries, retry_delay_s
        Reopen a lost input up to ``retries`` times in a row, this far apart,
        before ending; the recording stays open and valid meanwhile.
    stop : threading.Event, optional
        Set it from another thread (or a signal handler) to end the run
        cleanly: the recording is finished and kept, as at the input's end.
    announce : callable
        Called with one line when the panel is up (its URL).
    report_path : Path, optional
        The report's JSON (:meth:`LiveReport.summary`), published with the recording.
    replace_folder : bool
        Replace a frame folder an earlier run wrote under ``record_path``.

    At the end ``frames_captured`` = processed + dropped + errors + at most
    one frame captured but not yet taken.

    Returns
    -------
    LiveReport

    Raises
    ------
    InputError
        A bad input, or a preview port in use (nothing was started); an
        input that ended or failed before any frame was processed (nothing
        is left under ``record_path`` or ``report_path``).
    OutputError
        A recording or report that cannot be written, or that would be an
        input or the other output (checked before anything is opened).
    """
    def reopen():
        return open_source(input_path, camera)

    check_frame_count("max_frames", max_frames)
    check_paths(job_inputs(input_path, config),
                [output_of("-o", record_path, frames=True), output_of("--report", report_path)],
                replace_folder=replace_folder)
    source = reopen()
    report = LiveReport(input=str(source.path))
    controls = LiveControls(LiveSettings(config.caricature, config.render))
    slot = FrameSlot()
    capture = CaptureThread(source, slot, realtime, reopen, loop=loop, retries=retries,
                            retry_delay_s=retry_delay_s, every_frame=camera is None and not realtime)
    with Publication() as outputs:
        # Closed in the reverse order: the capture is stopped first (frames captured while the outputs
        # close would be counted as dropped), then the outputs, the pipeline and the panel, and the
        # capture thread joined last (it owns the source once started).
        with ExitStack() as running:
            running.callback(_end_capture, capture, source)
            server = running.enter_context(PreviewServer(preview, controls)) if preview is not None else None
            pipeline = running.enter_context(Pipeline(config))
            if server is not None:
                report.preview_url = server.url
                announce(f"control panel: {server.url}")
            # The run's time starts once its parts are built, as a file job's does.
            started = time.perf_counter()
            # Before the camera starts: its first frame would otherwise wait for the shaders to compile.
            pipeline.warm_up(source.size)
            webcam = None
            if virtual_camera is not None:
                webcam = running.enter_context(VirtualCameraSink(
                    virtual_camera.size or source.size, virtual_camera.fps or source.fps, virtual_camera.device))
            recording = None
            if record_path is not None:
                # A file that may start over (looped, or retried after a loss) would outrun its sound.
                sound = None if loop or retries else source.audio_path
                recording = outputs.add(BackgroundSink(open_sink(
                    record_path, source.size, source.fps, audio_from=sound, single_frame=source.is_still and not loop,
                    sound_ends_with_picture=True, replace_folder=replace_folder)))
            fan_out = Outputs(report.latency, recording, [screen for screen in (webcam, server) if screen is not None],
                              on_output=controls.frame_finished)
            frames = LiveFrames(slot, fan_out, controls, pipeline, stop, max_frames)
            running.callback(_stop_capture, capture, report, started)
            capture.start()
            # One frame renders while the next is tracked when the camera is ahead of the pipeline;
            # when the next frame is not there yet, the last one is finished first.
            stream = caricature_stream(pipeline, report, next_ready=slot.waiting)
            while True:
                try:
                    run_frames(frames, stream, fan_out)
                    break
                except OutputError:
                    # A recording that cannot take frames (a full disk) would fail every frame from
                    # now on: the run ends as a file job does, its partial file removed.
                    raise
                except Exception:
                    log.exception("a frame failed; going on with the next")
                    frames.failed += 1
            report.frame_errors = frames.taken - report.frames_processed
            # Before the recording is finished: frames captured meanwhile would be counted as dropped.
            _stop_capture(capture, report, started)
            report.stage_ms["encode"].extend(fan_out.finish_recording())
        report.frames_captured, report.frames_dropped = slot.captured, slot.dropped
        report.reopened = capture.reopened
        report.ended_because = slot.ended or "stopped"
        if not report.frames_processed:
            # Nothing to record: an input that failed is an error, and leaves no file behind; a run
            # stopped before its first frame leaves none either.
            if report.ended_because != "stopped":
                raise InputError(f"input {report.input}: no frame could be processed ({report.ended_because})")
            if recording is not None:
                recording.abort()
                report.ended_because = "stopped before the first frame; nothing was recorded"
        if report_path is not None:
            outputs.add_bytes(report_path, json.dumps(report.summary()).encode())
    return report


class LiveFrames:
    """The slot's newest frames, each's capture time into the outputs and the panel's settings applied
    before it, until ``stop`` is set, capture ends, or ``max_frames`` went through.

    Parameters
    ----------
    slot : FrameSlot
    outputs : Outputs
    controls : LiveControls
    pipeline : Pipeline
        Where a changed setting is applied.
    stop : threading.Event, optional
    max_frames : int, optional
        Frames processed (taken, less those that failed) before the run ends.

    Attributes
    ----------
    taken, failed : int
        Frames taken from the slot; the caller counts those whose processing failed.
    """

    def __init__(self, slot: FrameSlot, outputs: Outputs, controls: LiveControls, pipeline: Pipeline,
                 stop: threading.Event | None, max_frames: int | None) -> None:
        self.slot, self.outputs, self.controls, self.pipeline = slot, outputs, controls, pipeline
        self.stop, self.max_frames = stop, max_frames
        self.taken = self.failed = 0
        self._applied_version = controls.version

    def __iter__(self) -> LiveFrames:
        return self

    def __next__(self) -> Frame:
        if self.stop is not None and self.stop.is_set():
            raise StopIteration
        if self.max_frames is not None and self.taken - self.failed >= self.max_frames:
            raise StopIteration
        item = self.slot.take(self.stop)
        if item is None:
            raise StopIteration
        frame, captured_at = item
        self.outputs.arrived(frame, captured_at)
        self.taken += 1
        if self.controls.version != self._applied_version:
            self._applied_version = self.controls.version
            _apply(self.pipeline, self.controls.settings())
        return frame


def _stop_capture(capture: CaptureThread, report: LiveReport, started: float) -> None:
    """The run's time ends here, and the capture with it (once: a later call changes nothing)."""
    if capture.stopping.is_set():
        return
    report.wall_s = time.perf_counter() - started
    capture.stopping.set()


def _end_capture(capture: CaptureThread, source: FrameSource) -> None:
    """Wait for a started capture thread to end (it closes its sources); close the source of one never
    started."""
    if capture.ident is not None:
        capture.join(JOIN_TIMEOUT_S)
    else:
        source.close()


def _apply(pipeline: Pipeline, settings: LiveSettings) -> None:
    """The panel's settings into the pipeline; a drawing change only when there is one (it costs a GL call)."""
    pipeline.set_caricature(settings.caricature)
    if settings.render != pipeline.config.render:
        pipeline.set_render(settings.render)
