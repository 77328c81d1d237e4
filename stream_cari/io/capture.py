"""Live capture: a thread that reads a source into a one-frame slot, as fast as the source delivers.

The newest frame wins and any frame replaced before it was taken is counted
as dropped, so processing never falls behind a camera and capture never
waits for it; a file not paced like a camera waits instead, so every frame
is processed. A lost input is reopened as often as configured, and a file
can loop; indices and timestamps run on across both.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from stream_cari.errors import InputError, StreamCariError
from stream_cari.io.clock import RestartingClock
from stream_cari.io.protocols import FrameSource
from stream_cari.types import Frame

log = logging.getLogger(__name__)

#: How long the main loop waits for a frame before checking whether capture has ended.
TAKE_TIMEOUT_S = 0.5
#: Default pause between attempts to reopen a lost input.
RETRY_DELAY_S = 1.0
#: How often a capture waiting for its last frame to be taken looks whether it should stop.
HAND_OVER_POLL_S = 0.1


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

    def __init__(self, source: FrameSource, slot: FrameSlot, realtime: bool,
                 reopen: Callable[[], FrameSource] | None = None, loop: bool = False,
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

    def _from_the_start(self, source: FrameSource) -> FrameSource:
        """``source`` over again for the next pass of ``loop``: a video rewound, anything else (or a
        video that cannot seek, raw H.264) opened again.

        Opening a video starts FFmpeg's decoding threads anew, and looping
        that way grows resident memory over a long run where rewinding does
        not (``benchmarks.soak`` measures it).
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

    def _deliver(self, source: FrameSource) -> tuple[int, str | None]:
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
