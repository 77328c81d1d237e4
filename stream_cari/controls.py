"""Live settings that another thread (the browser panel) may change while frames flow.

:class:`LiveControls` holds the caricature and drawing settings behind a lock,
validates every change before it lands (a bad value leaves the settings as they
were and says which key was wrong), and keeps the last second of finished
frames for the panel's fps and latency figures. The live loop reads
:attr:`LiveControls.version` each frame and applies the settings when it moved,
so a change shows from the next frame on.

Pure Python: no OpenCV, no OpenGL.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from stream_cari.config import RENDER_MODES, RenderConfig
from stream_cari.errors import InputError
from stream_cari.limits import MAX_ORGAN_WEIGHT, MAX_STRENGTH
from stream_cari.model.sparse import ORGANS
from stream_cari.warp.caricature import STYLES, CaricatureParams

#: The panel's fps and latency cover the frames finished in this window.
STATS_WINDOW_S = 1.0
#: The settings a client may change, and what each takes.
SETTING_KEYS = {
    "style": f"one of {sorted(STYLES)} (sets local_weight)",
    "strength": f"a number in [0, {MAX_STRENGTH:g}]",
    "local_weight": "a number in [0, 1]",
    "mode": f"one of {list(RENDER_MODES)}",
    "cartoon": "true or false",
    "organ_weights": f"an object of organ name to a number in [0, {MAX_ORGAN_WEIGHT:g}]; organs: {sorted(ORGANS)}",
}


@dataclass(frozen=True)
class LiveSettings:
    """What the live loop draws with."""

    caricature: CaricatureParams
    render: RenderConfig


def _number(key: str, value) -> float:
    """A JSON number as a finite float; anything else (a string, a bool, an integer past float's range)
    is an :class:`InputError` naming ``key``."""
    expected = SETTING_KEYS.get(key.split(".")[0], "a finite number")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"setting {key!r} must be {expected}, got {_shown(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise InputError(f"setting {key!r} must be {expected}, got a number of {len(str(value))} digits") from None
    if not math.isfinite(number):
        raise InputError(f"setting {key!r} must be {expected}, got {value!r}")
    return number


def _shown(value, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters: a message quotes a client's value, not its whole body."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "…"


def style_name(local_weight: float) -> str:
    """The preset whose local weight this is, or ``custom``."""
    return next((name for name, weight in STYLES.items() if weight == local_weight), "custom")


def apply_changes(settings: LiveSettings, changes: dict) -> LiveSettings:
    """``settings`` with ``changes`` (keys of :data:`SETTING_KEYS`) applied.

    ``style`` is applied before ``local_weight``, so both in one change means
    the preset adjusted by hand.

    Raises
    ------
    InputError
        An unknown key or a bad value, named in the message; nothing is applied.
    """
    if not isinstance(changes, dict):
        raise InputError(f"settings must be a JSON object, got {type(changes).__name__}")
    unknown = sorted(set(changes) - set(SETTING_KEYS))
    if unknown:
        raise InputError(f"unknown setting {unknown[0]!r}; known: {sorted(SETTING_KEYS)}")
    caricature, render = settings.caricature, settings.render
    try:
        if "style" in changes:
            if not isinstance(changes["style"], str) or changes["style"] not in STYLES:
                raise InputError(f"setting 'style' must be {SETTING_KEYS['style']}, got {_shown(changes['style'])}")
            caricature = replace(caricature, local_weight=STYLES[changes["style"]])
        if "strength" in changes:
            caricature = replace(caricature, strength=_number("strength", changes["strength"]))
        if "local_weight" in changes:
            caricature = replace(caricature, local_weight=_number("local_weight", changes["local_weight"]))
        if "organ_weights" in changes:
            organs = changes["organ_weights"]
            if not isinstance(organs, dict):
                raise InputError(f"setting 'organ_weights' must be {SETTING_KEYS['organ_weights']}, "
                                 f"got {_shown(organs)}")
            weights = dict(caricature.organ_weights)
            weights.update({name: _number(f"organ_weights.{name}", value) for name, value in organs.items()})
            caricature = replace(caricature, organ_weights=weights)
        if "mode" in changes:
            if not isinstance(changes["mode"], str) or changes["mode"] not in RENDER_MODES:
                raise InputError(f"setting 'mode' must be {SETTING_KEYS['mode']}, got {_shown(changes['mode'])}")
            render = replace(render, mode=changes["mode"])
        if "cartoon" in changes:
            if not isinstance(changes["cartoon"], bool):
                raise InputError(f"setting 'cartoon' must be true or false, got {_shown(changes['cartoon'])}")
            render = replace(render, style="cartoon" if changes["cartoon"] else "textured")
    except InputError:
        raise
    except ValueError as exc:  # the dataclasses' own range checks
        raise InputError(f"setting rejected: {exc}") from exc
    return LiveSettings(caricature, render)


def settings_json(settings: LiveSettings) -> dict:
    """The settings as the panel's JSON shows them (keys of :data:`SETTING_KEYS`)."""
    caricature = settings.caricature
    return {"style": style_name(caricature.local_weight), "strength": caricature.strength,
            "local_weight": caricature.local_weight, "mode": settings.render.mode,
            "cartoon": settings.render.style == "cartoon",
            "organ_weights": {name: caricature.organ_weights.get(name, 1.0) for name in ORGANS}}


class LiveControls:
    """Thread-safe live settings plus the last second's frame figures.

    Parameters
    ----------
    settings : LiveSettings
        Where the run starts.
    """

    def __init__(self, settings: LiveSettings) -> None:
        self._lock = threading.Lock()
        self._settings = settings
        self._version = 0
        self._finished: deque[tuple[float, float]] = deque()
        self.frames_finished = 0

    @property
    def version(self) -> int:
        """Goes up by one with every accepted change."""
        return self._version

    def settings(self) -> LiveSettings:
        with self._lock:
            return self._settings

    def update(self, changes: dict) -> dict:
        """Apply a change (see :func:`apply_changes`); the new settings as JSON."""
        with self._lock:
            self._settings = apply_changes(self._settings, changes)
            self._version += 1
            return settings_json(self._settings)

    def frame_finished(self, latency_ms: float, now_s: float | None = None) -> None:
        """Count one output frame and its capture-to-output latency (clock: ``time.perf_counter``)."""
        now_s = time.perf_counter() if now_s is None else now_s
        with self._lock:
            self._finished.append((now_s, latency_ms))
            self.frames_finished += 1
            while self._finished and self._finished[0][0] < now_s - STATS_WINDOW_S:
                self._finished.popleft()

    def snapshot(self, now_s: float | None = None) -> dict:
        """Settings JSON plus ``fps``, ``latency_ms`` (median) and ``frames`` over the last second."""
        now_s = time.perf_counter() if now_s is None else now_s
        with self._lock:
            recent = [latency for at, latency in self._finished if at >= now_s - STATS_WINDOW_S]
            record = settings_json(self._settings)
            frames = self.frames_finished
        record.update({"fps": len(recent) / STATS_WINDOW_S,
                       "latency_ms": float(np.median(recent)) if recent else None,
                       "frames": frames})
        return record
