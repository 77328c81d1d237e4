"""Timestamps carried across a media clock that restarts.

MPEG-TS segments joined end to end (an HLS download, a camcorder's split
recording) restart their clock at each join, and a long stream's counter
may wrap. Taken as they are, the frames after a restart would pile onto the
last stamp (the tracker's filter sees no time pass) and the sound's packets
would go back in time, which no container accepts. A source opened again
(a file looped, a camera retried) restarts its clock too, and is told as
much: a run shorter than ``CLOCK_RESTART_S`` would not be seen to restart.
"""

from __future__ import annotations

import math

#: A stamp this many seconds before the last is on a clock that restarted, not out of order.
CLOCK_RESTART_S = 0.5


class RestartingClock:
    """Seconds on one clock that never restarts, from stamps on one that may.

    After a restart, time carries on one step after the last stamp; smaller
    steps back (a reordered or repeated stamp) are passed on for the caller
    to handle.
    """

    def __init__(self) -> None:
        self._last_s = -math.inf
        self._offset_s = 0.0
        self._restarted = False

    def restart(self) -> None:
        """The next stamp is on the clock started again (its source reopened), however close to
        the last it is; before any stamp, nothing to carry on from."""
        self._restarted = self._last_s > -math.inf

    def __call__(self, stamp_s: float, step_s: float) -> float:
        """``stamp_s`` on the unbroken clock; ``step_s`` is how long after the last stamp this one
        comes if the clock restarted here (a frame's or a packet's duration), in seconds."""
        seconds = stamp_s + self._offset_s
        if self._restarted or seconds < self._last_s - CLOCK_RESTART_S:
            self._offset_s += self._last_s + step_s - seconds
            seconds = self._last_s + step_s
            self._restarted = False
        self._last_s = max(self._last_s, seconds)
        return seconds
