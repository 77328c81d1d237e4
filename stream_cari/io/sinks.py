"""Opening the frame sink an output's name asks for: an H.264 video, an image, or a folder of PNG frames.

Every sink is a :class:`~stream_cari.io.protocols.FrameSink` and an
:class:`~stream_cari.io.atomic.AtomicOutput`: it writes under a temporary
name beside the output and renames it into place only when closed
successfully (or published with the command's other outputs); :meth:`abort`
(or an exception inside the ``with`` block) removes the temporary file, so
nothing half-written is ever left under the output's name. The sinks live in
:mod:`~stream_cari.io.video_sink` and :mod:`~stream_cari.io.image_sinks`;
:mod:`~stream_cari.io.background_sink` writes any of them from a thread of
its own.
"""

from __future__ import annotations

from pathlib import Path

from stream_cari.errors import OutputError
from stream_cari.io.image_sinks import IMAGE_SUFFIXES, ImageFileSink, PngSequenceSink
from stream_cari.io.protocols import FrameSink
from stream_cari.io.video_sink import VIDEO_SUFFIXES, VideoFileSink


def check_sink_suffix(path: Path) -> None:
    """Refuse a name :func:`open_sink` has no sink for (checked before a job starts, as well as there).

    Raises
    ------
    OutputError
        Naming the suffix and the ones known.
    """
    suffix = Path(path).suffix.lower()
    if suffix and suffix not in VIDEO_SUFFIXES | IMAGE_SUFFIXES:
        raise OutputError(f"output {path}: unknown suffix {suffix!r} "
                          f"(video: {', '.join(sorted(VIDEO_SUFFIXES))}; image: .png, .jpg; "
                          f"no suffix: a folder of PNG frames)")


def is_folder_output(path: Path) -> bool:
    """Whether :func:`open_sink` writes ``path`` as a folder of PNG frames: a name without a suffix."""
    return not Path(path).suffix


def open_sink(path: Path, size: tuple[int, int], fps: float, audio_from: Path | None = None,
              single_frame: bool = False, sound_ends_with_picture: bool = False,
              replace_folder: bool = False) -> FrameSink:
    """The sink for an output path: by suffix a video or an image; no suffix, a PNG folder.

    ``audio_from`` and ``sound_ends_with_picture`` are for a video (:class:`VideoFileSink`),
    ``replace_folder`` for a folder (:class:`PngSequenceSink`).

    Raises
    ------
    OutputError
        Unknown suffix, unwritable folder, or an image output for several frames.
    """
    path = Path(path)
    check_sink_suffix(path)
    suffix = path.suffix.lower()
    if suffix in VIDEO_SUFFIXES:
        return VideoFileSink(path, size, fps, audio_from, sound_ends_with_picture)
    if suffix in IMAGE_SUFFIXES:
        if not single_frame:
            raise OutputError(f"output {path}: a single image cannot hold a video; "
                              f"use .mp4 or a folder name for a PNG sequence")
        return ImageFileSink(path, size)
    return PngSequenceSink(path, size, replace=replace_folder)
