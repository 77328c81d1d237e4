"""Per-frame stage timings: one frame's collector, and a series' median and p95 in constant memory.

A stage times itself into the frame's :class:`FrameTimings` (``with
timings.stage("fit"):``); a job adds each frame's figures to one
:class:`Timings` series per stage.

A job over a long recording times a dozen stages of every frame; kept as
lists, the figures would grow with every frame, without end on a camera.
Counted in logarithmic bins instead (``BIN_RATIO`` apart), each series takes
a fixed size, and a quantile comes back within half a bin's width of a value
seen.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

#: Each bin's upper edge over its lower one.
BIN_RATIO = 1.01
#: Figures below this many ms share the first bin and read back as 0 (a stage that did nothing).
SMALLEST_MS = 1e-3
#: Figures above this many ms (1000 s) share the last bin.
LARGEST_MS = 1e6
_BIN_COUNT = 2 + math.ceil(math.log(LARGEST_MS / SMALLEST_MS) / math.log(BIN_RATIO))


class Timings:
    """A series of milliseconds, counted in logarithmic bins.

    Bin 0 holds figures below ``SMALLEST_MS``; bin k ≥ 1 those in
    [SMALLEST_MS · BIN_RATIO^(k−1), SMALLEST_MS · BIN_RATIO^k), the last one
    anything larger.
    """

    def __init__(self) -> None:
        self.counts = np.zeros(_BIN_COUNT, np.int64)

    def __len__(self) -> int:
        return int(self.counts.sum())

    def add(self, value_ms: float) -> None:
        """Count one figure (negative ones, from a clock read out of order, as 0)."""
        if value_ms < SMALLEST_MS:
            self.counts[0] += 1
            return
        self.counts[min(1 + int(math.log(value_ms / SMALLEST_MS) / math.log(BIN_RATIO)), _BIN_COUNT - 1)] += 1

    def extend(self, other: Timings) -> None:
        """Count every figure of ``other`` too."""
        self.counts += other.counts

    def median_p95(self) -> dict[str, float]:
        """``{"median_ms", "p95_ms"}``: the smallest figure with half (95 %) of the series at or below it,
        as its bin's geometric centre; empty before the first figure."""
        total = len(self)
        if not total:
            return {}
        cumulative = np.cumsum(self.counts)

        def quantile(share: float) -> float:
            # The first bin where the count reaches the share (at least one figure).
            index = int(np.searchsorted(cumulative, max(share * total, 1.0)))
            return 0.0 if index == 0 else SMALLEST_MS * BIN_RATIO ** (index - 0.5)

        return {"median_ms": quantile(0.5), "p95_ms": quantile(0.95)}


class FrameTimings:
    """One frame's milliseconds by stage name, filled in as its stages run.

    A stage that did not run has no entry (no detection on a tracked frame);
    one timed twice adds up.
    """

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the ``with`` block as stage ``name`` (an exception inside still counts its time)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, (time.perf_counter() - start) * 1e3)

    def add(self, name: str, value_ms: float) -> None:
        """Count ``value_ms`` to stage ``name``."""
        self.ms[name] = self.ms.get(name, 0.0) + value_ms
