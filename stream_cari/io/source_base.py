"""What every frame source shares: its base class, a source scaled to a fixed size, the checks on sizes.

:class:`SourceBase` gives each attribute of
:class:`~stream_cari.io.protocols.FrameSource` that only some inputs have its
default (no frame count in a header, no decoding error, not a camera, no
rewinding), so callers read them on any source. The sources themselves live
in :mod:`~stream_cari.io.video_source`, :mod:`~stream_cari.io.camera_source`
and :mod:`~stream_cari.io.image_sources`; :func:`~stream_cari.io.sources.open_source`
picks one.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2

from stream_cari.errors import InputError
from stream_cari.io.protocols import FrameSource
from stream_cari.limits import MAX_FRAME_SIDE, MIN_SCALED_SIDE
from stream_cari.types import Frame

#: Frame rate given to image folders (and single images) when none is asked for, and to a video
#: whose stream gives none.
DEFAULT_IMAGE_FPS = 25.0


def check_frame_size(what: str, size: tuple[int, int]) -> None:
    """Refuse a picture ``size`` = (width, height) past :data:`~stream_cari.limits.MAX_FRAME_SIDE`.

    Raises
    ------
    InputError
        Naming ``what`` (the input) and the size.
    """
    width, height = size
    if width > MAX_FRAME_SIDE or height > MAX_FRAME_SIDE:
        raise InputError(f"{what}: pictures of {width}x{height} are larger than stream-cari takes "
                         f"(at most {MAX_FRAME_SIDE} pixels a side); scale it down first")


def checked_size(size: tuple[int, int]) -> tuple[int, int]:
    """``size`` = (width, height) as ints, refused outside 16–8192 a side as ``--size`` is.

    Raises
    ------
    InputError
        Naming the size and the range.
    """
    width, height = size
    if not MIN_SCALED_SIDE <= min(width, height) <= max(width, height) <= MAX_FRAME_SIDE:
        raise InputError(f"size must be {MIN_SCALED_SIDE}-{MAX_FRAME_SIDE} pixels a side, got {width}x{height}")
    return int(width), int(height)


class SourceBase:
    """Base of every source: the defaults of :class:`~stream_cari.io.protocols.FrameSource`, closed by ``with``.

    A subclass sets ``path``, ``size`` and ``fps``, iterates its frames, and
    overrides the defaults below that its input has.

    Attributes
    ----------
    is_still : bool
        False: one image sets it.
    is_camera : bool
        False: only a camera's frames stopping is a lost input rather than its end.
    can_rewind : bool
        False: :meth:`rewind` raises; a video file can start over.
    audio_path : Path or None
        None: no sound to copy through.
    duration_s : float or None
        None: the input does not say how long it lasts.
    frames_in_header : int
        0: no container claims a frame count.
    frames_skipped : int
        0: no damaged frame gone past.
    decode_error : str or None
        None: nothing stopped the decoding.
    first_decode_s, first_frame_wait_s : float
        0.0: the first frame is at hand on opening.
    """

    path: Path
    size: tuple[int, int]
    fps: float
    is_still = False
    is_camera = False
    can_rewind = False
    audio_path: Path | None = None
    duration_s: float | None = None
    frames_in_header = 0
    frames_skipped = 0
    decode_error: str | None = None
    first_decode_s = 0.0
    first_frame_wait_s = 0.0

    def scaled(self, size: tuple[int, int]) -> FrameSource:
        """A source of these frames at ``size`` = (width, height), ignoring the aspect ratio."""
        return ResizedSource(self, size)

    def rewind(self) -> None:
        """Start over from the first frame: only where :attr:`can_rewind` says so.

        Raises
        ------
        InputError
            Naming the input, which has to be opened again instead.
        """
        raise InputError(f"input {self.path}: cannot start over from its first frame; open it again")

    def close(self) -> None:
        """Release the device or file; nothing to do for images held in memory."""

    def __enter__(self) -> SourceBase:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class ResizedSource(SourceBase):
    """Another source's frames scaled to a fixed size (for benchmarks at a chosen resolution).

    Video files scale while decoding instead
    (:meth:`~stream_cari.io.video_source.VideoFileSource.scaled`); this serves
    cameras, images and folders. It stands in for a camera that delivers that
    size, so the scaling is OpenCV's cheap bilinear one: area averaging costs
    more than tracking a face, and would be counted as decoding. What the
    wrapped source knows of its input is passed on.

    Parameters
    ----------
    source : FrameSource
    size : (int, int)
        Width and height in pixels.
    """

    def __init__(self, source: FrameSource, size: tuple[int, int]) -> None:
        self.source = source
        self.size = checked_size(size)
        self.path = source.path
        self.fps = source.fps
        self.is_still = source.is_still
        self.is_camera = source.is_camera
        self.audio_path = source.audio_path
        self.frames_in_header = source.frames_in_header

    @property
    def decode_error(self) -> str | None:
        return self.source.decode_error

    @property
    def frames_skipped(self) -> int:
        return self.source.frames_skipped

    @property
    def duration_s(self) -> float | None:
        return self.source.duration_s

    @property
    def first_decode_s(self) -> float:
        return self.source.first_decode_s

    @property
    def first_frame_wait_s(self) -> float:
        return self.source.first_frame_wait_s

    def __iter__(self) -> Iterator[Frame]:
        for frame in self.source:
            yield Frame(cv2.resize(frame.image, self.size, interpolation=cv2.INTER_LINEAR), frame.index,
                        frame.timestamp_s)

    def close(self) -> None:
        self.source.close()
