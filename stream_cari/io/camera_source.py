"""A camera as a frame source, through OpenCV's capture backends.

Timestamps come from a monotonic clock started at the opening: a camera's
frames are stamped as they arrive, and they have no end of their own (a
camera that stops delivering is a lost input, ``is_camera``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path

import cv2

from stream_cari.errors import InputError
from stream_cari.io.source_base import SourceBase, check_frame_size
from stream_cari.types import Frame

log = logging.getLogger(__name__)

#: Frames a second taken for a camera whose driver does not say.
DEFAULT_CAMERA_FPS = 30.0


class CameraSource(SourceBase):
    """A camera through OpenCV's capture backends, timestamps from a monotonic clock.

    Parameters
    ----------
    index : int
        OpenCV's device index (``--camera N``).

    Raises
    ------
    InputError
        Naming the camera: it cannot be opened, delivers no frame, or its
        frames are larger than stream-cari takes.
    """

    is_camera = True

    def __init__(self, index: int) -> None:
        self.index = index
        self.path = Path(f"camera:{index}")
        self._capture = cv2.VideoCapture(index)
        if not self._capture.isOpened():
            self._capture.release()
            raise InputError(f"camera {index}: cannot be opened (no such device, or it is busy)")
        ok, first = self._capture.read()
        if not ok:
            self._capture.release()
            raise InputError(f"camera {index}: opened but delivers no frames")
        self._first = first
        self.size = (first.shape[1], first.shape[0])
        try:
            check_frame_size(f"camera {index}", self.size)
        except InputError:
            self._capture.release()
            raise
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and fps > 0 else DEFAULT_CAMERA_FPS
        self.frames_decoded = 0
        self._start = time.monotonic()

    def __iter__(self) -> Iterator[Frame]:
        image = self._first
        while image is not None:
            yield Frame(image, self.frames_decoded, time.monotonic() - self._start)
            self.frames_decoded += 1
            ok, image = self._capture.read()
            if not ok:
                log.warning("camera %d stopped delivering frames after %d", self.index, self.frames_decoded)
                return

    def close(self) -> None:
        self._capture.release()

