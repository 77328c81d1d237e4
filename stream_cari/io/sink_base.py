"""What every frame sink shares: the base of the file sinks, and the check of a frame at the sink's boundary.

A file sink is an :class:`~stream_cari.io.atomic.AtomicOutput` of frames of
one size (:class:`FileSink`); the sinks themselves live in
:mod:`~stream_cari.io.video_sink` and :mod:`~stream_cari.io.image_sinks`,
and :func:`~stream_cari.io.sinks.open_sink` picks one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stream_cari.io.atomic import AtomicOutput


def check_frame(image: np.ndarray, size: tuple[int, int]) -> None:
    """Refuse a frame that is not BGR uint8 of shape (height, width, 3) for ``size`` = (width, height).

    Raises
    ------
    ValueError
        Naming ``image``'s dtype and shape, or its size against ``size``.
    """
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be uint8 (H, W, 3) BGR, got {image.dtype} {image.shape}")
    if (image.shape[1], image.shape[0]) != size:
        raise ValueError(f"image must be {size[0]}x{size[1]}, got {image.shape[1]}x{image.shape[0]}")


class FileSink(AtomicOutput):
    """Frames of one size written aside and published under ``path`` (see :class:`~stream_cari.io.atomic.AtomicOutput`).

    A subclass checks its name before this constructor makes the temporary
    file, and writes each frame (after :func:`check_frame`) under
    :attr:`temp_path`.

    Parameters
    ----------
    path : Path
        The final name.
    size : (int, int)
        Width and height of every frame written.
    temp_suffix : str
        The temporary file's suffix (an encoder may choose its format by it).
    folder : bool
        Write into a temporary folder instead of a file.
    """

    def __init__(self, path: Path, size: tuple[int, int], temp_suffix: str = ".part", folder: bool = False) -> None:
        super().__init__(path, temp_suffix, folder)
        self.size = tuple(size)
