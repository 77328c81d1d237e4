"""Pictures as frame sinks: one image file, or a folder of numbered PNG frames that appears whole.

Both write under a temporary name beside the output and are published whole
(:class:`~stream_cari.io.sink_base.FileSink`). A frame folder carries a
record of its frames (:data:`~stream_cari.io.atomic.FRAME_FOLDER_RECORD`),
by which a later run may replace it and nothing else.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from stream_cari.errors import OutputError
from stream_cari.io.atomic import FRAME_FOLDER_RECORD, FRAME_NAME, frame_folder_frames, frame_folder_record, temp_prefix
from stream_cari.io.sink_base import FileSink, check_frame

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp"}


class ImageFileSink(FileSink):
    """One picture (the first frame written; a second write is an error)."""

    def __init__(self, path: Path, size: tuple[int, int]) -> None:
        if Path(path).suffix.lower() not in IMAGE_SUFFIXES:
            raise OutputError(f"output {path}: image outputs must end in {', '.join(sorted(IMAGE_SUFFIXES))}")
        super().__init__(path, size, Path(path).suffix)

    def write(self, image: np.ndarray, timestamp_s: float | None = None) -> None:
        """Write the one BGR uint8 frame (a picture has no time: ``timestamp_s`` is not kept)."""
        check_frame(image, self.size)
        if self.frames_written:
            raise OutputError(f"output {self.path}: a single image cannot hold a second frame")
        ok, encoded = cv2.imencode(self.path.suffix.lower(), image)
        if not ok:
            raise OutputError(f"output {self.path}: image encoding failed")
        try:
            self.temp_path.write_bytes(encoded.tobytes())
        except OSError as exc:
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc
        self.frames_written = 1

    def _finish(self) -> None:
        if not self.frames_written:
            raise OutputError(f"output {self.path}: no frame was written")


class PngSequenceSink(FileSink):
    """Numbered PNG files ``frame_000000.png …`` in a folder, which appears whole on close.

    The frames go into a new folder beside the output, with a record of
    them (:data:`~stream_cari.io.atomic.FRAME_FOLDER_RECORD`), renamed into
    place when complete. A folder already under the name is replaced only
    when ``replace`` allows it and it still holds nothing but the frames of
    an earlier run, as its own record lists them
    (:func:`~stream_cari.io.atomic.frame_folder_frames`); anything else
    there is an :class:`OutputError` and is left as it is.
    """

    def __init__(self, folder: Path, size: tuple[int, int], replace: bool = False) -> None:
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"output {folder}: exists and is not a folder; a folder of frames needs a new name")
        super().__init__(folder, size, folder=True)
        self.replace = replace

    def write(self, image: np.ndarray, timestamp_s: float | None = None) -> None:
        """Write the next BGR uint8 frame as a numbered PNG (``timestamp_s`` is not kept: the numbers order them)."""
        check_frame(image, self.size)
        target = self.temp_path / FRAME_NAME.format(self.frames_written)
        # Encoded in memory and written here: libpng writing the file itself prints its own errors.
        ok, encoded = cv2.imencode(".png", image)
        if not ok:
            raise OutputError(f"output {self.path}: could not encode {target.name}")
        try:
            target.write_bytes(encoded.tobytes())
        except OSError as exc:
            raise OutputError(f"output {self.path}: could not write {target.name} ({exc})") from exc
        self.frames_written += 1

    def _finish(self) -> None:
        (self.temp_path / FRAME_FOLDER_RECORD).write_bytes(frame_folder_record(self.frames_written))

    def _rename_into_place(self) -> None:
        if not os.path.lexists(self.target):
            os.rename(self.temp_path, self.target)
            return
        if not self.replace or frame_folder_frames(self.target) is None:
            raise OutputError(f"output {self.path}: a folder appeared under its name while the frames were "
                              f"written; it was left as it is")
        # The earlier frames move aside into an empty folder of their own (a rename onto an empty
        # folder replaces it), the new ones take their place, and only then are the earlier removed.
        earlier = Path(tempfile.mkdtemp(prefix=temp_prefix(self.target.name) + "replaced.",
                                        dir=self.target.parent))
        os.replace(self.target, earlier)
        try:
            os.rename(self.temp_path, self.target)
        except OSError:
            os.rename(earlier, self.target)
            raise
        shutil.rmtree(earlier, ignore_errors=True)
