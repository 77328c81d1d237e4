"""Images as frame sources: one picture, or a folder of them played as a video; and reading an image file.

:func:`load_colour_image` is the one reader of a picture the user gives (an
input, a background): it checks the size in the header before the pixels
are allocated, and takes only 3-channel 8-bit colour. Timestamps of an image
source are ``index / fps``.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import PIL.Image

from stream_cari.errors import InputError
from stream_cari.io.source_base import DEFAULT_IMAGE_FPS, SourceBase, check_frame_size
from stream_cari.limits import MAX_FRAME_SIDE
from stream_cari.types import Frame

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"}


def quiet_opencv_log() -> None:
    """Silence OpenCV's own log lines (a file it cannot read, a codec it lacks): the errors that follow
    say what went wrong, in one line."""
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)


#: One redirection of the process's stderr at a time (see :func:`_codec_messages_logged`).
_STDERR_REDIRECTION = threading.Lock()


@contextmanager
def _codec_messages_logged() -> Iterator[None]:
    """Take what C code writes to the process's stderr meanwhile: libpng prints its own errors there
    ("libpng error: Not enough image data"), before the one line that says the file is unreadable.
    Its lines go to the debug log; anything else written meanwhile is put back on stderr."""
    with _STDERR_REDIRECTION, tempfile.TemporaryFile() as captured:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(captured.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            text = captured.read().decode(errors="replace")
    for line in text.splitlines():
        if line.startswith("libpng"):
            log.debug("%s", line)
        else:
            sys.stderr.write(line + "\n")


def _header_size(path: Path) -> tuple[int, int] | None:
    """An image file's (width, height) from its header alone, or None where Pillow cannot tell.

    Raises
    ------
    InputError
        A header that claims more pixels than Pillow's own guard against
        huge pictures lets through (it does not say the size then).
    """
    try:
        with warnings.catch_warnings():
            # Below twice its limit Pillow only warns; the size is checked against ours after.
            warnings.simplefilter("ignore", PIL.Image.DecompressionBombWarning)
            with PIL.Image.open(path) as image:
                return image.size
    except PIL.Image.DecompressionBombError:
        raise InputError(f"input {path}: its picture is larger than stream-cari takes (more than "
                         f"{2 * PIL.Image.MAX_IMAGE_PIXELS} pixels; at most {MAX_FRAME_SIDE} pixels a side)") from None
    except (OSError, ValueError, SyntaxError):
        return None


def load_colour_image(path: Path) -> np.ndarray:
    """Read an image file as BGR uint8, shape (H, W, 3).

    Its size is read from the header first and checked against
    :data:`~stream_cari.limits.MAX_FRAME_SIDE`, so a file that claims a huge
    picture is refused before its pixels are allocated.

    Raises
    ------
    InputError
        When the file is not a readable image, is too large, or is grayscale
        or has an alpha channel (stream-cari needs colour for the skin model
        and does not guess what a transparent background should be).
    """
    size = _header_size(path)
    if size is not None:
        check_frame_size(f"input {path}", size)
    try:
        with _codec_messages_logged():
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise InputError(f"input {path}: not a readable image ({str(exc).strip().splitlines()[-1]})") from None
    if image is None:
        raise InputError(f"input {path}: not a readable image")
    channels = 1 if image.ndim == 2 else image.shape[2]
    if channels != 3:
        kind = {1: "grayscale", 2: "grayscale with alpha", 4: "4-channel (with alpha)"}.get(
            channels, f"{channels}-channel")
        raise InputError(f"input {path}: {kind} image; a 3-channel colour image is required")
    if image.dtype != np.uint8:
        raise InputError(f"input {path}: {image.dtype} pixels; 8-bit colour is required")
    return image


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``image`` scaled to ``size`` = (width, height), ignoring its aspect ratio (a background)."""
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def folder_images(folder: Path) -> list[Path]:
    """The images an :class:`ImageFolderSource` of ``folder`` reads, in file-name order."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


class ImageSource(SourceBase):
    """A single image as a one-frame source."""

    is_still = True

    def __init__(self, path: Path, fps: float = DEFAULT_IMAGE_FPS) -> None:
        self.path = Path(path)
        self.image = load_colour_image(self.path)
        self.fps = fps
        self.size = (self.image.shape[1], self.image.shape[0])
        self.frames_decoded = 0

    def __iter__(self) -> Iterator[Frame]:
        self.frames_decoded = 1
        yield Frame(self.image, 0, 0.0)


class ImageFolderSource(SourceBase):
    """The images of a folder, in file-name order, as a video at ``fps``."""

    def __init__(self, folder: Path, fps: float = DEFAULT_IMAGE_FPS) -> None:
        self.path = Path(folder)
        self.files = folder_images(self.path)
        if not self.files:
            raise InputError(f"input {self.path}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        first = load_colour_image(self.files[0])
        self.size = (first.shape[1], first.shape[0])
        self.fps = fps
        self.frames_decoded = 0

    def __iter__(self) -> Iterator[Frame]:
        for index, path in enumerate(self.files):
            image = load_colour_image(path)
            if (image.shape[1], image.shape[0]) != self.size:
                raise InputError(
                    f"input {path}: size {image.shape[1]}x{image.shape[0]} differs from the "
                    f"folder's first image ({self.size[0]}x{self.size[1]})")
            self.frames_decoded = index + 1
            yield Frame(image, index, index / self.fps)
