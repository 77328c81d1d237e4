"""Which frames are baked into the person's texture, and when their texels and fills are taken in.

:class:`TextureKeeper` holds the kept :class:`FaceTexture`, its bake
schedule, and the two worker threads that take a bake's texels in and
refresh the fill of unseen texels (eq. 11–12) beside the frame's own
threads. The GL side asks it whether a frame is to be baked, hands it what
the bake saw, and uploads the atlas it gives back when that changed.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from stream_cari.texture.face_texture import FaceTexture, push_pull_fill
from stream_cari.threads import lower_current_thread_priority

#: The frame is baked into the texture (two GL passes over the whole mesh, the costliest part of a
#: frame on a software rasteriser) only when it may show something new: a view of the head this far
#: from every view baked so far, or a face moved this much since the last bake, or this many frames
#: went by; and at most one frame in three. A still head's texture then costs nothing; a turning
#: head's fills in, and a head that keeps turning between views already baked adds nothing.
#: 4° apart: the kept texture holds each texel's most frontal view, and views closer than that add
#: almost nothing to it.
BAKE_ROTATION_DEG = 4.0
BAKE_EXPRESSION_CHANGE = 0.15
BAKE_MAX_INTERVAL = 15
BAKE_MIN_INTERVAL = 3
#: Views remembered for that test (the oldest are forgotten): a few seconds of turning.
BAKED_VIEWS_KEPT = 256
#: A refresh of the texture's fill (eq. 11–12) runs beside the GL thread and is taken this many drawn
#: frames after it started (not counting those while a bake is taken in), waited for if it is not
#: done: a bake frame no longer pays for it, and the output does not depend on how the threads were
#: scheduled.
FILL_LAG_FRAMES = 2


class BakeSchedule:
    """Which frames are baked into the texture (the ``BAKE_*`` rules above)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """A new person: the next frame is baked."""
        self._last_expression: np.ndarray | None = None
        self._views: deque[np.ndarray] = deque(maxlen=BAKED_VIEWS_KEPT)
        self._frames_since = 0

    def due(self, rotation: np.ndarray, expression: np.ndarray) -> bool:
        """Whether this frame (the fit's rotation (3, 3) and expression weights) is to be baked."""
        if self._last_expression is None or self._frames_since + 1 >= BAKE_MAX_INTERVAL:
            return True
        if self._frames_since + 1 < BAKE_MIN_INTERVAL:
            return False
        # The angle between two rotations: cos θ = (trace(AᵀB) − 1) / 2, for every baked view at once.
        cosines = (np.einsum("nij,ij->n", np.asarray(self._views), rotation) - 1.0) / 2.0
        new_view = np.degrees(np.arccos(np.clip(cosines.max(), -1.0, 1.0))) >= BAKE_ROTATION_DEG
        return bool(new_view or np.abs(expression - self._last_expression).max() >= BAKE_EXPRESSION_CHANGE)

    def record(self, baked: bool, rotation: np.ndarray, expression: np.ndarray) -> None:
        """What this frame did."""
        if baked:
            self._last_expression = expression
            self._views.append(rotation)
            self._frames_since = 0
        else:
            self._frames_since += 1


class TextureKeeper:
    """The person's kept texture with its bake schedule and the workers that update and fill it.

    A bake's texels are taken into the kept texture below the frame's
    threads while the frame is drawn, and land at the next frame, waited for
    if not done; the texture is the worker's meanwhile. A new person's first
    view is taken in at once, or the head would be drawn black. Made, used
    and closed on one thread (the GL thread).

    Parameters
    ----------
    inner_face : ndarray, shape (H, W), float32
        The atlas mask of the inner face (see :class:`FaceTexture`).
    """

    def __init__(self, inner_face: np.ndarray) -> None:
        self.texture = FaceTexture(inner_face)
        self.bakes = BakeSchedule()
        # Below the frame's threads: the fill is taken FILL_LAG_FRAMES later (see stream_cari.threads).
        self._fill_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="stream-cari-fill",
                                               initializer=lower_current_thread_priority)
        self._update_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="stream-cari-update",
                                                 initializer=lower_current_thread_priority)
        self._pending_update: Future | None = None
        self._uploaded_version = -1
        self.reset()

    def reset(self) -> None:
        """Forget the person's texture and bakes."""
        self._take_update()
        self.texture.reset()
        # A fill still running is for the last person: it finishes and is dropped.
        self._pending_fill: Future | None = None
        self._draws_since_fill = 0
        self.bakes.reset()

    def bake_due(self, rotation: np.ndarray, expression: np.ndarray) -> bool:
        """Whether this frame (its fit's rotation (3, 3) and expression weights) is to be baked; recorded
        as baked when it is. A pending update is taken in first."""
        self._take_update()
        due = self.bakes.due(rotation, expression)
        self.bakes.record(due, rotation, expression)
        return due

    def take_in(self, observed: np.ndarray) -> None:
        """A bake's texels (see :meth:`FaceTexture.update`): on the update worker, or at once for a new
        person's first view."""
        if self.texture.filled_once:
            self._pending_update = self._update_worker.submit(self.texture.update, observed)
        else:
            self.texture.update(observed)

    def changed_atlas(self) -> np.ndarray | None:
        """The atlas to upload for this frame's drawing, or None when the one uploaded last still holds (or
        an update is still being taken in). A fill due is started, and one finished taken in, here."""
        if self._pending_update is not None:
            return None
        self._refresh_fill()
        atlas = self.texture.current()
        if self.texture.version == self._uploaded_version:
            return None
        self._uploaded_version = self.texture.version
        return atlas

    def texture_image(self) -> np.ndarray:
        """The person's atlas texture with every bake so far taken in, RGB, bottom row first (a copy)."""
        self._take_update()
        return self.texture.texture().copy()

    def close(self) -> None:
        """Wait for the workers and stop them."""
        self._update_worker.shutdown(wait=True)
        self._fill_worker.shutdown(wait=True)

    def _take_update(self) -> None:
        """Wait for the pending texture update, if any: from here on the texture is this thread's."""
        if self._pending_update is not None:
            self._pending_update.result()
            self._pending_update = None

    def _refresh_fill(self) -> None:
        """Take a finished fill when its frame has come; start the next when one is due.

        The first fill of a person is made at once: until it lands, the unseen
        side of the head would be drawn black.
        """
        texture = self.texture
        self._draws_since_fill += 1
        if self._pending_fill is not None and self._draws_since_fill >= FILL_LAG_FRAMES:
            texture.apply_fill(self._pending_fill.result())
            self._pending_fill = None
        if self._pending_fill is None and texture.fill_due():
            inputs = texture.fill_inputs()
            if texture.filled_once:
                self._pending_fill = self._fill_worker.submit(push_pull_fill, *inputs)
                self._draws_since_fill = 0
            else:
                texture.apply_fill(push_pull_fill(*inputs))
