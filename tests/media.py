"""Deterministic synthetic media for the I/O tests, and a reader to check files back."""

from __future__ import annotations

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


def write_wav(path: Path, seconds: float) -> Path:
    samples = (np.sin(2 * np.pi * 440 * np.arange(int(seconds * AUDIO_RATE)) / AUDIO_RATE) * 8000).astype(np.int16)
    with av.open(str(path), "w", format="wav") as container:
        stream = container.add_stream("pcm_s16le", rate=AUDIO_RATE, layout="mono")
        frame = av.AudioFrame.from_ndarray(samples[None], format="s16", layout="mono")
        frame.sample_rate = AUDIO_RATE
        for packet in stream.encode(frame):
            container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)
    return path


def read_back(path: Path) -> dict:
    """Frame count, size and stream kinds of a video file, by decoding it."""
    with av.open(str(path)) as container:
        video = container.streams.video[0]
        frames = sum(1 for _ in container.decode(video))
        return {"frames": frames, "size": (video.codec_context.width, video.codec_context.height),
                "audio": [s.codec_context.name for s in container.streams.audio]}
