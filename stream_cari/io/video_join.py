"""Video parts joined into one file without re-encoding, the sound of their source copied in once.

A long clip processed as segments at once (``stream-cari batch``) gives one
H.264 file a segment, each from a :class:`~stream_cari.io.video_sink.VideoFileSink`
with the same settings and starting at 0. :class:`JoinedVideo` puts their
packets one after the other, each segment moved to where its first frame
stands in the clip, so the frames keep the times they had in the input, and
copies the input's sound once over the whole: the file plays as one.
"""

from __future__ import annotations

import math
from pathlib import Path

import av

from stream_cari.errors import OutputError
from stream_cari.io.atomic import AtomicOutput
from stream_cari.io.video_sink import VIDEO_SUFFIXES, SoundTrack, container_format, muxer_options


class JoinedVideo(AtomicOutput):
    """Segments' videos joined under ``path``, written aside and published whole.

    Parameters
    ----------
    path : Path
        ``.mp4``, ``.mkv`` or ``.mov``.
    parts : list of Path
        The segments' video files in order, each starting at time 0, all
        of one codec, picture size and time base.
    offsets_s : list of float
        Where each part's first frame stands, in seconds after the first
        part's (0 for the first): its input time less the first part's.
    audio_from : Path, optional
        The input whose sound is copied in, from ``origin_s`` on.
    origin_s : float
        The input time of the first part's first frame: the output's time 0.
    """

    def __init__(self, path: Path, parts: list[Path], offsets_s: list[float], audio_from: Path | None = None,
                 origin_s: float = 0.0) -> None:
        if Path(path).suffix.lower() not in VIDEO_SUFFIXES:
            raise OutputError(f"output {path}: video outputs must end in {', '.join(sorted(VIDEO_SUFFIXES))}")
        if not parts or len(parts) != len(offsets_s):
            raise ValueError(f"parts and offsets_s must be as many, and at least one; got {len(parts)} and "
                             f"{len(offsets_s)}")
        if any(later <= earlier for earlier, later in zip(offsets_s, offsets_s[1:])) or offsets_s[0] != 0.0:
            raise ValueError(f"offsets_s must start at 0 and rise, got {offsets_s}")
        super().__init__(path, Path(path).suffix)
        self.parts = [Path(part) for part in parts]
        self.offsets_s = list(offsets_s)
        self.audio_from = audio_from
        self.origin_s = origin_s

    def _finish(self) -> None:
        try:
            with av.open(str(self.parts[0])) as first:
                template = first.streams.video[0]
                with av.open(str(self.temp_path), mode="w", format=container_format(self.path),
                             options=muxer_options(container_format(self.path))) as container:
                    video = container.add_stream_from_template(template)
                    sound = SoundTrack(container, self.audio_from, self.path)
                    kind = _picture_kind(template)
                    try:
                        sound.declare()
                        for part, offset_s in zip(self.parts, self.offsets_s):
                            self._copy_part(container, video, kind, part, offset_s)
                        sound.copy(self.origin_s, math.inf)
                    finally:
                        sound.close()
        except av.FFmpegError as exc:
            raise OSError(f"joining {len(self.parts)} segments failed ({exc})") from exc

    def _copy_part(self, container, video, kind: tuple, part: Path, offset_s: float) -> None:
        """Mux the packets of ``part``'s video, ``offset_s`` later than they are stamped; ``kind``: the
        first part's :func:`_picture_kind`, which every part must share."""
        with av.open(str(part)) as reader:
            stream = reader.streams.video[0]
            if _picture_kind(stream) != kind:
                raise OSError(f"segment {part} is not of the first segment's codec, picture size and time base")
            shift = round(offset_s / stream.time_base)
            for packet in reader.demux(stream):
                if packet.dts is None:  # the demuxer's empty packet at the end
                    continue
                packet.dts += shift
                if packet.pts is not None:
                    packet.pts += shift
                packet.stream = video
                container.mux(packet)
                self.frames_written += 1


def _picture_kind(stream) -> tuple:
    """What parts joined into one stream must share: codec, picture size, time base."""
    codec = stream.codec_context
    return codec.name, codec.width, codec.height, stream.time_base
