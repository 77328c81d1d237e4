"""What a caller may use of a frame source and of a frame sink, declared as typing protocols.

:class:`FrameSource` is what :func:`~stream_cari.io.sources.open_source`
returns. Every source derives from
:class:`~stream_cari.io.source_base.SourceBase`, which gives the attributes
only some inputs have (a frame count in the header, a decoding error) their
defaults, so a caller reads each of them as it is, for any source.
:class:`FrameSink` is what :func:`~stream_cari.io.sinks.open_sink` returns;
:class:`TimedFrameSink` adds what
:class:`~stream_cari.io.background_sink.BackgroundSink` counts while it
writes on a thread of its own. The members are read-only properties here:
callers read them, only the source or sink itself sets them.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from stream_cari.timings import Timings
from stream_cari.types import Frame


@runtime_checkable
class FrameSource(Protocol):
    """An iterable of :class:`~stream_cari.types.Frame` with what is known of its input; closed by ``with``.

    Timestamps never decrease. Iterating again after the end gives the
    frames again only for sources that hold them (images); a video starts
    over with :meth:`rewind` where :attr:`can_rewind` says it can.
    """

    @property
    def path(self) -> Path:
        """The input as named (a camera's is ``camera:N``, for messages and reports)."""

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels of the frames delivered."""

    @property
    def fps(self) -> float:
        """Frames a second: the stream's average rate, the camera's, or the rate given to images."""

    @property
    def is_still(self) -> bool:
        """A single image: one frame, no time."""

    @property
    def is_camera(self) -> bool:
        """A live device: it has no end of its own, so its frames stopping is a loss."""

    @property
    def can_rewind(self) -> bool:
        """Whether :meth:`rewind` may be tried (it can still fail on a file that cannot seek)."""

    @property
    def audio_path(self) -> Path | None:
        """A media file whose sound goes with these frames (sinks copy it through); None without sound."""

    @property
    def duration_s(self) -> float | None:
        """How long the input says it lasts, seconds; None when it does not say."""

    @property
    def frames_in_header(self) -> int:
        """How many frames the container claims; 0 when unknown."""

    @property
    def frames_skipped(self) -> int:
        """Damaged frames that could not be decoded and were gone past."""

    @property
    def decode_error(self) -> str | None:
        """Why the input could not be read on where it stopped; None when it was read to its end."""

    @property
    def first_decode_s(self) -> float:
        """Seconds the first frame took to decode, from the opening on."""

    @property
    def first_frame_wait_s(self) -> float:
        """Seconds of :attr:`first_decode_s` a caller waited for."""

    def __iter__(self) -> Iterator[Frame]:
        """The frames, BGR uint8 of :attr:`size`, indices from 0, timestamps in seconds."""

    def scaled(self, size: tuple[int, int]) -> FrameSource:
        """A source of these frames at ``size`` = (width, height), ignoring the aspect ratio."""

    def rewind(self) -> None:
        """Start the frames over from the first (an :class:`~stream_cari.errors.InputError` where it cannot)."""

    def close(self) -> None:
        """Release the device or file."""

    def __enter__(self) -> FrameSource:
        """The source itself."""

    def __exit__(self, *exc_info: object) -> None:
        """Close the source."""


@runtime_checkable
class FrameSink(Protocol):
    """Where frames are written: an output published under its name only once complete.

    ``with sink:`` publishes it when the block ends normally and drops it
    when the block raises (see :class:`~stream_cari.io.atomic.AtomicOutput`).
    """

    @property
    def path(self) -> Path:
        """The output's name as given."""

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels every frame written must have."""

    @property
    def frames_written(self) -> int:
        """Frames written so far."""

    def write(self, image: np.ndarray, timestamp_s: float | None = None) -> None:
        """Append one BGR uint8 frame, shape (height, width, 3), shown at ``timestamp_s`` (seconds,
        the input's clock) where the output keeps time."""

    def finish(self) -> None:
        """Complete the output under its temporary name, without publishing it."""

    def publish(self) -> None:
        """Finish the output if need be and move it to its name."""

    def close(self) -> None:
        """Finish and publish."""

    def abort(self) -> None:
        """Drop everything written; the output's name is left untouched."""

    def __enter__(self) -> FrameSink:
        """The sink itself."""

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        """Publish the sink, or abort it when the block raised."""


@runtime_checkable
class TimedFrameSink(FrameSink, Protocol):
    """A :class:`FrameSink` that times each write and the frames' latency up to it."""

    @property
    def write_ms(self) -> Timings:
        """Milliseconds each frame took in its write."""

    @property
    def latency_ms(self) -> Timings:
        """Milliseconds from each frame's ``latency_from`` to the end of its write, for the frames given one."""

    def write(self, image: np.ndarray, timestamp_s: float | None = None, latency_from: float | None = None) -> None:
        """As :meth:`FrameSink.write`; ``latency_from``, a ``time.perf_counter()`` (the frame's
        decoding or capture), starts its count in :attr:`latency_ms`."""
