"""Handing the C heap's free pages back to the system during a long run.

Frame-sized buffers (decoded frames, drawn images, the encoder's input) are
allocated and freed every frame, on several threads. glibc keeps freed memory
for reuse, but around the buffers that live longer the heap fragments: over a
long run what is in use stays flat while the heap, and resident memory with
it, creeps up (``benchmarks.soak`` measures it; the README's "Speed" section
gives the figures). glibc's ``malloc_trim`` gives back every whole free page
inside the heap, not only at its top: called every ``TRIM_EVERY_FRAMES``
frames, it holds resident memory flat for a few milliseconds each time. A C
library without it (musl, macOS) is left alone.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable

#: Frames between two trims: at 30–100 fps every 10–30 s, a few milliseconds each time.
TRIM_EVERY_FRAMES = 1000


def _find_malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim(pad)``, or None where the process's C library has none."""
    try:
        process = ctypes.CDLL(None)
    except OSError:
        return None
    trim = getattr(process, "malloc_trim", None)
    if trim is None:
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim


class HeapTrimmer:
    """Gives the heap's free pages back every ``every_frames`` frames (see the module docstring).

    Parameters
    ----------
    every_frames : int
        Frames counted by :meth:`frame_done` between two trims (≥ 1).

    Attributes
    ----------
    trims : int
        Trims made so far.
    """

    def __init__(self, every_frames: int = TRIM_EVERY_FRAMES) -> None:
        if every_frames < 1:
            raise ValueError(f"every_frames must be >= 1, got {every_frames}")
        self.every_frames = every_frames
        self._trim = _find_malloc_trim()
        self.trims = 0
        self._frames = 0

    @property
    def available(self) -> bool:
        """Whether the C library can trim at all (glibc)."""
        return self._trim is not None

    def frame_done(self) -> None:
        """Count one frame; trim when ``every_frames`` have passed since the last trim."""
        self._frames += 1
        if self._frames < self.every_frames or self._trim is None:
            return
        self._frames = 0
        self._trim(0)
        self.trims += 1
