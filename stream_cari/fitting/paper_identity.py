"""The paper's identity method (section 2.1): each frame's identity from its sample faces, by eq. 5–6.

A round estimates the pose (scaled orthographic, eq. 2–4), then the
expression for that pose, then the identity as a combination of N sample
faces, a = (SᵀS)⁻¹ Sᵀ y (eq. 6). With N = 200 samples and 60 points × 2
coordinates = 120 equations SᵀS is singular, so the pseudo-inverse stands in
for the inverse. The identity is the frame's alone: there is no evidence to
gather over a video.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

from stream_cari.config import FitConfig
from stream_cari.fitting.camera import estimate_pose
from stream_cari.fitting.design import FitRound, ModeDesigns, RoundResult, image_residual, projected_basis, root_weights
from stream_cari.fitting.qp import add_to_diagonal, clip, solve_box_qp
from stream_cari.model.sparse import SparseModel
from stream_cari.types import Pose


class PaperIdentity:
    """Rounds of pose, expression, then identity by eq. 5–6 (``identity_method="paper"``).

    Parameters
    ----------
    model : SparseModel
    config : FitConfig
        ``paper_samples`` sample faces are drawn.
    designs : ModeDesigns
    """

    def __init__(self, model: SparseModel, config: FitConfig, designs: ModeDesigns) -> None:
        self.config = config
        self._mean = model.mean
        self._designs = designs
        # The paper's sample faces as coefficient vectors: S_i = mean + B c_i.
        self._sample_coefficients = model.sample_coefficients(config.paper_samples)

    def step(self, problem: FitRound) -> RoundResult:
        """The pose for the current face, then expression and identity for that pose.

        The identity is solved afresh whatever ``problem.solve_identity``
        says; the result carries no evidence.
        """
        targets, weights, rows = problem.targets, problem.weights, problem.rows
        pose = estimate_pose(targets, problem.current, weights)
        config = self.config
        root_w, residual, identity_design, expression_design = self._designs_at(targets, weights, pose, rows)
        expression = problem.expression
        if config.fit_expression:
            expression = self._solve_expression(expression_design, residual - identity_design @ problem.identity,
                                                1.0 / config.landmark_sigma_cm ** 2, expression)
        identity = self._solve_identity(identity_design, residual - expression_design @ expression, root_w, pose, rows)
        return RoundResult(pose, identity, expression, None)

    def identity_evidence(self, residual: np.ndarray, weights: np.ndarray, pose: Pose, rows: np.ndarray,
                          identity: np.ndarray, depth: np.ndarray | None = None,
                          depth_weights: np.ndarray | None = None) -> None:
        """None: the paper's identity is each frame's own, with no evidence to gather (and its eq. 5–6
        are in the image plane: the fitter gives this method no depth)."""
        return None

    def _designs_at(self, targets, weights, pose, rows):
        """√w-weighted residual to the mean face and the identity and expression designs, in cm."""
        designs = self._designs
        root_w = root_weights(weights)
        residual = root_w * image_residual(pose, self._mean[rows], targets)
        identity_design = designs.weighted(designs.identity, rows, pose, root_w)
        expression_design = designs.weighted(designs.expression, rows, pose, root_w)
        return root_w, residual, identity_design, expression_design

    def _solve_expression(self, design, residual, inverse_variance, start) -> np.ndarray:
        """Bounded ridge least squares for β ∈ [0, 1] alone."""
        designs = self._designs
        hessian = inverse_variance * design.T @ design
        add_to_diagonal(hessian, self.config.expression_prior)
        return solve_box_qp(hessian, inverse_variance * design.T @ residual - designs.expression_sparsity,
                            designs.expression_lower, designs.expression_upper, start=start)

    def _solve_identity(self, identity_design, residual, root_w, pose, rows) -> np.ndarray:
        """Eq. 5–6 over the sample faces, with the pseudo-inverse for the singular SᵀS.

        The solution a combines whole sample faces, mean included, so its
        mean weight Σa acts as a scale; we return the equivalent identity
        coefficients Cᵀa / Σa and let the camera scale absorb Σa.
        """
        samples = self._sample_coefficients
        mean_projected = root_w * projected_basis(self._mean[rows].T[:, :, None], pose)[:, 0]
        # Columns: each sample face projected without translation (eq. 2), in cm.
        design = mean_projected[:, None] + identity_design @ samples.T
        # residual is the landmarks minus the projected mean: add the mean back for S a.
        combination = np.linalg.pinv(design) @ (residual + mean_projected)
        mean_weight = combination.sum()
        if abs(mean_weight) < 1e-6:
            raise ValueError("the paper's solution gives the mean face no weight")
        return clip(samples.T @ combination / mean_weight, -self.config.identity_limit, self.config.identity_limit)
