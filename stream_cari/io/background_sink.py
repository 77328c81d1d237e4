"""A frame sink written from a thread of its own, so that encoding overlaps the next frames' work.

:class:`BackgroundSink` wraps any sink of :func:`~stream_cari.io.sinks.open_sink`
and is a :class:`~stream_cari.io.protocols.TimedFrameSink`: it counts how long
each write took and each frame's latency up to the end of its write.
"""

from __future__ import annotations

import queue
import threading
import time

import numpy as np

from stream_cari.io.atomic import PublishedOnExit
from stream_cari.io.protocols import FrameSink
from stream_cari.io.sink_base import check_frame
from stream_cari.timings import Timings

#: Frames a :class:`BackgroundSink` holds before ``write`` waits: enough to ride out an encoder
#: hiccup (a keyframe, a slow disk), few enough to keep memory small.
BACKGROUND_QUEUE_FRAMES = 4


class BackgroundSink(PublishedOnExit):
    """A sink written from a thread of its own, so encoding overlaps the next frames' work.

    ``write`` checks the frame and queues it; when ``BACKGROUND_QUEUE_FRAMES``
    are waiting it waits too, so no frame is ever dropped. PyAV and OpenCV
    release the GIL while they convert and encode, so the encoder runs on the
    second core meanwhile. An error in the writer (a full disk) is raised by
    the next ``write`` or by ``close``, and the output is discarded as the
    wrapped sink's ``abort`` does.

    Parameters
    ----------
    sink : FrameSink
        Any sink of :func:`~stream_cari.io.sinks.open_sink`; this object owns
        it from now on.

    Attributes
    ----------
    write_ms : Timings
        Milliseconds each frame took in the wrapped sink's ``write``.
    latency_ms : Timings
        Milliseconds from each frame's ``latency_from`` (see :meth:`write`) to
        the end of its write, for the frames given one.
    """

    def __init__(self, sink: FrameSink) -> None:
        try:
            self.sink = sink
            self.path = sink.path
            self.write_ms = Timings()
            self.latency_ms = Timings()
            self._queue: queue.Queue[tuple[np.ndarray, float | None, float | None] | None] = queue.Queue(
                maxsize=BACKGROUND_QUEUE_FRAMES)
            self._error: BaseException | None = None
            self._closed = False
            self._thread = threading.Thread(target=self._run, name="stream-cari-writer", daemon=True)
            self._thread.start()
        except BaseException:
            # Not started (interrupted, or no thread to be had): the sink it owns is dropped.
            sink.abort()
            raise

    @property
    def size(self) -> tuple[int, int]:
        return self.sink.size

    @property
    def frames_written(self) -> int:
        return self.sink.frames_written

    def _run(self) -> None:
        # At the caller's priority: see stream_cari/threads.py for why the encoder is not lowered.
        while (item := self._queue.get()) is not None:
            if self._error is not None:
                continue
            image, timestamp_s, latency_from = item
            start = time.perf_counter()
            try:
                self.sink.write(image, timestamp_s)
            except BaseException as exc:  # handed to the caller's thread by write() or close()
                self._error = exc
            written = time.perf_counter()
            self.write_ms.add((written - start) * 1e3)
            if latency_from is not None:
                self.latency_ms.add((written - latency_from) * 1e3)

    def _raise_error(self) -> None:
        if self._error is not None:
            raise self._error

    def write(self, image: np.ndarray, timestamp_s: float | None = None, latency_from: float | None = None) -> None:
        """Queue one BGR uint8 frame of the sink's size (and its time, as the wrapped sink's ``write``
        takes it); the caller must not change the image afterwards. ``latency_from``, a
        ``time.perf_counter()`` (the frame's decoding), starts its count in ``latency_ms``."""
        self._raise_error()
        check_frame(image, self.sink.size)
        self._queue.put((image, timestamp_s, latency_from))

    def _stop(self) -> None:
        self._queue.put(None)
        self._thread.join()

    def finish(self) -> None:
        """Write what is queued and complete the file under its temporary name (see :meth:`publish`)."""
        if self._closed:
            return
        self._closed = True
        self._stop()
        if self._error is not None:
            self.sink.abort()
            raise self._error
        self.sink.finish()

    def publish(self) -> None:
        """Finish the file if need be and move it to its name."""
        self.finish()
        self.sink.publish()

    def close(self) -> None:
        """Write what is queued, then finish the file and move it to its name."""
        self.publish()

    def abort(self) -> None:
        """Drop what is queued and the file; the output name is left untouched."""
        if not self._closed:
            self._closed = True
            while True:
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    break
            self._stop()
        self.sink.abort()
