"""A virtual camera sink through pyvirtualcam (the optional ``virtualcam`` extra).

Other programs (video calls, OBS) then see the caricature as a webcam. On
Linux the backend is the v4l2loopback kernel module; on Windows and macOS,
OBS Studio's virtual camera.
"""

from __future__ import annotations

import sys

import cv2
import numpy as np

from stream_cari.errors import OutputError

INSTALL_HINT = "install it with: pip install 'stream-cari[virtualcam]'"


def backend_hint() -> str:
    """What to set up for a virtual camera on this system."""
    if sys.platform.startswith("linux"):
        return ("load the v4l2loopback kernel module (sudo modprobe v4l2loopback devices=1), "
                "or name its device with --virtual-cam DEVICE")
    return "install OBS Studio and start its virtual camera once"


class VirtualCameraSink:
    """Frames out to a virtual webcam; a context manager.

    Parameters
    ----------
    size : (int, int)
        Width and height the camera shows; frames of another size are scaled.
    fps : float
    device : str, optional
        A specific device (``/dev/video10`` with v4l2loopback).

    Raises
    ------
    OutputError
        pyvirtualcam is not installed, or no backend is available — the
        message says what to install.
    """

    def __init__(self, size: tuple[int, int], fps: float, device: str | None = None) -> None:
        try:
            import pyvirtualcam
        except ImportError:
            raise OutputError(f"virtual camera: the optional pyvirtualcam package is missing; {INSTALL_HINT}") from None
        self.size = (int(size[0]), int(size[1]))
        try:
            self._camera = pyvirtualcam.Camera(width=self.size[0], height=self.size[1], fps=float(fps),
                                               fmt=pyvirtualcam.PixelFormat.BGR, device=device)
        except (RuntimeError, ValueError) as exc:
            raise OutputError(f"virtual camera: no backend available ({exc}); {backend_hint()}") from exc

    def write(self, image: np.ndarray) -> None:
        """Send one BGR uint8 frame (H, W, 3)."""
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise OutputError(f"virtual camera: frames must be BGR uint8 (H, W, 3), got {image.dtype} {image.shape}")
        if (image.shape[1], image.shape[0]) != self.size:
            image = cv2.resize(image, self.size, interpolation=cv2.INTER_AREA)
        self._camera.send(np.ascontiguousarray(image))

    def close(self) -> None:
        self._camera.close()

    def __enter__(self) -> "VirtualCameraSink":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
