"""The person's face texture in atlas space, kept across frames, with the skin fill.

Each frame the renderer bakes what the camera sees into the atlas (eq. 8:
every dense vertex of the fitted, not yet exaggerated mesh takes its frame
position T_m = c T_i + d from the camera; texels facing away or hidden get
nothing) and hands over, per texel, the frame colour and how frontally it
was seen (the cosine between the surface normal and the view direction).

:class:`FaceTexture` keeps the best view of every texel: a clearly more
frontal view replaces it, a view about as good blends in slowly (so lighting
may drift without flicker, every few frames), a worse one is ignored — turning the head fills
the sides with real skin and a still head keeps a still texture.

Texels that were never seen, and texels outside the inner face (the outline
of the landmarks: there eyes, brows and lips are meant to differ from skin)
whose colour is not skin by the elliptical model (hair, background, glasses
rims seen at the sides), are refilled from skin texels by Gaussian-weighted
interpolation (eq. 11–12),

    c(p) = Σ_q G_σ(|p − q|) m(q) c(q) / Σ_q G_σ(|p − q|) m(q),

m the skin-and-seen mask, with σ doubling until every texel has support —
computed as a push–pull pyramid (each level a binomial blur and a halving),
which costs a few milliseconds for the whole atlas.

Pure numpy.
"""

from __future__ import annotations

import numpy as np
from stream_cari.texture.skin import SkinTable

#: A view must be this much more frontal (cosine) to replace a texel outright.
REPLACE_MARGIN = 0.05
#: Every this many updates, views about as good as the kept one (within the margin) blend in at
#: REFRESH_RATE, so slow lighting changes come through; a still head's texture stays still in between.
REFRESH_INTERVAL = 10
REFRESH_RATE = 0.5
#: Texels seen less frontally than this are ignored (grazing views smear).
MIN_FRONTALITY = 0.15
#: The fill is recomputed at most every this many updates, or when this
#: fraction of the covered texels changed since it was last computed.
FILL_INTERVAL = 10
FILL_CHANGE_FRACTION = 0.01
#: A texel with less pyramid support than this (in known texels) takes the coarser level's colour.
SUPPORT_THRESHOLD = 1.0


def _halve(image: np.ndarray) -> np.ndarray:
    """Sum of each 2 × 2 block (odd sizes padded by repeating the edge)."""
    height, width = image.shape[:2]
    if height % 2 or width % 2:
        pad = [(0, height % 2), (0, width % 2)] + [(0, 0)] * (image.ndim - 2)
        image = np.pad(image, pad, mode="edge")
    return image[0::2, 0::2] + image[1::2, 0::2] + image[0::2, 1::2] + image[1::2, 1::2]


def _smooth(image: np.ndarray) -> np.ndarray:
    """A [1, 2, 1]/4 blur along both axes (edges repeated): the push step's interpolation."""
    padded = np.pad(image, [(1, 1), (1, 1)] + [(0, 0)] * (image.ndim - 2), mode="edge")
    rows = 0.25 * padded[:-2] + 0.5 * padded[1:-1] + 0.25 * padded[2:]
    return 0.25 * rows[:, :-2] + 0.5 * rows[:, 1:-1] + 0.25 * rows[:, 2:]


def _double(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour upsampling by two, cropped to ``shape``."""
    return np.repeat(np.repeat(image, 2, axis=0), 2, axis=1)[: shape[0], : shape[1]]


def push_pull_fill(colour: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill unknown texels by Gaussian-weighted interpolation of known ones (eq. 11–12).

    Pull: sum colour·mask and mask over 2 × 2 blocks, level after level, so
    each level's average covers twice the radius. Push: from the coarsest
    level down, a texel keeps its own average where its support is enough
    and takes the smoothly upsampled coarser colour where it is not — the
    cascade of box and [1, 2, 1] filters approximates the Gaussian weights.

    Parameters
    ----------
    colour : ndarray, shape (H, W, C), float32
    known : ndarray, shape (H, W), bool
        Texels whose colour is trusted; they come back unchanged.

    Returns
    -------
    ndarray, shape (H, W, C), float32
        Every texel has a colour; where nothing is known at all, zero.
    """
    colour = np.asarray(colour, np.float32)
    weight = known.astype(np.float32)
    levels = [(colour * weight[..., None], weight)]
    while min(levels[-1][1].shape) > 1:
        weighted, support = levels[-1]
        levels.append((_halve(weighted), _halve(support)))
    filled = levels[-1][0] / np.maximum(levels[-1][1], 1e-6)[..., None]
    for weighted, support in reversed(levels[1:-1]):
        coarse = _smooth(_double(filled, support.shape))
        trust = np.clip(support / SUPPORT_THRESHOLD, 0.0, 1.0)[..., None]
        filled = trust * (weighted / np.maximum(support, 1e-6)[..., None]) + (1.0 - trust) * coarse
    # The finest level is all-or-nothing support: known texels keep their colour, the others
    # take the level above (a 2 × 2 step is below what the fill's smoothness can show).
    return np.where(known[..., None], colour, _double(filled, known.shape))


def _rows(array: np.ndarray) -> np.ndarray:
    """A C-contiguous (N, C) array as N opaque items of C elements each (a view): indexing it moves
    whole rows at once, about twice as fast as indexing the rows of ``array``."""
    return array.view(np.dtype((np.void, array.itemsize * array.shape[1]))).reshape(-1)


class FaceTexture:
    """The atlas texture of one person, updated frame by frame.

    The arrays are kept flat (one row per texel) so that a frame's work is
    proportional to the texels it sees, not to the atlas.

    Parameters
    ----------
    inner_face : ndarray, shape (H, W), bool
        Atlas texels inside the landmark outline, kept as seen (not skin-tested).
    """

    def __init__(self, inner_face: np.ndarray) -> None:
        self.inner_face = np.asarray(inner_face, bool)
        self.is_skin = SkinTable()
        self._inner = self.inner_face.reshape(-1)
        count = self._inner.size
        self.colour = np.zeros((count, 3), np.float32)
        self.frontality = np.zeros(count, np.float32)
        self._trusted = np.zeros(count, bool)
        self._output = np.zeros((count, 3), np.uint8)
        self._updates_since_fill = 0
        self._changed_since_fill = 0
        self._filled_once = False
        self._updates = 0
        #: Increases whenever :meth:`texture` would return different texels (uploads can be skipped).
        self.version = 0

    def reset(self) -> None:
        """Forget everything seen (a different person)."""
        self.version += 1
        self.colour[:] = 0.0
        self.frontality[:] = 0.0
        self._trusted[:] = False
        self._output[:] = 0
        self._updates_since_fill = 0
        self._changed_since_fill = 0
        self._filled_once = False
        self._updates = 0

    def update(self, observed: np.ndarray) -> int:
        """Take in one frame's bake.

        Parameters
        ----------
        observed : ndarray, shape (H, W, 4), uint8
            R, G, B of the frame at each texel and, in alpha, how frontally
            it was seen (255 · cosine; 0 where it was not seen).

        Returns
        -------
        int
            Texels replaced by a clearly better view.
        """
        if observed.shape != (*self.inner_face.shape, 4):
            raise ValueError(f"observed must have shape {(*self.inner_face.shape, 4)}, got {observed.shape}")
        flat = observed.reshape(-1, 4)
        self._updates += 1
        refresh = self._updates % REFRESH_INTERVAL == 0
        # Compare in bytes first: only texels that may change are gathered.
        stored = np.round(self.frontality * 255.0).astype(np.int16)
        margin = round(REPLACE_MARGIN * 255)
        candidate = flat[:, 3].astype(np.int16) >= np.maximum(stored - margin if refresh else stored + margin,
                                                              round(MIN_FRONTALITY * 255))
        seen = np.flatnonzero(candidate)
        # Rows gathered with take, converted whole and scattered as one opaque item each: about half
        # the time of row indexing, for a first bake's tens of thousands of texels and the later ones'.
        texels = np.take(flat, seen, axis=0).astype(np.float32)
        frontality = texels[:, 3] / 255.0
        better = frontality > np.take(self.frontality, seen) + REPLACE_MARGIN
        rgb = texels[:, :3]
        kept = np.take(self.colour, seen, axis=0)
        # A clearly better view replaces the colour; one about as good refreshes it.
        colours = np.where(better[:, None], rgb, kept + REFRESH_RATE * (rgb - kept))
        _rows(self.colour)[seen] = _rows(colours)
        replaced = seen[better]
        self.frontality[replaced] = frontality[better]
        # Texels shown as seen: trusted if inner face or skin; the rest wait for the next fill.
        trusted = np.take(self._inner, seen) | self.is_skin(colours)
        self._trusted[seen] = trusted
        _rows(self._output)[seen[trusted]] = _rows(np.clip(colours, 0, 255).astype(np.uint8))[trusted]
        self.version += int(seen.size > 0)
        self._updates_since_fill += 1
        self._changed_since_fill += replaced.size
        return int(replaced.size)

    @property
    def filled_once(self) -> bool:
        """Whether the unseen texels have been filled at least once since the last reset."""
        return self._filled_once

    def fill_due(self) -> bool:
        """Whether the fill (eq. 11–12) should be refreshed (see ``FILL_INTERVAL``)."""
        due = (self._updates_since_fill >= FILL_INTERVAL
               or self._changed_since_fill > FILL_CHANGE_FRACTION * self._inner.size
               or not self._filled_once)
        return bool(due and self._trusted.any())

    def fill_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of what the fill reads, for :func:`push_pull_fill`; the fill counts as started.

        Returns
        -------
        colour : ndarray, shape (H, W, 3), float32
        known : ndarray, shape (H, W), bool
        """
        height, width = self.inner_face.shape
        self._updates_since_fill = 0
        self._changed_since_fill = 0
        return self.colour.reshape(height, width, 3).copy(), self._trusted.reshape(height, width).copy()

    def apply_fill(self, filled: np.ndarray) -> None:
        """Take a fill computed from :meth:`fill_inputs`, perhaps a few updates ago.

        Only the texels not trusted now take it: the trusted ones show their
        latest colour already, including any seen since the fill's inputs
        were taken.

        Parameters
        ----------
        filled : ndarray, shape (H, W, 3), float32
        """
        # Every texel converted, then a masked copy over the flat bytes: several times faster than
        # gathering and scattering the unknown texels' rows.
        filled_bytes = np.clip(filled, 0, 255).astype(np.uint8).reshape(-1)
        np.copyto(self._output.reshape(-1), filled_bytes, where=np.repeat(~self._trusted, 3))
        self.version += 1
        self._filled_once = True

    def current(self) -> np.ndarray:
        """The texture as it is, without refreshing the fill; (H, W, 3) uint8 RGB, bottom row first, a view."""
        return self._output.reshape(*self.inner_face.shape, 3)

    def texture(self) -> np.ndarray:
        """The texture to render: seen skin and inner face as kept, the rest filled.

        The fill (eq. 11–12) is refreshed here when due (see ``FILL_INTERVAL``);
        between refreshes the kept texels still show their latest colour.

        Returns
        -------
        ndarray, shape (H, W, 3), uint8
            RGB, bottom row first (GL order). A view of internal state: copy it to keep it.
        """
        if self.fill_due():
            self.apply_fill(push_pull_fill(*self.fill_inputs()))
        return self.current()
