"""Background threads run below the frame's threads (Linux: nice is per thread); a job's share of the cores."""

import os
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from media import synthetic_frames, write_h264
from stream_cari.io.background_sink import BackgroundSink
from stream_cari.io.video_sink import VideoFileSink
from stream_cari.io.video_source import VideoFileSource
from stream_cari.threads import (BACKGROUND_NICE_INCREMENT, MAX_NICE, core_share, lower_current_thread_priority,
                                 share_cores, usable_cores)

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice values are Linux's")


def thread_nice() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def in_thread(function):
    """``function()``'s result, called on a new thread."""
    results = []
    thread = threading.Thread(target=lambda: results.append(function()))
    thread.start()
    thread.join()
    return results[0]


@linux_only
def test_only_the_calling_thread_is_lowered_and_never_past_the_maximum():
    caller = thread_nice()

    def lowered():
        assert lower_current_thread_priority()
        return thread_nice()

    assert in_thread(lowered) == min(caller + BACKGROUND_NICE_INCREMENT, MAX_NICE)
    assert thread_nice() == caller

    def lowered_too_far():
        lower_current_thread_priority(MAX_NICE + 5)
        return thread_nice()

    assert in_thread(lowered_too_far) == MAX_NICE


def process_threads() -> dict[int, int]:
    """This process's threads: native id → nice value."""
    nice_values = {}
    for task in map(int, os.listdir("/proc/self/task")):
        try:
            nice_values[task] = os.getpriority(os.PRIO_PROCESS, task)
        except ProcessLookupError:  # it ended in between
            continue
    return nice_values


@linux_only
def test_a_video_decodes_on_threads_below_the_caller(tmp_path):
    video = write_h264(tmp_path / "clip.mp4", synthetic_frames(12, (320, 240)))
    caller = thread_nice()
    before = process_threads()
    source = VideoFileSource(video)
    try:
        assert source.size == (320, 240)  # the first frame decoded, and with it the codec opened
        decoder_threads = {task: nice for task, nice in process_threads().items() if task not in before}
        assert len(list(source)) == 12
    finally:
        source.close()
    assert decoder_threads, "FFmpeg decodes H.264 on threads of its own"
    assert set(decoder_threads.values()) == {min(caller + BACKGROUND_NICE_INCREMENT, MAX_NICE)}
    assert thread_nice() == caller


def test_a_negative_increment_is_refused():
    with pytest.raises(ValueError, match="increment must be >= 0"):
        lower_current_thread_priority(-1)


class NiceRecordingSink(VideoFileSink):
    """A real video file sink that notes the nice value of the thread each frame is encoded on."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, (32, 32), 10.0)
        self.encoded_at_nice: list[int] = []

    def write(self, image: np.ndarray, timestamp_s: float | None = None) -> None:
        self.encoded_at_nice.append(thread_nice())
        super().write(image, timestamp_s)


@linux_only
def test_background_sink_encodes_at_the_callers_priority(tmp_path):
    # One x264 thread hands each frame over sooner at the frames' priority, as fast (threads.py).
    caller = thread_nice()
    sink = NiceRecordingSink(tmp_path / "encoded.mp4")
    with BackgroundSink(sink) as background:
        for _ in range(3):
            background.write(np.zeros((32, 32, 3), np.uint8))
    assert sink.encoded_at_nice == [caller] * 3
    assert (tmp_path / "encoded.mp4").stat().st_size > 0


def test_a_share_of_the_cores_sizes_the_encoder_and_decoder_threads(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(16)), raising=False)
    clip = write_h264(tmp_path / "in.mp4", synthetic_frames(3, (32, 32)))
    assert core_share() is None and usable_cores() == 16
    try:
        share_cores(4)
        assert usable_cores() == 4
        with VideoFileSource(clip) as shared:
            assert shared._stream.codec_context.thread_count == 4
        with VideoFileSink(tmp_path / "out.mp4", (32, 32), 10.0) as sink:
            sink.write(synthetic_frames(1, (32, 32))[0])
            assert sink._video.codec_context.thread_count == 2
        with pytest.raises(ValueError, match="count must be >= 1"):
            share_cores(0)
    finally:
        share_cores(None)
    assert usable_cores() == 16
