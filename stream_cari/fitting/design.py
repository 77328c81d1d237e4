"""What one round of the SMM fit works with: landmark residuals, the modes' designs, its input and result.

A landmark of model row i falls at s Π R X_i + t in the image, with
X = mean + B α + C β (:mod:`stream_cari.model.linear_shape`). Divided by the
camera scale s, its residual and each mode's image displacement are in model
centimetres whatever the face's size in the frame. The identity methods
(:mod:`stream_cari.fitting.map_identity`, :mod:`stream_cari.fitting.paper_identity`)
solve rounds of these for :class:`~stream_cari.fitting.morphable.MorphableFitter`.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stream_cari.config import FitConfig
from stream_cari.model.sparse import SparseModel
from stream_cari.types import Pose

#: Blendshapes that the expression sparsity leaves alone (by name prefix): the eyelids' and the gaze's.
EYELID_EXPRESSIONS = ("eyeBlink", "eyeSquint", "eyeWide", "eyeLook")
#: Blendshapes whose points move in the image much as a small turn of the head moves them: the jaw's and
#: the mouth's sideways shifts. Their sparsity is ``FitConfig.sideways_sparsity`` times the others'.
SIDEWAYS_EXPRESSIONS = ("jawLeft", "jawRight", "mouthLeft", "mouthRight")


def root_weights(weights: np.ndarray) -> np.ndarray:
    """√w per image row in the order of :func:`image_residual`; (n,) → (2n,)."""
    root = np.sqrt(weights)
    return np.concatenate((root, root))


def image_residual(pose: Pose, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Targets minus projected points over the pose scale, in model cm; (n, 3), (n, 2) → (2n,).

    Rows x0, …, x_{n−1}, then y0, …, y_{n−1}: the order of :func:`projected_basis`.
    """
    return ((targets - pose.project(points)) / pose.scale).T.reshape(-1)


def depth_residual(pose: Pose, points: np.ndarray, depths: np.ndarray, offset: np.ndarray,
                   root_w: np.ndarray) -> np.ndarray:
    """The network's depth minus the model's, weighted (cm times ``root_w``), its mean taken off; (n,).

    The network's depth has an offset of its own (where its crop centres the
    head), free in every frame: its weighted mean is taken off the residual,
    as off each column of :func:`depth_basis`, which eliminates it exactly.

    Parameters
    ----------
    pose : Pose
    points : ndarray, shape (n, 3)
        The face at the landmarks' rows, model cm.
    depths : ndarray, shape (n,)
        The network's depth in the model's sense, image pixels
        (:meth:`~stream_cari.model.mesh_depth.MeshDepth.model_depth_px`).
    offset : ndarray, shape (n,)
        How far the network's depth stands from ICT's surface at each point in
        every face, model cm (:class:`~stream_cari.model.mesh_depth.MeshDepth`).
    root_w : ndarray, shape (n,)
        √ of each depth's weight, 1/cm (0: unused).
    """
    return depth_rows(depths / pose.scale - offset - points @ pose.rotation[2], root_w)


def depth_pose_columns(rotated: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The depth rows' pose columns before weighting: how a pose increment moves :func:`depth_residual`.

    A rotation increment ω turns the face's camera-frame points v = R X by
    ω × v, whose depth is ω₀ v_y − ω₁ v_x; a relative scale change δ scales
    the network's depth of the whole relief, the face's and the offset
    (v_z + offset); the image translation leaves the depth alone.

    Parameters
    ----------
    rotated : ndarray, shape (n, 3)
        The current face at the landmarks' rows in the camera frame, R X, cm.
    offset : ndarray, shape (n,)
        The network's depth against ICT's surface (as in :func:`depth_residual`), cm.

    Returns
    -------
    ndarray, shape (n, 6)
        Columns ω₀, ω₁, ω₂, δ, Δt_x/s, Δt_y/s, cm per unit (the order of the
        image rows' pose block).
    """
    columns = np.zeros((rotated.shape[0], 6))
    columns[:, 0], columns[:, 1], columns[:, 3] = rotated[:, 1], -rotated[:, 0], rotated[:, 2] + offset
    return columns


def depth_basis(basis: np.ndarray, pose: Pose, root_w: np.ndarray) -> np.ndarray:
    """Each mode's model depth per unit coefficient, weighted, its offset taken off as in :func:`depth_residual`.

    Parameters
    ----------
    basis : ndarray, shape (3, n, K)
        Modes at n model rows by axis (see :func:`projected_basis`).
    pose : Pose
    root_w : ndarray, shape (n,)

    Returns
    -------
    ndarray, shape (n, K)
        cm per unit coefficient times ``root_w``: dimensionless.
    """
    return depth_rows((pose.rotation[2] @ basis.reshape(3, -1)).reshape(basis.shape[1:]), root_w)


def depth_rows(values: np.ndarray, root_w: np.ndarray) -> np.ndarray:
    """Depth rows of a design or residual, (n,) or (n, K): less their mean weighted by root_w², times root_w.

    Taking the weighted mean off every column and the residual solves for a
    free offset and eliminates it.
    """
    weights = root_w * root_w
    total = weights.sum()
    if total <= 0.0:
        return np.zeros_like(values)
    centred = values - (weights @ values) / total
    return (root_w[:, None] * centred) if centred.ndim == 2 else root_w * centred


def projected_basis(basis: np.ndarray, pose: Pose) -> np.ndarray:
    """Each mode's image displacement per unit coefficient, in model cm.

    Parameters
    ----------
    basis : ndarray, shape (3, n, K)
        Modes at n model rows by axis: ``basis[a, i, k]`` is coordinate a of row i in mode k.
    pose : Pose

    Returns
    -------
    ndarray, shape (2n, K)
        Rows x0, …, x_{n−1}, then y0, …, y_{n−1} (as :func:`image_residual`); divided by the
        pose scale, so in cm.
    """
    linear = pose.projection_matrix() / pose.scale
    # One (2 × 3)·(3 × nK) product: by axis, every row and mode is projected at once. (Gather the rows
    # with ``take``: ``basis[:, rows]`` is a non-contiguous view that the reshape would copy again.)
    return (linear @ basis.reshape(3, -1)).reshape(-1, basis.shape[2])


@dataclass(frozen=True)
class IdentityEvidence:
    """One frame's identity normal equations, its pose and expression held.

    Attributes
    ----------
    normal : ndarray, shape (K, K), float64
        AᵀWA/σ², A the identity modes' design.
    rhs : ndarray, shape (K,), float64
        AᵀWr/σ², r the residual to the face without its identity.
    """

    normal: np.ndarray
    rhs: np.ndarray


@dataclass(frozen=True)
class FitRound:
    """Where one round of the fit starts: a frame's landmarks and the fit so far.

    Attributes
    ----------
    targets : ndarray, shape (U, 2), float64
        The landmarks used, image pixels, y down; 0 where missing.
    weights : ndarray, shape (U,), float64
        Each landmark's weight (0: missing).
    pose : Pose
    rows : ndarray, shape (U,), int64
        The SMM row matched to each landmark.
    current : ndarray, shape (U, 3), float64
        The current face at ``rows``, model cm.
    identity : ndarray, shape (K,), float64
    expression : ndarray, shape (E,), float64
    solve_identity : bool
        False holds ``identity`` as it is (a warm video frame).
    depths : ndarray, shape (U,), float64, optional
        The face-mesh network's depth at each landmark in the model's sense,
        image pixels (:meth:`~stream_cari.model.mesh_depth.MeshDepth.model_depth_px`);
        None fits the image plane alone.
    depth_offset : ndarray, shape (U,), float64, optional
        The network's depth against ICT's surface at each landmark, model cm; given with ``depths``.
    depth_weights : ndarray, shape (U,), float64, optional
        √ of each depth's weight, 1/cm (0: unused); given with ``depths``.
    """

    targets: np.ndarray
    weights: np.ndarray
    pose: Pose
    rows: np.ndarray
    current: np.ndarray
    identity: np.ndarray
    expression: np.ndarray
    solve_identity: bool = True
    depths: np.ndarray | None = None
    depth_offset: np.ndarray | None = None
    depth_weights: np.ndarray | None = None


@dataclass(frozen=True)
class RoundResult:
    """What one round of the fit gives.

    Attributes
    ----------
    pose : Pose
    identity : ndarray, shape (K,), float64
    expression : ndarray, shape (E,), float64
    evidence : IdentityEvidence or None
        This frame's identity evidence for the track's running sum, where the round gives it.
    """

    pose: Pose
    identity: np.ndarray
    expression: np.ndarray
    evidence: IdentityEvidence | None


class ModeDesigns:
    """The SMM's modes laid out for the rounds' designs, and the bounds and sparsity of β.

    Parameters
    ----------
    model : SparseModel
        Its modes, blendshapes and blendshape names.
    config : FitConfig
        ``expression_sparsity``, the λ of the blendshapes it does not exempt, and
        ``sideways_sparsity``, its factor for ``SIDEWAYS_EXPRESSIONS``.

    Attributes
    ----------
    identity : ndarray, shape (3, R, K), float64
        The identity modes by axis (see :func:`projected_basis`).
    expression : ndarray, shape (3, R, E), float64
        The blendshapes by axis.
    modes : ndarray, shape (3, R, K + E), float64
        Both, for the joint Gauss–Newton design.
    expression_lower, expression_upper : ndarray, shape (E,), float64
        β's box, [0, 1].
    expression_sparsity : ndarray, shape (E,), float64
        λ of the Laplace prior per blendshape.
    """

    def __init__(self, model: SparseModel, config: FitConfig) -> None:
        expression_count = model.expression_count
        if len(model.expression_names) != expression_count:
            raise ValueError(f"the model has {expression_count} blendshapes but {len(model.expression_names)} names")
        self.identity = np.ascontiguousarray(model.identity.transpose(2, 1, 0))
        self.expression = np.ascontiguousarray(model.expression.transpose(2, 1, 0))
        self.modes = np.concatenate([self.identity, self.expression], axis=2)
        self.expression_lower, self.expression_upper = np.zeros(expression_count), np.ones(expression_count)
        # The eyes' blendshapes (lids and gaze) are states of the eye, not shapes a face could have instead:
        # no sparsity. A sideways jaw or mouth must outweigh the turn of the head it could also be.
        self.expression_sparsity = config.expression_sparsity * np.array(
            [0.0 if name.startswith(EYELID_EXPRESSIONS) else
             config.sideways_sparsity if name in SIDEWAYS_EXPRESSIONS else 1.0 for name in model.expression_names])

    @staticmethod
    def weighted(basis: np.ndarray, rows: np.ndarray, pose: Pose, root_w: np.ndarray) -> np.ndarray:
        """The √w-weighted projected design of ``basis`` (3, R, K) at ``rows``; shape (2n, K), cm."""
        return root_w[:, None] * projected_basis(basis.take(rows, axis=1), pose)
