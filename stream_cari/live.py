"""Live mode: frames from a camera — or a file paced like one — through the pipeline as they come.

A capture thread reads the source into a one-frame slot: the newest frame
wins and any frame replaced before it was taken is counted as dropped, so
processing never falls behind the camera and capture never waits for it. A
file not paced like a camera waits instead: every frame is processed. The
main loop takes the newest frame, runs it through the :class:`Pipeline`, and
records the time from capture to finished output. An exception inside one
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
from stream_cari.errors import InputError, OutputError, StreamCariError
from stream_cari.io.atomic import Publication, check_paths
from stream_cari.io.background_sink import BackgroundSink
from stream_cari.io.clock import RestartingClock
from stream_cari.io.preview import PreviewServer
from stream_cari.io.sinks import open_sink
from stream_cari.io.sources import open_source
from stream_cari.io.virtualcam import VirtualCameraSink
from stream_cari.jobs import check_frame_count, job_inputs, output_of
from stream_cari.loop import FrameTally, Latency, Outputs, caricature_stream, run_frames
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.types import Frame

log = logging.getLogger(__name__)

#: How long the main loop waits for a frame before checking whether capture has ended.
TAKE_TIMEOUT_S = 0.5
#: How long closing waits for the capture thread to notice.
JOIN_TIMEOUT_S = 5.0
#: Default pause between attempts to reopen a lost input.
RETRY_DELAY_S = 1.0
#: How often a capture waiting for its last frame to be taken looks whether it should stop.
HAND_OVER_POLL_S = 0.1


@dataclass(frozen=True)
class VirtualCamera:
    """Where and how to show the output as a webcam; None fields take the input's."""

    device: str | None = None
    size: tuple[int, int] | None = None
    fps: float | None = None


class FrameSlot:
    """A one-frame mailbox between the capture thread and the processing loop."""

    def __init__(self) -> None:
        self._condition = threading.Condition()
        self._item: tuple[Frame, float] | None = None
        self.captured = 0
        self.dropped = 0
        self.ended: str | None = None

    def put(self, frame: Frame, captured_at: float) -> None:
        """Offer the newest frame; one not yet taken is replaced and counted as dropped."""
        with self._condition:
            self._place(frame, captured_at)

    def put_when_taken(self, frame: Frame, captured_at: float, stopping: threading.Event) -> bool:
        """Offer ``frame`` once the last one was taken, so none is dropped; False (and ``frame`` not
        offered) if ``stopping`` was set first (looked at every ``HAND_OVER_POLL_S``)."""
        with self._condition:
            while self._item is not None:
                if stopping.is_set():
                    return False
                self._condition.wait(HAND_OVER_POLL_S)
            self._place(frame, captured_at)
            return True

    def _place(self, frame: Frame, captured_at: float) -> None:
        """Into the slot, the condition held: a frame not yet taken is replaced and counted as dropped."""
        self.captured += 1
        if self._item is not None:
            self.dropped += 1
        self._item = (frame, captured_at)
        self._condition.notify_all()

    def end(self, reason: str) -> None:
        """No more frames will come; ``reason`` says why."""
        with self._condition:
            self.ended = reason
            self._condition.notify_all()

    def waiting(self) -> bool:
        """Whether a frame (or the end of capture) is there for :meth:`take` to return at once."""
        with self._condition:
            return self._item is not None or self.ended is not None

    def take(self, stop: threading.Event | None = None,
             timeout_s: float = TAKE_TIMEOUT_S) -> tuple[Frame, float] | None:
        """The newest frame and its capture time; None once capture ended and nothing is left, or once
        ``stop`` is set (looked at every ``timeout_s`` while no frame comes: a stalled camera)."""
        with self._condition:
            while self._item is None:
                if self.ended is not None or (stop is not None and stop.is_set()):
                    return None
                self._condition.wait(timeout_s)
            item, self._item = self._item, None
            # A capture waiting to hand over the next frame (put_when_taken) may go on.
            self._condition.notify_all()
            return item


class CaptureThread(threading.Thread):
    """Reads a source into a :class:`FrameSlot`; owns the sources it opens and closes them.

    Frame indices and timestamps run on across reopenings (``loop`` and
    retries), so the pipeline's filters see one monotonic stream.

    Parameters
    ----------
    source : FrameSource
        The opened source; read first.
    slot : FrameSlot
    realtime : bool
        Pace the frames at their timestamps (a file standing in for a camera).
    reopen : callable, optional
        Opens the same input again (for ``loop`` and ``retries``).
    loop : bool
        Start a file or image over when it ends (a still image becomes a
        camera pointed at a photo).
    retries : int
        When the input is lost (a camera that stops delivering or fails, a
        file that stops decoding), reopen it up to this many times in a row,
        ``retry_delay_s`` apart, before ending the run.
    retry_delay_s : float
    every_frame : bool
        Hand each frame over only once the last one was taken, so none is
        dropped: a file not paced like a camera goes as fast as it is
        processed, rather than decoding frames only to drop them.
    """

    def __init__(self, source, slot: FrameSlot, realtime: bool, reopen=None, loop: bool = False,
                 retries: int = 0, retry_delay_s: float = RETRY_DELAY_S, every_frame: bool = False) -> None:
        super().__init__(name="stream-cari-capture", daemon=True)
        if (loop or retries) and reopen is None:
            raise ValueError("reopen is needed to loop or retry")
        self.source, self.slot, self.realtime, self.every_frame = source, slot, realtime, every_frame
        self.reopen, self.loop, self.retries, self.retry_delay_s = reopen, loop, retries, retry_delay_s
        self.stopping = threading.Event()
        #: Times the input was started over (rewound or opened again), to loop or after a loss.
        self.reopened = 0
        self._clock_start = 0.0
        self._next_index = 0
        self._clock = RestartingClock()

    def run(self) -> None:
        self._clock_start = time.perf_counter()
        reason = "the input ended"
        retries_used = 0
        source = self.source
        try:
            while source is not None:
                delivered, lost = self._deliver(source)
                # A pass that gave no frame ends the loop rather than spinning on it.
                if self.loop and lost is None and delivered and not self.stopping.is_set():
                    source = self._from_the_start(source)
                    self.reopened += 1
                    continue
                source.close()
                if self.stopping.is_set():
                    reason = "stopped"
                    break
                if lost is None:
                    break
                # Retries count from the last frame that came through.
                retries_used = 0 if delivered else retries_used
                source, retries_used, reason = self._retry(lost, retries_used)
        except Exception as exc:  # a looped file that no longer opens
            reason = f"capture failed: {exc}"
        finally:
            self.slot.end(reason)

    def _from_the_start(self, source):
        """``source`` over again for the next pass of ``loop``: a video rewound, anything else (or a
        video that cannot seek, raw H.264) opened again.

        Opening a video starts FFmpeg's decoding threads anew: looping a
        150-frame clip that way raised resident memory by 3.9–5.8 % over
        10,000 frames, where rewinding kept it within 2 % (``benchmarks.soak``).
        """
        if source.can_rewind:
            try:
                source.rewind()
                return source
            except InputError as exc:
                log.debug("%s; opening it again instead", exc)
        source.close()
        return self.reopen()

    def _retry(self, lost: str, retries_used: int):
        """Reopen the input after a loss: (source, retries used, "") or (None, retries used, why it ended)."""
        while retries_used < self.retries:
            retries_used += 1
            log.warning("%s; reopening it (try %d of %d)", lost, retries_used, self.retries)
            if self.stopping.wait(self.retry_delay_s):
                return None, retries_used, "stopped"
            try:
                source = self.reopen()
            except StreamCariError as exc:
                lost = str(exc)
                continue
            self.reopened += 1
            return source, retries_used, ""
        return None, retries_used, f"{lost}; gave up after {self.retries} retries" if self.retries else lost

    def _deliver(self, source) -> tuple[int, str | None]:
        """Put every frame of ``source`` in the slot: (frames delivered, why the input was lost or None)."""
        delivered = 0
        try:
            for frame in source:
                if self.stopping.is_set():
                    return delivered, None
                timestamp = self._clock(frame.timestamp_s, 1.0 / source.fps)
                if self.realtime:
                    delay = self._clock_start + timestamp - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                captured = Frame(frame.image, self._next_index, timestamp)
                if not self.every_frame:
                    self.slot.put(captured, time.perf_counter())
                elif not self.slot.put_when_taken(captured, time.perf_counter(), self.stopping):
                    return delivered, None
                self._next_index += 1
                delivered += 1
        except Exception as exc:  # the device vanished or the file broke: end or retry, outputs stay valid
            return delivered, f"capture failed: {exc}"
        finally:
            # A next pass, reopened, starts its clock again: one frame after this one's last.
            self._clock.restart()
        if source.is_camera:
            return delivered, f"{source.path} stopped delivering frames"
        decode_error = source.decode_error
        if decode_error:
            return delivered, f"input {source.path}: decoding failed after {delivered} frames: {decode_error}"
        return delivered, None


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
    started = time.perf_counter()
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
    """The run's time ends here, and the capture with it."""
    report.wall_s = time.perf_counter() - started
    capture.stopping.set()


def _end_capture(capture: CaptureThread, source) -> None:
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
