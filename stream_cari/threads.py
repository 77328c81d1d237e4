"""Scheduling priority of the threads that work beside a frame rather than on it.

On two cores every thread competes with tracking and rendering. Four kinds
of work need not run the moment they are ready: the refresh of the texture's
fill (taken two frames after it starts), taking a bake's texels into the
texture (taken at the next frame), the background Haar fallback (its answer
is used whenever it comes) and FFmpeg's decoding threads (they work on the
next frames while this one is tracked). At a lower priority they take the
time the frame's own threads leave idle instead of preempting them, and no
frame waits longer for them: one that needs their result blocks, which
leaves them the core.
``stream-cari bench`` at 640×480, alternating runs against the same code
with every thread at one priority (the video encoder lowered too, as it
then was): liveportrait_d3 64.1–65.0 fps against 61.4–62.1, astronaut
78.2–79.4 against 75.1, hamilton_stage 67.7–70.3 against 65.4–67.0 (p95
frame interval 22.6–23.2 ms against 24.7–26.2), liveportrait_d0 58.1–58.5
against 57.0–57.9. Lowering the decoder's threads as well, against the
encoder, fill and fallback alone: a 1920×1080 copy of hamilton_stage
60.3–61.1 fps against 56.6–59.4, liveportrait_d0 61.5–64.4 against
61.2–63.1, obama 52.0–53.0 against 51.3–51.9.

The video encoder runs at the frames' priority. Lowered, while x264 ran
three threads of its own at its "superfast" preset, it held each frame
longer (decode to encoded 2.3–4.2 frames against 2.1–2.3). As one
"ultrafast" thread (3–4 ms a 640×480 frame) it is as fast either way and
takes each frame 0.1–0.3 frames sooner at the frames' priority, benched
alternately: obama 61.7–65.7 fps against 57.9–62.5 lowered, decode to
encoded 1.90–2.06 frames against 2.12–2.22; astronaut, liveportrait_d0 and
liveportrait_d3 within each other's ranges.
"""

from __future__ import annotations

import logging
import os
import sys
import threading

log = logging.getLogger(__name__)

#: How much lower (in nice steps, at most 19 in all) background threads run than the thread that
#: starts them: 10 gave the figures above; 5 gave about half the gain, 19 no more.
BACKGROUND_NICE_INCREMENT = 10
#: Linux's highest nice value.
MAX_NICE = 19


def lower_current_thread_priority(increment: int = BACKGROUND_NICE_INCREMENT) -> bool:
    """Raise the calling thread's nice value by ``increment`` (capped at 19).

    On Linux the nice value belongs to each thread, and threads started
    afterwards from this one inherit it (FFmpeg's decoding threads, when a
    decoder is first used here). Elsewhere it would apply to the whole
    process, so nothing is changed.

    Returns
    -------
    bool
        Whether the priority was lowered.
    """
    if increment < 0:
        raise ValueError(f"increment must be >= 0 (this only lowers priority), got {increment}")
    if not sys.platform.startswith("linux"):
        return False
    thread_id = threading.get_native_id()
    try:
        current = os.getpriority(os.PRIO_PROCESS, thread_id)
        os.setpriority(os.PRIO_PROCESS, thread_id, min(current + increment, MAX_NICE))
    except OSError as exc:  # a sandbox without setpriority: the thread runs as it is
        log.debug("could not lower thread %d's priority: %s", thread_id, exc)
        return False
    return True

