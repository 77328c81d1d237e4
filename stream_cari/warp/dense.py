"""The person's dense face from a fit: two ways, one choice.

* ``"tps"`` — the paper's (section 2.2): the GFM thin-plate-warped so that its
  60 sparse vertices land on the fitted sparse face S_p. One product with the
  cached TPS map.
* ``"model"`` — the full ICT reconstruction from the fitted coefficients,
  neutral + B α + C β, which also carries what 60 points cannot: the
  shape between landmarks, the forehead, the back of the head.

``benchmarks/fit_synthetic.py`` measures both against ground truth; the
default (``FitConfig.dense_source``) is the better one there.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

from stream_cari.config import DENSE_SOURCES
from stream_cari.model.face_model import FaceModel
from stream_cari.model.linear_shape import LinearShape
from stream_cari.model.sparse import sparse_vertex_ids
from stream_cari.warp.tps import ThinPlateSpline

#: The part seen only through an opening of the skin: the mouth socket (teeth, tongue) behind the lips,
#: which :meth:`DenseFaceBuilder.caricature_move` moves with the opening and the skin in front of it.
#: Not the eyeballs: they fill their lids closely, and moved so they stood in front of the lids where
#: these close in (liveportrait_d9's eyes looked smaller at strength 1); the field at their own
#: places keeps them behind.
CARRIED_PART = "mouth_socket"
#: The iBUG-68 landmarks round its opening (the inner lip contour): their mean on the GFM is the lips'
#: line, whose height and depth the socket takes the field at.
OPENING_LANDMARKS = np.arange(60, 68)
#: How far (cm, on the GFM) under and over the lips' line the socket holds what an opened mouth shows:
#: the teeth and tongue that the jaw brings into the opening. On the shared clips the socket seen
#: through a fitted open mouth lies between 2.0 cm under the line and 0.1 cm over it (over it, the
#: band keeps a margin for the upper teeth of a wider-open mouth than these clips show).
SOCKET_SHOWN_UNDER_CM, SOCKET_SHOWN_OVER_CM = 2.0, 0.5
#: Over this far (cm) beyond that band the socket goes over from the line's height to its own.
SOCKET_BLEND_CM = 1.0
#: Largest identity-coefficient change (standard deviations) for which the cached neutral + B α is
#: reused. While a video's identity settles it moves by ~0.03 a frame; 0.05 of the strongest mode
#: is 0.2 mm, and the caricature's anchors are placed exactly whatever the cache holds.
IDENTITY_REUSE = 0.05


def socket_heights(offset_cm: np.ndarray) -> np.ndarray:
    """Where the mouth socket takes the caricature's field, as a height over the lips' line.

    Zero over the band an opened mouth shows (from ``SOCKET_SHOWN_UNDER_CM``
    under the line to ``SOCKET_SHOWN_OVER_CM`` over it), so that all of it
    moves as the opening does; the vertex's own height from
    ``SOCKET_BLEND_CM`` beyond the band on, as the skin in front of it moves;
    linear in between. Continuous and non-decreasing.

    Parameters
    ----------
    offset_cm : ndarray, shape (n,)
        Socket vertices' heights over the lips' line on the GFM (model y, cm).

    Returns
    -------
    ndarray, shape (n,), float64
    """
    offset_cm = np.asarray(offset_cm, np.float64)
    shown = np.where(offset_cm < 0.0, SOCKET_SHOWN_UNDER_CM, SOCKET_SHOWN_OVER_CM)
    beyond = np.abs(offset_cm) - shown
    reach = shown + SOCKET_BLEND_CM
    blended = np.sign(offset_cm) * np.clip(beyond, 0.0, None) * reach / SOCKET_BLEND_CM
    return np.where(beyond >= SOCKET_BLEND_CM, offset_cm, blended)


class DenseFaceBuilder:
    """Builds dense meshes of the kept ICT vertices (or a subset of them) from fits.

    Parameters
    ----------
    model : FaceModel
    tps : ThinPlateSpline, optional
        A prebuilt spline from the GFM's sparse vertices to the ``rows``
        (its dense evaluation matrix is the expensive part: share it between builders).
    rows : ndarray of int, shape (R,), optional
        Sorted, distinct model vertices to build, which must include the 60
        sparse ones: a video frame needs only what is drawn. Default: all.

    Attributes
    ----------
    rows : ndarray, shape (R,), int64
        The model vertex of each row of the meshes built.
    sparse_ids : ndarray, shape (60,), int64
        Where the GFM's sparse vertices are among those rows.
    """

    def __init__(self, model: FaceModel, tps: ThinPlateSpline | None = None, rows: np.ndarray | None = None) -> None:
        self.model = model
        model_sparse = sparse_vertex_ids(model)
        if rows is None:
            self.rows = np.arange(model.vertex_count)
        else:
            self.rows = np.asarray(rows, np.int64)
            if self.rows.ndim != 1 or np.any(np.diff(self.rows) <= 0) or not np.all(np.isin(model_sparse, self.rows)):
                raise ValueError("rows must be sorted distinct model vertices that include the 60 sparse ones")
        self.sparse_ids = np.searchsorted(self.rows, model_sparse)
        self.tps = tps or ThinPlateSpline(model.neutral[model_sparse], model.neutral[self.rows])
        if self.tps.points is None or self.tps.points.shape[0] != len(self.rows):
            raise ValueError(f"tps must be a spline to the builder's {len(self.rows)} rows, got "
                             f"{0 if self.tps.points is None else self.tps.points.shape[0]} points")
        # The mouth socket takes the displacement field at the depth of the lips' line, at its own x,
        # and over the band an opened mouth shows, at the line's height (socket_heights). At its own
        # places, deep behind the skin, the field is not the lips': on a talking clip the lips rose
        # 0.3 cm further than the teeth, and the opening showed the socket's floor, coloured from the
        # frame where it lies behind the lower lip (lip colour where the teeth were). Moved whole, by
        # the field at the line's centre, the socket stood out through the cheeks where a caricature
        # narrows the mouth (liveportrait_s18's corners move in by 0.7–1.0 cm at strength 1); held at
        # the line's height all through, it stood out round the lips where the chin rose
        # (video_retalking_3 at strength 2).
        start, stop = model.part_ranges[CARRIED_PART]
        in_socket = (self.rows >= start) & (self.rows < stop)
        self._socket_rows = np.flatnonzero(in_socket)
        line = model.neutral[model.landmark_vertex_ids[OPENING_LANDMARKS]].astype(np.float64).mean(axis=0)
        evaluated_at = model.neutral[self.rows[in_socket]].astype(np.float64)
        evaluated_at[:, 1] = line[1] + socket_heights(evaluated_at[:, 1] - line[1])
        evaluated_at[:, 2] = line[2]
        self._socket_tps = ThinPlateSpline(model.neutral[model_sparse], evaluated_at)
        # Modes first: with every vertex built the bases are the model's own arrays, not a copy.
        self._shape = LinearShape(model.neutral, model.identity_basis, model.expression_basis,
                                  None if rows is None else self.rows, layout="modes_first",
                                  identity_reuse=IDENTITY_REUSE)

    def reset(self) -> None:
        """Drop the kept identity shape (a new person, or a fresh start)."""
        self._shape.reset()

    def from_model(self, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
        """neutral + B α + C β at the builder's rows; shape (R, 3), float32, model cm.

        Over a video the identity settles, so neutral + B α is kept until a
        coefficient moves by more than ``IDENTITY_REUSE``: most frames pay for
        C β only.
        """
        return self._shape.shape(identity, expression)

    def from_sparse(self, sparse60: np.ndarray) -> np.ndarray:
        """The GFM TPS-warped onto a sparse face; (60, 3) cm → (R, 3) float32."""
        return self.tps.warp_points(sparse60).astype(np.float32)

    def caricature_move(self, sparse_moves: np.ndarray) -> np.ndarray:
        """The dense displacement that moves the 60 sparse points by ``sparse_moves``, model space, cm.

        The TPS displacement field (section 2.2's warp) at each vertex's place
        on the GFM, except the mouth socket (:data:`CARRIED_PART`), which takes
        it at the depth of the lips' line, at its own x, and where an opened
        mouth shows it at the line's height (:func:`socket_heights`): the teeth
        stay where the lips show them, and the rest behind the skin in front.
        Linear in the moves: no move moves nothing, bit for bit.

        Parameters
        ----------
        sparse_moves : ndarray, shape (60, 3)
            S_c − S_p at the sparse points, model cm.

        Returns
        -------
        ndarray, shape (R, 3), float64
            Per built row.
        """
        # warp_points gives a fresh array each call: the socket's rows are written into it, not a copy.
        moves = self.tps.warp_points(sparse_moves)
        if self._socket_rows.size:
            moves[self._socket_rows] = self._socket_tps.warp_points(sparse_moves)
        return moves

    def build(self, source: str, identity: np.ndarray, expression: np.ndarray, sparse60: np.ndarray) -> np.ndarray:
        """The dense face by ``source`` (``"model"`` or ``"tps"``); shape (R, 3), float32."""
        if source == "model":
            return self.from_model(identity, expression)
        if source == "tps":
            return self.from_sparse(sparse60)
        raise ValueError(f"source must be one of {DENSE_SOURCES}, got {source!r}")
