"""Opening the frame source a command names: a camera, a video file, an image or a folder of images.

Every source is a :class:`~stream_cari.io.protocols.FrameSource`: an iterable
of :class:`~stream_cari.types.Frame` and a context manager. Timestamps are
seconds, never decreasing: the container's presentation time for video files
(:mod:`~stream_cari.io.video_source`), a monotonic clock for cameras
(:mod:`~stream_cari.io.camera_source`), ``index / fps`` for images
(:mod:`~stream_cari.io.image_sources`).
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from stream_cari.errors import InputError
from stream_cari.io.atomic import file_kind
from stream_cari.io.camera_source import CameraSource
from stream_cari.io.image_sources import IMAGE_SUFFIXES, ImageFolderSource, ImageSource, folder_images
from stream_cari.io.protocols import FrameSource
from stream_cari.io.video_source import VideoFileSource


def input_files(spec: str | Path | None) -> list[Path]:
    """The paths a source of ``spec`` reads (none for a camera): the file, or a folder and its images.

    For :func:`~stream_cari.io.atomic.check_paths`: an output named as one of a
    folder's pictures would replace it.
    """
    if spec is None:
        return []
    path = Path(spec)
    try:
        pictures = folder_images(path) if path.is_dir() else []
    except OSError:
        pictures = []
    return [path, *pictures]


def _input_mode(path: Path) -> int:
    """``os.stat(path).st_mode``, links followed; a missing, looping or unreadable path is an :class:`InputError`."""
    try:
        return os.stat(path).st_mode
    except FileNotFoundError:
        if path.is_symlink():
            raise InputError(f"input {path}: is a link to {os.readlink(path)}, which does not exist") from None
        raise InputError(f"input {path}: no such file or folder") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise InputError(f"input {path}: is a loop of symbolic links") from None
        raise InputError(f"input {path}: cannot be read ({exc.strerror or exc})") from None


def open_source(spec: str | Path | None = None, camera: int | None = None) -> FrameSource:
    """Open a frame source: ``camera`` index, or an image, folder or video path.

    Raises
    ------
    InputError
        Naming the input and what is wrong with it.
    """
    if camera is not None:
        if camera < 0:
            raise InputError(f"camera index must be >= 0, got {camera}")
        return CameraSource(camera)
    if spec is None:
        raise InputError("no input given: pass a file or folder, or --camera N")
    path = Path(spec)
    mode = _input_mode(path)
    if stat.S_ISDIR(mode):
        return ImageFolderSource(path)
    if not stat.S_ISREG(mode):
        raise InputError(f"input {path}: is {file_kind(mode)}, not a video or image file (its frames and sound "
                         f"are read more than once)")
    if path.stat().st_size == 0:
        raise InputError(f"input {path}: file is empty")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return ImageSource(path)
    return VideoFileSource(path)
