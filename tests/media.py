"""Deterministic synthetic media for the I/O tests, and a reader to check files back."""

from __future__ import annotations

import errno
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

AUDIO_RATE = 16000


def synthetic_frames(count: int, size: tuple[int, int]) -> list[np.ndarray]:
    """Frames whose colour encodes their index, BGR uint8."""
    width, height = size
    frames = []
    for index in range(count):
        frame = np.zeros((height, width, 3), np.uint8)
        frame[..., 1] = (index * 37) % 256
        frame[: height // 2, : width // 2, 2] = 200
        frames.append(frame)
    return frames


def _encode_all(container, stream, frames) -> None:
    """Encode and mux ``frames``, then flush the encoder."""
    for frame in [*frames, None]:
        for packet in stream.encode(frame):
            container.mux(packet)


def _tone(seconds: float) -> av.AudioFrame:
    """A 440 Hz tone of ``seconds``, mono 16-bit at AUDIO_RATE, starting at time 0."""
    samples = (np.sin(2 * np.pi * 440 * np.arange(int(seconds * AUDIO_RATE)) / AUDIO_RATE) * 8000).astype(np.int16)
    frame = av.AudioFrame.from_ndarray(samples[None], format="s16", layout="mono")
    frame.sample_rate, frame.pts = AUDIO_RATE, 0
    return frame


def write_wav(path: Path, seconds: float) -> Path:
    with av.open(str(path), "w", format="wav") as container:
        stream = container.add_stream("pcm_s16le", rate=AUDIO_RATE, layout="mono")
        _encode_all(container, stream, [_tone(seconds)])
    return path


def write_h264(path: Path, images: list[np.ndarray], fps: int = 30, display_rotation: int = 0,
               hidden: int = 0, times_ms: list[int] | None = None, pixel_aspect: Fraction | None = None) -> Path:
    """BGR uint8 images of one size as H.264, with a display rotation of ``display_rotation`` degrees
    counter-clockwise (as a phone stores a turned clip) unless 0; the first ``hidden`` images stamped
    before time 0, so the file's edit list hides them (as in a clip cut without re-encoding); at
    ``times_ms`` (a variable frame rate, as a phone records in low light) rather than at ``fps``;
    with pixels ``pixel_aspect`` times as wide as high when shown (as a DV recording's)."""
    height, width = images[0].shape[:2]
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        if pixel_aspect is not None:
            stream.codec_context.sample_aspect_ratio = pixel_aspect
        if times_ms is not None:
            stream.codec_context.time_base = Fraction(1, 1000)
        if display_rotation:
            stream.set_display_rotation(display_rotation)
        frames = [av.VideoFrame.from_ndarray(image, format="bgr24") for image in images]
        for index, frame in enumerate(frames):
            if times_ms is None:
                frame.pts = index - hidden
            else:
                frame.pts, frame.time_base = times_ms[index], Fraction(1, 1000)
        _encode_all(container, stream, frames)
    return path


def write_with_a_still_stream_first(path: Path, images: list[np.ndarray], fps: int = 30) -> Path:
    """An MKV whose first video stream is one small MJPEG picture (a cover, as some downloads carry)
    and whose second is ``images`` as H.264."""
    height, width = images[0].shape[:2]
    with av.open(str(path), "w") as container:
        cover = container.add_stream("mjpeg", rate=1)
        cover.width, cover.height, cover.pix_fmt = 32, 32, "yuvj420p"
        video = container.add_stream("libx264", rate=fps)
        video.width, video.height, video.pix_fmt = width, height, "yuv420p"
        picture = av.VideoFrame.from_ndarray(np.full((32, 32, 3), 90, np.uint8), format="bgr24")
        picture.pts = 0
        _encode_all(container, cover, [picture])
        frames = [av.VideoFrame.from_ndarray(image, format="bgr24") for image in images]
        for index, frame in enumerate(frames):
            frame.pts = index
        _encode_all(container, video, frames)
    return path


def write_joined_segments(path: Path, segments: int = 2, frames: int = 25,
                          sizes: list[tuple[int, int]] | None = None) -> Path:
    """MPEG-TS segments of ``frames`` frames at 25 fps and a second of AAC each, joined end to end
    as an HLS download is: every segment's clock starts again at 0. The frames are 64 × 48, or each
    segment's of ``sizes`` (an adaptive stream switching bitrate)."""
    parts = []
    for width, height in sizes or [(64, 48)] * segments:
        segment = path.with_name(f"{path.stem}.part{len(parts)}.ts")
        with av.open(str(segment), "w", format="mpegts") as container:
            video = container.add_stream("libx264", rate=25)
            video.width, video.height, video.pix_fmt = width, height, "yuv420p"
            audio = container.add_stream("aac", rate=AUDIO_RATE, layout="mono")
            pictures = [av.VideoFrame.from_ndarray(image, format="bgr24")
                        for image in synthetic_frames(frames, (width, height))]
            for index, picture in enumerate(pictures):
                picture.pts = index
            _encode_all(container, video, pictures)
            _encode_all(container, audio, [_tone(1.0)])
        parts.append(segment.read_bytes())
        segment.unlink()
    path.write_bytes(b"".join(parts))
    return path


def write_rotated_video(path: Path, degrees: int, count: int = 3) -> Path:
    """A 64 × 48 clip stored with a display rotation of ``degrees`` counter-clockwise; each stored frame
    is black with a red 20 × 16 block in its top-left corner."""
    image = np.zeros((48, 64, 3), np.uint8)
    image[:16, :20, 2] = 255
    return write_h264(path, [image] * count, fps=25, display_rotation=degrees)


def read_back(path: Path) -> dict:
    """Frame count, size and stream kinds of a video file, by decoding it."""
    with av.open(str(path)) as container:
        video = container.streams.video[0]
        frames = sum(1 for _ in container.decode(video))
        return {"frames": frames, "size": (video.codec_context.width, video.codec_context.height),
                "audio": [s.codec_context.name for s in container.streams.audio]}


def top_level_atoms(path: Path) -> list[str]:
    """The kinds of an MP4/MOV file's top-level boxes, in file order (``ftyp``, ``moov``, ``mdat``, …)."""
    kinds = []
    with open(path, "rb") as boxes:
        while header := boxes.read(8):
            size, kind = int.from_bytes(header[:4], "big"), header[4:].decode("ascii")
            header_size = 8
            if size == 1:  # a 64-bit size follows the kind
                size, header_size = int.from_bytes(boxes.read(8), "big"), 16
            kinds.append(kind)
            if size == 0:  # the box runs to the end of the file
                break
            boxes.seek(size - header_size, 1)
    return kinds


def frame_times_s(path: Path) -> list[float]:
    """When each frame of a video file is shown, in seconds, by decoding it."""
    with av.open(str(path)) as container:
        return [float(frame.time) for frame in container.decode(video=0)]


class DiskFillingUp:
    """An output container whose disk is full from its ``packets_that_fit + 1``-th packet on."""

    def __init__(self, container, packets_that_fit: int) -> None:
        self.container, self.packets, self.packets_that_fit = container, 0, packets_that_fit

    def mux(self, packet):
        self.packets += 1
        if self.packets > self.packets_that_fit:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.container.mux(packet)

    def __getattr__(self, name):
        return getattr(self.container, name)


def fill_the_disk_of_every_video_output(monkeypatch, packets_that_fit: int = 5) -> None:
    """From now on each :class:`VideoFileSink` writes to a disk that is full after ``packets_that_fit``."""
    from stream_cari.io.video_sink import VideoFileSink

    original_init = VideoFileSink.__init__

    def init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        self._container = DiskFillingUp(self._container, packets_that_fit)

    monkeypatch.setattr(VideoFileSink, "__init__", init)
