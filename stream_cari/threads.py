"""Scheduling priority of the threads that work beside a frame rather than on it, and the cores a job
may size its threads by.

On two cores every thread competes with tracking and rendering. Four kinds
of work need not run the moment they are ready: the refresh of the texture's
fill (taken two frames after it starts), taking a bake's texels into the
texture (taken at the next frame), the background Haar fallback (its answer
is used whenever it comes) and FFmpeg's decoding threads (they work on the
next frames while this one is tracked). At a lower priority they take the
time the frame's own threads leave idle instead of preempting them, and no
frame waits longer for them: one that needs their result blocks, which
leaves them the core. What it gains is in the README's "Speed" section.

The video encoder runs at the frames' priority: a frame is written only once
it is encoded, so an encoder lowered behind the next frame's work holds each
frame back longer; as one thread of x264's fastest preset it keeps up at
either priority.

A job that shares the machine with others (one of a batch's workers) is
given its share of the cores (:func:`share_cores`); the encoder and the
decoder then start as many threads as that share allows rather than one a
core each (:func:`usable_cores`).
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys
import threading

log = logging.getLogger(__name__)

#: Cores this process's work may keep busy when it is one of several jobs sharing a machine (a batch's
#: worker): None while it has every core it may run on (see :func:`share_cores`).
_core_share: int | None = None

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


def share_cores(count: int | None) -> None:
    """Let this process's work use ``count`` cores, its share of a machine it shares with other jobs
    (None: every core it may run on). The threads it starts from then on size themselves by
    :func:`usable_cores`: the video encoder's and the decoder's."""
    global _core_share
    if count is not None and count < 1:
        raise ValueError(f"count must be >= 1 (or None for every core), got {count}")
    _core_share = count


def core_share() -> int | None:
    """What :func:`share_cores` set, None if nothing."""
    return _core_share


def usable_cores() -> int:
    """The cores this process's work may use: those it may run on, or its share of them."""
    available = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return min(available, _core_share) if _core_share is not None else available


#: Linux's prctl option that sends the calling process a signal when its parent dies.
_PR_SET_PDEATHSIG = 1


def signal_when_parent_dies(signum: int) -> bool:
    """Have the kernel send this process ``signum`` when its parent dies (Linux's ``prctl``): a batch's
    worker stops with the batch. Elsewhere, or without ``prctl`` in the C library, nothing changes.

    Returns
    -------
    bool
        Whether the signal was set up.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signum)) == 0
    except (OSError, AttributeError) as exc:
        log.debug("could not have the parent's death signalled: %s", exc)
        return False
