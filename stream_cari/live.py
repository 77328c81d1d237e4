"""Live mode: frames from a camera — or a file paced like one — through the pipeline as they come.

A capture thread reads the source into a one-frame slot: the newest frame
wins and any frame replaced before it was taken is counted as dropped, so
processing never falls behind the camera and capture never waits for it. The
main loop takes the newest frame, runs it through the :class:`Pipeline`, and
records the time from capture to finished output. An exception inside one
frame is logged with its traceback and counted, and the loop goes on; a
camera that disappears ends the run with the recording closed and valid.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


from stream_cari.io.sinks import open_sink
from stream_cari.io.sources import open_source
from stream_cari.io.virtualcam import VirtualCameraSink
from stream_cari.jobs import median_p95
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.types import Frame

log = logging.getLogger(__name__)

#: How long the main loop waits for a frame before checking whether capture has ended.
TAKE_TIMEOUT_S = 0.5
#: How long closing waits for the capture thread to notice.
JOIN_TIMEOUT_S = 5.0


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
            self.captured += 1
            if self._item is not None:
                self.dropped += 1
            self._item = (frame, captured_at)
            self._condition.notify()

    def end(self, reason: str) -> None:
        """No more frames will come; ``reason`` says why."""
        with self._condition:
            self.ended = reason
            self._condition.notify()

    def take(self, timeout_s: float = TAKE_TIMEOUT_S) -> tuple[Frame, float] | None:
        """The newest frame and its capture time; None once capture ended and nothing is left."""
        with self._condition:
            while self._item is None:
                if self.ended is not None:
                    return None
                self._condition.wait(timeout_s)
            item, self._item = self._item, None
            return item


class CaptureThread(threading.Thread):
    """Reads a source into a :class:`FrameSlot`; owns the source and closes it.

    Parameters
    ----------
    source : FrameSource
    slot : FrameSlot
    realtime : bool
        Pace the frames at their timestamps (a file standing in for a camera).
    """

    def __init__(self, source, slot: FrameSlot, realtime: bool) -> None:
        super().__init__(name="stream-cari-capture", daemon=True)
        self.source, self.slot, self.realtime = source, slot, realtime
        self.stopping = threading.Event()

    def run(self) -> None:
        started = time.perf_counter()
        reason = "the input ended"
        try:
            for frame in self.source:
                if self.stopping.is_set():
                    reason = "stopped"
                    break
                if self.realtime:
                    delay = started + frame.timestamp_s - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                self.slot.put(frame, time.perf_counter())
            else:
                if str(self.source.path).startswith("camera:"):
                    reason = f"{self.source.path} stopped delivering frames"
        except Exception as exc:  # the device vanished or the file broke: end the run, keep outputs valid
            reason = f"capture failed: {exc}"
        finally:
            self.source.close()
            self.slot.end(reason)


@dataclass
class LiveReport:
    """What a live run captured, processed and dropped, and how long each frame took to come out."""

    input: str
    frames_captured: int = 0
    frames_processed: int = 0
    frames_dropped: int = 0
    frames_with_face: int = 0
    frame_errors: int = 0
    ended_because: str = ""
    latency_ms: list[float] = field(default_factory=list)
    wall_s: float = 0.0

    def summary(self) -> dict:
        latency = median_p95(self.latency_ms)
        return {"input": self.input, "frames_captured": self.frames_captured,
                "frames_processed": self.frames_processed, "frames_dropped": self.frames_dropped,
                "frames_with_face": self.frames_with_face, "frame_errors": self.frame_errors,
                "ended_because": self.ended_because, "capture_to_output": latency, "wall_s": self.wall_s,
                "fps": self.frames_processed / self.wall_s if self.wall_s > 0 else 0.0}


def run_live(input_path: str | Path | None = None, camera: int | None = None, *, realtime: bool = False,
             record_path: Path | None = None, virtual_camera: VirtualCamera | None = None,
             config: PipelineConfig = PipelineConfig(), max_frames: int | None = None,
             stop: threading.Event | None = None) -> LiveReport:
    """Process a camera (or a file, paced with ``realtime``) as it delivers frames.

    Parameters
    ----------
    input_path, camera
        The source (see :func:`stream_cari.io.sources.open_source`).
    realtime : bool
        Deliver a file's frames at their own rate, as a camera would.
    record_path : Path, optional
        Record the processed frames (audio not included: frames may be dropped).
    virtual_camera : VirtualCamera, optional
        Send the frames to a virtual webcam as well.
    config : PipelineConfig
    max_frames : int, optional
        Stop after processing this many frames.

    At the end ``frames_captured`` = processed + dropped + errors + at most
    one frame captured but not yet taken.
    stop : threading.Event, optional
        Set it from another thread to end the run cleanly.

    Returns
    -------
    LiveReport
    """
    source = open_source(input_path, camera)
    report = LiveReport(input=str(source.path))
    try:
        pipeline = Pipeline(config)
    except BaseException:
        source.close()
        raise
    slot = FrameSlot()
    capture = CaptureThread(source, slot, realtime)
    sink = webcam = None
    started = time.perf_counter()
    with pipeline:
        try:
            if virtual_camera is not None:
                webcam = VirtualCameraSink(virtual_camera.size or source.size, virtual_camera.fps or source.fps,
                                           virtual_camera.device)
            if record_path is not None:
                sink = open_sink(record_path, source.size, source.fps, single_frame=source.is_still)
            capture.start()
            while stop is None or not stop.is_set():
                item = slot.take()
                if item is None:
                    break
                frame, captured_at = item
                try:
                    rendered = pipeline.process(frame)
                except Exception:
                    log.exception("frame %d failed; going on with the next", frame.index)
                    report.frame_errors += 1
                    continue
                if sink is not None:
                    sink.write(rendered.image)
                if webcam is not None:
                    webcam.write(rendered.image)
                report.latency_ms.append((time.perf_counter() - captured_at) * 1e3)
                report.frames_processed += 1
                report.frames_with_face += int(rendered.has_face)
                if max_frames is not None and report.frames_processed >= max_frames:
                    break
            if sink is not None:
                sink.close()
        except BaseException:
            if sink is not None:
                sink.abort()
            raise
        finally:
            if webcam is not None:
                webcam.close()
            capture.stopping.set()
            if capture.ident is not None:
                capture.join(JOIN_TIMEOUT_S)
            else:
                source.close()
            report.frames_captured, report.frames_dropped = slot.captured, slot.dropped
            report.ended_because = slot.ended or "stopped"
            report.wall_s = time.perf_counter() - started
    return report
