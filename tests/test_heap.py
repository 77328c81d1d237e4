import os

import numpy as np
import pytest

from stream_cari.heap import HeapTrimmer


def resident_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_a_fragmented_heap_gives_its_free_pages_back_every_n_frames():
    trimmer = HeapTrimmer(every_frames=3)
    if not trimmer.available:
        pytest.skip("this C library has no malloc_trim (it is glibc's)")
    # Chunks below glibc's mmap threshold live in the heap; freeing every other one leaves 70 MB of
    # holes that free() cannot hand back, as frames freed around longer-lived buffers do.
    chunks = [np.ones(48 * 1024, np.uint8) for _ in range(3000)]
    del chunks[::2]
    before = resident_bytes()
    trimmer.frame_done()
    trimmer.frame_done()
    assert trimmer.trims == 0 and resident_bytes() > before - 10 * 2**20
    trimmer.frame_done()
    assert trimmer.trims == 1
    assert before - resident_bytes() > 40 * 2**20
    assert all(chunk.min() == 1 for chunk in chunks)  # what is still in use is untouched


def test_trim_interval_must_be_positive():
    with pytest.raises(ValueError, match="every_frames"):
        HeapTrimmer(every_frames=0)
