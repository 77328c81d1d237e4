"""The MAP identity method: joint Gauss–Newton rounds in pose, identity and expression.

Each round minimises, linearised about the current pose and shape,

    |A α + C β + J Δpose − r|²/σ² + |α|² + (the track's evidence on α) + γ|β|² + 2λ Σβ,   0 ≤ β ≤ 1,

with α's N(0, 1) prior (a regularised solve, as eos's
``fit_shape_to_landmarks_linear``) and each frame's identity normal
equations gathered over the video (:mod:`stream_cari.fitting.evidence`).
A warm video frame holds the identity and solves pose and expression only;
its identity evidence is then taken at that pose and expression.

Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np

from stream_cari.config import FitConfig
from stream_cari.fitting.camera import rotation_from_vector
from stream_cari.fitting.design import (FitRound, IdentityEvidence, ModeDesigns, RoundResult, depth_basis,
                                        depth_pose_columns, depth_residual, depth_rows,
                                        image_residual, projected_basis, root_weights)
from stream_cari.fitting.evidence import ViewEvidence
from stream_cari.fitting.qp import add_to_diagonal, cholesky, cholesky_solve, clip, solve_box_qp, whiten
from stream_cari.model.linear_shape import LinearShape
from stream_cari.model.sparse import SparseModel
from stream_cari.types import Pose

#: Pose increments of a Gauss–Newton step: rotation (3), relative scale (1), translation (2).
POSE_PARAMETERS = 6
#: A vanishing ridge on the pose increments, so the solve stays defined with few landmarks.
POSE_RIDGE = 1e-9


class MapIdentity:
    """Joint Gauss–Newton rounds with the identity's prior and the track's evidence (``identity_method="map"``).

    Parameters
    ----------
    model : SparseModel
    config : FitConfig
    designs : ModeDesigns
    shape : LinearShape
        The fitter's mean + B α + C β at the SMM's rows (``"modes_last"``).
    evidence : ViewEvidence
        The track's gathered identity evidence, read as part of the identity's
        prior; the fitter adds to it.
    """

    def __init__(self, model: SparseModel, config: FitConfig, designs: ModeDesigns, shape: LinearShape,
                 evidence: ViewEvidence) -> None:
        self.config = config
        self._mean = model.mean
        self._designs = designs
        self._shape = shape
        self._evidence = evidence

    def step(self, problem: FitRound) -> RoundResult:
        """One joint Gauss–Newton step in pose, identity and expression.

        Linearised about the current pose and shape X₀, the landmarks are

            (x − t − sΠR X̄)/s ≈ ΠR B α + ΠR C β + δ ΠR X₀ + Π(ω × R X₀) + Δt/s,

        linear in the rotation increment ω, the relative scale change δ, the
        translation change Δt and the (absolute) coefficients α, β. Solving
        them together avoids the slow zig-zag of alternating pose and shape
        (scale and face size pull on each other). One design matrix holds all
        of them, so one Gram product gives every block; the unbounded block
        (pose, α) is eliminated by its Schur complement, leaving a box QP in β.

        With ``problem.solve_identity`` False the identity stays as given (its
        modes leave the design, a fifth of the work) and there is no evidence.

        Returns
        -------
        RoundResult
            The new pose, identity and expression, and this frame's identity
            evidence (AᵀWA/σ², AᵀW(r − J Δpose − Cβ)/σ²) for the running sum, or None.
        """
        config, designs = self.config, self._designs
        targets, weights, pose, rows, current = problem.targets, problem.weights, problem.pose, problem.rows, problem.current
        identity, expression, solve_identity = problem.identity, problem.expression, problem.solve_identity
        count = rows.size
        # √(w/σ²): the Gram matrix and right-hand side come out divided by σ².
        root_w = root_weights(weights) / config.landmark_sigma_cm
        if solve_identity:
            modes, base = designs.modes, self._mean[rows]
        else:
            modes = designs.expression
            base = self._shape.neutral(identity)[rows]
        residual = root_w * image_residual(pose, base, targets)
        # Columns: pose increments (ω₀, ω₁, ω₂, δ, Δt/s), identity modes (when solved), expression
        # blendshapes; rows x0, …, x_{n−1}, y0, …, y_{n−1}, image plane, y down (then, with the network's
        # depth, z0, …, z_{n−1}, model depth, its offset taken off).
        design = np.empty((2 * count, POSE_PARAMETERS + modes.shape[2]))
        pose_block = design[:, :POSE_PARAMETERS].reshape(2, count, POSE_PARAMETERS)
        rotated = current @ pose.rotation.T
        vx, vy, vz = rotated.T
        # Π(e_k × v) for ω, Πv for δ, the identity for Δt/s.
        pose_block[0, :, 0], pose_block[0, :, 1], pose_block[0, :, 2] = 0.0, vz, -vy
        pose_block[0, :, 3], pose_block[0, :, 4], pose_block[0, :, 5] = vx, 1.0, 0.0
        pose_block[1, :, 0], pose_block[1, :, 1], pose_block[1, :, 2] = vz, 0.0, -vx
        pose_block[1, :, 3], pose_block[1, :, 4], pose_block[1, :, 5] = -vy, 0.0, 1.0
        at_rows = modes.take(rows, axis=1)
        design[:, POSE_PARAMETERS:] = projected_basis(at_rows, pose)
        design *= root_w[:, None]
        if problem.depths is not None:
            depth_w = problem.depth_weights
            depth_design = np.empty((count, design.shape[1]))
            depth_design[:, :POSE_PARAMETERS] = depth_rows(
                depth_pose_columns(rotated, problem.depth_offset), depth_w)
            depth_design[:, POSE_PARAMETERS:] = depth_basis(at_rows, pose, depth_w)
            design = np.vstack((design, depth_design))
            residual = np.concatenate((residual, depth_residual(pose, base, problem.depths, problem.depth_offset,
                                                                 depth_w)))
        gram = design.T @ design
        linear = design.T @ residual
        free = POSE_PARAMETERS + (identity.size if solve_identity else 0)
        identity_block = slice(POSE_PARAMETERS, free)
        free_hessian = gram[:free, :free].copy()
        add_to_diagonal(free_hessian, POSE_RIDGE, stop=POSE_PARAMETERS)
        free_linear = linear[:free].copy()
        if solve_identity:
            identity_normal = gram[identity_block, identity_block].copy()
            free_hessian[identity_block, identity_block] += self._evidence.normal
            add_to_diagonal(free_hessian, 1.0, start=POSE_PARAMETERS)
            free_linear[identity_block] += self._evidence.rhs
        cross = gram[:free, free:]
        factor = cholesky(free_hessian)
        if config.fit_expression:
            # Schur complement of the free block, Cᵀ F⁻¹ C = WᵀW with W = U⁻ᵀ C (F = UᵀU).
            whitened_cross = whiten(factor, cross)
            expression_hessian = gram[free:, free:] - whitened_cross.T @ whitened_cross
            add_to_diagonal(expression_hessian, config.expression_prior)
            expression_linear = linear[free:] - whitened_cross.T @ whiten(factor, free_linear) \
                - designs.expression_sparsity
            expression = solve_box_qp(expression_hessian, expression_linear, designs.expression_lower,
                                      designs.expression_upper, start=expression)
        free_linear -= cross @ expression
        solution = cholesky_solve(factor, free_linear)
        pose_step = solution[:POSE_PARAMETERS]
        omega, delta, shift = pose_step[:3], pose_step[3], pose_step[4:]
        # A product of two rotations: orthonormal to rounding, no SVD needed (over a million frames the
        # drift stays below 1e-9).
        rotation = rotation_from_vector(omega) @ pose.rotation
        new_pose = Pose(rotation, pose.translation + pose.scale * shift, pose.scale * (1.0 + delta))
        if not solve_identity:
            return RoundResult(new_pose, identity, expression, None)
        identity = clip(solution[POSE_PARAMETERS:], -config.identity_limit, config.identity_limit)
        # Aᵀ W (r − J Δpose − C β)/σ², from the Gram's blocks instead of the design.
        explained = linear[identity_block] - gram[identity_block, :POSE_PARAMETERS] @ pose_step \
            - gram[identity_block, free:] @ expression
        return RoundResult(new_pose, identity, expression, IdentityEvidence(identity_normal, explained))

    def identity_evidence(self, residual: np.ndarray, weights: np.ndarray, pose: Pose, rows: np.ndarray,
                          identity: np.ndarray, depth: np.ndarray | None = None,
                          depth_weights: np.ndarray | None = None) -> IdentityEvidence:
        """This frame's identity normal equations with its pose and expression held: (AᵀWA/σ², AᵀWr/σ²).

        r is the residual to the face without its identity, mean + Cβ. It is found from the residual
        of the whole face fitted with ``identity`` (α), which the robust weights needed anyway:
        r = residual + Aα, so AᵀWr/σ² = AᵀW residual/σ² + (AᵀWA/σ²) α.

        Parameters
        ----------
        residual : ndarray, shape (2U,)
            :func:`~stream_cari.fitting.design.image_residual` of the fitted face at ``rows``, cm.
        weights : ndarray, shape (U,)
        pose : Pose
        rows : ndarray, shape (U,), int64
        identity : ndarray, shape (K,)
        depth : ndarray, shape (U,), optional
            :func:`~stream_cari.fitting.design.depth_residual` of the fitted face at ``rows``
            (weighted by ``depth_weights``), where the fit takes the network's depth.
        depth_weights : ndarray, shape (U,), optional
            √ of each depth's weight, 1/cm; given with ``depth``.
        """
        # √(w/σ²), so that the products come out divided by σ².
        root_w = root_weights(weights) / self.config.landmark_sigma_cm
        design = self._designs.weighted(self._designs.identity, rows, pose, root_w)
        normal = design.T @ design
        rhs = design.T @ (root_w * residual)
        if depth is not None:
            depth_design = depth_basis(self._designs.identity.take(rows, axis=1), pose, depth_weights)
            normal = normal + depth_design.T @ depth_design
            rhs = rhs + depth_design.T @ depth
        return IdentityEvidence(normal, rhs + normal @ identity)
