"""Fitting the sparse morphable model to 2D landmarks: pose, identity, expression.

The paper (section 2.1) writes a sparse face as a combination of N sample
faces, S_new = S a (eq. 1), projects it orthographically (eq. 2), aligns scale
and offset (eq. 4) and solves the least squares (eq. 5) by the normal
equations a = (SᵀS)⁻¹ Sᵀ y (eq. 6). With N = 200 samples and 60 points × 2
coordinates = 120 equations, SᵀS is 200 × 200 with rank at most 120:
singular, so eq. 6 has no unique solution (the test suite shows the rank).

We fit ICT's PCA modes instead, each one standard deviation, with their
N(0, 1) prior: the MAP estimate minimises

    |A α − r|² / σ² + |α|²,   A = s Π R B,

one regularised solve (AᵀA/σ² + I) α = Aᵀr/σ², as eos's
``fit_shape_to_landmarks_linear``. Residuals are divided by the camera scale
first, so σ is in model centimetres whatever the face's size in the frame.

**The landmarks.** By default the fit takes the face-mesh network's own
points as fixed points of the ICT surface (:mod:`stream_cari.model.correspondence`),
not the paper's 60 mapped from them: the mapping's jaw is 11–15 % of the eye
distance off, and its cheek contour must slide to the silhouette as the head
turns, which is where a turning head's phantom expressions came from. The
paper's 60 with the sliding contour stay selectable (``landmarks="sparse60"``):
each Gauss–Newton round then re-chooses the silhouette vertex of each cheek
contour point for the current pose (contour fitting as in eos).

**Expressions.** Expression weights β ∈ [0, 1] (blendshapes C, ridge γ, and a
Laplace prior λ Σβ that makes them sparse) are solved jointly with α: one
box-constrained quadratic program in (α, β),

    min |A α + C β − r|²/σ² + |α|² + γ|β|² + 2λ Σβ,   0 ≤ β ≤ 1,

because solving them in turn lets the first absorb what belongs to the other
(a wide mouth read as a smile). The sparsity is the neutral hypothesis: a
blendshape must pay for itself, so a trait of the person (a long chin, full
cheeks) stays identity instead of an open jaw with a closed mouth over it or
a puffed cheek; the eyes' blendshapes (lids and gaze) are exempt (a blink is
the eye's state, not a shape a face could have instead). The pose starts from the
scaled-orthographic solve of :mod:`stream_cari.fitting.camera`; then each
Gauss–Newton round solves pose increments, α and β together (alternating pose
and shape instead zig-zags: scale and face size pull on each other).
Landmarks far off (Huber) are down-weighted and missing ones (NaN) dropped, so
wild input gives a bounded, finite fit.

**Over a video** the identity is one person's, shared by every frame, and the
expression is each frame's. :class:`MorphableFitter` gathers the identity's
normal equations by view (:mod:`stream_cari.fitting.evidence`): each view
counts for one frame (its frames averaged) however long it is held, and all
views together for a few, so a still stretch does not pile up one view's
errors as identity and a head turn adds what the new views show. Pose and expression follow the (causally smoothed) landmarks
of each frame. A video frame starts from the last frame's pose, contour and
shape (one closed-form scale and offset) unless the head moved too far for
that; the re-weighted linear pose solves are for the first frame, a photo, or
a jump. Such a warm frame solves pose and expression with the identity held
(the same Gauss–Newton round without the identity's 100 columns), then adds
its identity evidence at that pose and expression and takes the identity the
gathered evidence gives, not re-solved jointly with each frame's expression
(which let it soak up a smile one frame and give it back the next).

Pure numpy/scipy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stream_cari.config import FitConfig
from stream_cari.fitting.camera import estimate_pose, refine_scale_translation, rotation_from_vector
from stream_cari.fitting.evidence import ViewEvidence
from stream_cari.fitting.qp import add_to_diagonal, cholesky, cholesky_solve, clip, solve_box_qp, whiten
from stream_cari.model.sparse import SLIDING_CONTOUR, SPARSE_POINT_COUNT, SparseModel
from stream_cari.types import Pose

#: A fit needs at least this many usable landmarks (a pose has 6 degrees of freedom).
MIN_LANDMARKS = 8
#: Floor (pixels) of the robust error scale, so a perfect fit does not
#: down-weight every landmark for sub-pixel residuals.
ROBUST_SCALE_FLOOR_PX = 1.0
#: The MAD of a normal distribution is 0.6745 σ.
MAD_TO_SIGMA = 1.4826
#: Iteratively re-weighted pose solves before the shape is touched.
ROBUST_POSE_ROUNDS = 2
#: Pose increments of a Gauss–Newton step: rotation (3), relative scale (1), translation (2).
POSE_PARAMETERS = 6
#: A video frame starts from the last frame's rotation while the landmarks' median distance from it
#: (after scale and offset) stays below this, in model cm: a turn of about 4° a frame.
WARM_START_MAX_CM = 0.5
#: Blendshapes that the expression sparsity leaves alone (by name prefix): the eyelids' and the gaze's.
EYELID_EXPRESSIONS = ("eyeBlink", "eyeSquint", "eyeWide", "eyeLook")
#: A vanishing ridge on the pose increments, so the solve stays defined with few landmarks.
POSE_RIDGE = 1e-9


@dataclass(frozen=True)
class FitResult:
    """One frame's fit, or the reason there is none (``bool(result)`` is False).

    Attributes
    ----------
    pose : Pose or None
    identity : ndarray, shape (100,), float64
        ICT identity coefficients (standard deviations).
    expression : ndarray, shape (E,), float64
        Blendshape weights in [0, 1], in ``SparseModel.expression_names`` order.
    sparse60 : ndarray, shape (60, 3), float64
        The fitted sparse face S_p at the 60 fixed sparse vertices, model space, cm.
    ibug68 : ndarray, shape (68, 3), float64
        The fitted model at ICT's 68 landmark vertices, model space, cm.
    matched_rows : ndarray, shape (U,), int64
        Model rows matched to the U landmarks used (``MorphableFitter.used_points``; with
        ``landmarks="sparse60"`` all 60, the contour on the silhouette).
    reprojection_px : float
        Mean distance between the landmarks used and the projected fit.
    weights : ndarray, shape (U,), float64
        Final weights of the landmarks used (0: missing; below the point's own weight: down-weighted).
    reason : str
        Why there is no fit; empty otherwise.
    """

    pose: Pose | None
    identity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    expression: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sparse60: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ibug68: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    matched_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    reprojection_px: float = float("nan")
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reason: str = ""

    def __bool__(self) -> bool:
        return self.pose is not None


def root_weights(weights: np.ndarray) -> np.ndarray:
    """√w per image row in the order of :func:`image_residual`; (n,) → (2n,)."""
    root = np.sqrt(weights)
    return np.concatenate((root, root))


def image_residual(pose: Pose, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Targets minus projected points over the pose scale, in model cm; (n, 3), (n, 2) → (2n,).

    Rows x0, …, x_{n−1}, then y0, …, y_{n−1}: the order of :func:`projected_basis`.
    """
    return ((targets - pose.project(points)) / pose.scale).T.reshape(-1)


def image_distances(pose: Pose, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Pixel distance of each projected model point from its target; (n, 3), (n, 2) → (n,)."""
    offset = pose.project(points) - targets
    return np.hypot(offset[:, 0], offset[:, 1])


def median(values: np.ndarray) -> float:
    """The median of a 1-D array by partial sorting: ten times cheaper than ``np.median`` for 60 values."""
    count = values.size
    middle = np.partition(values, [(count - 1) // 2, count // 2])
    return 0.5 * float(middle[(count - 1) // 2] + middle[count // 2])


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


class MorphableFitter:
    """Fits the SMM frame after frame, accumulating identity evidence.

    Parameters
    ----------
    model : SparseModel
    config : FitConfig
    """

    def __init__(self, model: SparseModel, config: FitConfig = FitConfig()) -> None:
        self.model = model
        self.config = config
        # Coefficient axis last and contiguous: a shape at any rows is one matrix product.
        self._identity = np.ascontiguousarray(model.identity.transpose(1, 2, 0))
        self._expression = np.ascontiguousarray(model.expression.transpose(1, 2, 0))
        # The same by axis, (3, R, K), for projections (see ``projected_basis``); identity and expression
        # together for the Gauss–Newton design.
        self._identity_by_axis = np.ascontiguousarray(model.identity.transpose(2, 1, 0))
        self._expression_by_axis = np.ascontiguousarray(model.expression.transpose(2, 1, 0))
        self._modes_by_axis = np.concatenate([self._identity_by_axis, self._expression_by_axis], axis=2)
        self._candidates = np.concatenate(model.candidate_rows)
        # Per sliding contour point, its candidates' positions in ``_candidates``, padded with its last one
        # (a repeat never wins argmax over the first occurrence), and the side of the face it is on.
        starts = np.cumsum([0] + [c.size for c in model.candidate_rows])
        widest = max(c.size for c in model.candidate_rows)
        self._candidate_table = np.array([np.minimum(np.arange(start, start + widest), end - 1)
                                          for start, end in zip(starts[:-1], starts[1:])])
        self._candidate_side = np.sign(model.mean[SLIDING_CONTOUR, 0])[:, None]
        identity_count, expression_count = model.identity_count, model.expression_count
        if len(model.expression_names) != expression_count:
            raise ValueError(f"the model has {expression_count} blendshapes but {len(model.expression_names)} names")
        self._expression_lower, self._expression_upper = np.zeros(expression_count), np.ones(expression_count)
        # The eyes' blendshapes (lids and gaze) are states of the eye, not shapes a face could have instead:
        # no sparsity.
        self._expression_sparsity = config.expression_sparsity * np.array(
            [0.0 if name.startswith(EYELID_EXPRESSIONS) else 1.0 for name in model.expression_names])
        # The model rows the landmarks are matched to before any silhouette choice, and each one's weight
        # (σ folded in, so that both layouts share the landmark sigma of the design).
        # Points of weight 0 (face-mesh points left out of the fit) are dropped from the input.
        if config.landmarks == "mesh":
            self._input_count = model.mesh_rows.size
            self._used_points = np.flatnonzero(model.mesh_weights > 0.0)
            self._fixed_rows = model.mesh_rows[self._used_points]
            self._point_weights = (model.mesh_weights[self._used_points]
                                   * (config.landmark_sigma_cm / config.mesh_sigma_cm) ** 2)
        else:
            self._input_count = SPARSE_POINT_COUNT
            self._used_points = np.arange(SPARSE_POINT_COUNT)
            self._fixed_rows = model.sparse_rows
            self._point_weights = np.ones(SPARSE_POINT_COUNT)
        self._neutral_cache: tuple[np.ndarray, np.ndarray] | None = None
        self._evidence = ViewEvidence(identity_count, config.view_bin_deg, config.frames_per_view,
                                      config.max_evidence_frames)
        self.reset()
        if config.identity_method == "paper":
            # The paper's sample faces as coefficient vectors: S_i = mean + B c_i.
            self._sample_coefficients = model.sample_coefficients(config.paper_samples)

    def reset(self) -> None:
        """Forget the accumulated identity (the tracked person changed)."""
        self._evidence.reset()
        self.frames_accumulated = 0
        # Video frames since the identity was last solved and its evidence added.
        self._frames_since_evidence = 0
        # Seeds the expression QP's active set only; the optimum does not depend on it.
        self._last_expression = np.zeros(self.model.expression_count)
        # The last video frame's pose, contour rows and identity: where the next frame's fit starts.
        self._previous: tuple[Pose, np.ndarray, np.ndarray] | None = None

    @property
    def identity_estimate(self) -> np.ndarray:
        """The identity the accumulated evidence alone gives; shape (100,)."""
        posterior = self._evidence.normal
        add_to_diagonal(posterior, 1.0)
        estimate = cholesky_solve(cholesky(posterior), self._evidence.rhs)
        return clip(estimate, -self.config.identity_limit, self.config.identity_limit)

    def shape(self, identity: np.ndarray, expression: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Model shape at ``rows`` (default: every row of the SMM); shape (n, 3), cm."""
        neutral, expression_modes = self._neutral(identity), self._expression
        if rows is not None:
            neutral, expression_modes = neutral[rows], expression_modes[rows]
        return neutral + (expression_modes.reshape(-1, expression.size) @ expression).reshape(-1, 3)

    def _neutral(self, identity: np.ndarray) -> np.ndarray:
        """Mean plus identity modes at every row, (R, 3), kept for the last identity asked for.

        A video frame holds one identity through its warm start, its
        Gauss–Newton steps and the pipeline's smoothed shape: five shapes a
        frame, each re-adding a hundred modes, where the 53 expressions change.
        """
        cached = self._neutral_cache
        if cached is None or not np.array_equal(cached[0], identity):
            # As one (3R × K) matrix–vector product: numpy's stacked (R, 3, K) @ (K,) is twice as slow.
            offset = self._identity.reshape(-1, identity.size) @ identity
            neutral = (self.model.mean.reshape(-1) + offset).reshape(-1, 3)
            cached = self._neutral_cache = (np.array(identity, np.float64), neutral)
        return cached[1]

    def silhouette_rows(self, pose: Pose, shape: np.ndarray) -> np.ndarray:
        """Model rows for the 60 landmarks, each sliding contour point on the silhouette.

        For a contour point on the subject's right (left) cheek the silhouette
        is the candidate furthest towards the face's right (left) in the image.

        Parameters
        ----------
        pose : Pose
        shape : ndarray, shape (R, 3)
            The face at every SMM row (:meth:`shape` with no rows), cm.

        Returns
        -------
        ndarray, shape (60,), int64
        """
        rows = self.model.sparse_rows.copy()
        # Each candidate's camera-plane position along the face's own left (the model x axis seen by the
        # camera, so roll does not matter), signed towards the point's side.
        left = pose.rotation[:2].T @ pose.rotation[:2, 0]
        outward = self._candidate_side * (shape[self._candidates] @ left)[self._candidate_table]
        best = np.argmax(outward, axis=1)
        rows[SLIDING_CONTOUR] = self._candidates[self._candidate_table[np.arange(best.size), best]]
        return rows

    def landmark_rows(self, pose: Pose, shape: np.ndarray) -> np.ndarray:
        """The model rows of the landmarks this frame: the face-mesh points' fixed rows, or the 60 with the
        contour on the silhouette (:meth:`silhouette_rows`); shape (P,), int64."""
        if self.config.landmarks == "mesh":
            return self._fixed_rows
        return self.silhouette_rows(pose, shape)

    @property
    def point_count(self) -> int:
        """How many landmarks :meth:`fit` takes: 468 face-mesh points or the paper's 60."""
        return int(self._input_count)

    @property
    def used_points(self) -> np.ndarray:
        """Which of the :attr:`point_count` landmarks the fit uses, in the order of its rows; (U,), int64."""
        return self._used_points

    def project_landmarks(self, pose: Pose, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
        """The forward model: where the landmarks of a face fall in the image.

        The face-mesh network's 468 points, or the paper's 60 with the contour
        on the silhouette for this pose, as a landmark detector marks them
        (:attr:`point_count`). Shape (P, 2), pixels, y down.
        """
        shape = self.shape(identity, expression)
        if self.config.landmarks == "mesh":
            return pose.project(shape[self.model.mesh_rows])
        return pose.project(shape[self.silhouette_rows(pose, shape)])

    def fit(self, points: np.ndarray, accumulate: bool = True) -> FitResult:
        """Fit one frame's landmarks.

        Parameters
        ----------
        points : ndarray, shape (P, 2) or (P, 3)
            Image pixels, y down (a third column, the mesh depth, is ignored):
            the face-mesh network's 468 points (``landmarks="mesh"``) or the
            sparse-60 layout (:attr:`point_count`); NaN rows are missing.
        accumulate : bool
            Add this frame's identity evidence to the running sum (video); a
            single photo fit leaves it out.

        Returns
        -------
        FitResult
            Falsy, with a reason, when too few landmarks are usable.
        """
        points = np.asarray(points, np.float64)
        if points.ndim != 2 or points.shape[0] != self.point_count or points.shape[1] not in (2, 3):
            raise ValueError(f"points must have shape ({self.point_count}, 2) or ({self.point_count}, 3), "
                             f"got {points.shape}")
        points = points[self._used_points, :2]
        valid = np.isfinite(points).all(axis=1)
        if np.count_nonzero(valid) < MIN_LANDMARKS:
            return FitResult(pose=None, reason=f"only {np.count_nonzero(valid)} usable landmarks "
                                               f"(need {MIN_LANDMARKS})")
        model, config = self.model, self.config
        targets = np.where(valid[:, None], points, 0.0)
        weights = np.where(valid, self._point_weights, 0.0)
        try:
            start = self._warm_start(targets, valid) if self._previous is not None else None
            if start is not None:
                pose, rows, identity, expression, shape, weights = start
            else:
                if self.frames_accumulated:
                    identity, expression = self.identity_estimate, self._last_expression
                else:
                    identity, expression = np.zeros(model.identity_count), np.zeros(model.expression_count)
                rows = self._fixed_rows.copy()
                shape = self.shape(identity, expression)
                # Down-weight wild landmarks before they shape anything: re-weighted pose solves.
                for _ in range(ROBUST_POSE_ROUNDS):
                    pose = estimate_pose(targets, shape[rows], weights)
                    weights = self._robust_weights(valid, image_distances(pose, shape[rows], targets))
            # A warm video frame fits pose and expression to the settled identity; the identity follows the
            # evidence accumulated below.
            solve_identity = start is None
            evidence = None
            for _ in range(config.video_iterations if self.frames_accumulated else config.iterations):
                rows = self.landmark_rows(pose, shape)
                if config.identity_method == "paper":
                    pose = estimate_pose(targets, shape[rows], weights)
                    identity, expression = self._paper_step(targets, weights, pose, rows, identity, expression)
                else:
                    pose, identity, expression, evidence = self._gauss_newton_step(
                        targets, weights, pose, rows, shape[rows], identity, expression, solve_identity)
                shape = self.shape(identity, expression)
                residual = image_residual(pose, shape[rows], targets)
                weights = self._robust_weights(valid, pose.scale * np.hypot(residual[:rows.size], residual[rows.size:]))
            if (accumulate and not solve_identity and config.identity_method == "map"
                    and self._frames_since_evidence + 1 >= config.identity_interval):
                evidence = self._identity_evidence(residual, weights, pose, rows, identity)
        except (ValueError, np.linalg.LinAlgError) as exc:
            return FitResult(pose=None, reason=f"the fit failed: {exc}")
        self._last_expression = expression
        if accumulate:
            if config.identity_method == "map" and evidence is not None:
                # This frame's evidence stands for the frames since the last (nearly the same views).
                yaw, pitch, _ = pose.euler_degrees()
                self._evidence.add(*evidence, yaw, pitch, frames=self._frames_since_evidence + 1)
                self.frames_accumulated += 1
                self._frames_since_evidence = 0
                if not solve_identity:
                    identity = self.identity_estimate
                    shape = self.shape(identity, expression)
            else:
                self._frames_since_evidence += 1
            self._previous = (pose, rows, identity)
        error = image_distances(pose, shape[rows], targets)[valid]
        return FitResult(pose=pose, identity=identity, expression=expression,
                         sparse60=shape[model.sparse_rows], ibug68=shape[model.landmark_rows],
                         matched_rows=rows, reprojection_px=float(error.sum()) / error.size, weights=weights)

    def _identity_evidence(self, residual, weights, pose, rows, identity):
        """This frame's identity normal equations with its pose and expression held: (AᵀWA/σ², AᵀWr/σ²).

        r is the residual to the face without its identity, mean + Cβ. It is found from the residual
        of the whole face fitted with ``identity`` (α), which the robust weights needed anyway:
        r = residual + Aα, so AᵀWr/σ² = AᵀW residual/σ² + (AᵀWA/σ²) α.
        """
        # √(w/σ²), so that the products come out divided by σ².
        root_w = root_weights(weights) / self.config.landmark_sigma_cm
        design = root_w[:, None] * projected_basis(self._identity_by_axis.take(rows, axis=1), pose)
        normal = design.T @ design
        return normal, design.T @ (root_w * residual) + normal @ identity

    def _warm_start(self, targets, valid):
        """Start a video frame from the last one's fit, or None when the face moved too far for that.

        The last rotation, with this frame's scale and offset (a closed form),
        is close enough to weigh the landmarks robustly and to linearise about
        while the head turns by less than about ``WARM_START_MAX_CM`` of
        landmark motion a frame; a faster turn starts over from the linear pose.
        """
        previous_pose, rows, identity = self._previous
        expression = self._last_expression
        shape = self.shape(identity, expression)
        points = shape[rows]
        pose = refine_scale_translation(targets, points, previous_pose.rotation, valid.astype(np.float64))
        error = image_distances(pose, points, targets)
        if median(error[valid]) > WARM_START_MAX_CM * pose.scale:
            return None
        weights = self._robust_weights(valid, error)
        return pose, rows, identity, expression, shape, weights

    def _designs(self, targets, weights, pose, rows):
        """√w-weighted residual to the mean face and the identity and expression designs, in cm."""
        root_w = root_weights(weights)
        residual = root_w * image_residual(pose, self.model.mean[rows], targets)
        identity_design = root_w[:, None] * projected_basis(self._identity_by_axis.take(rows, axis=1), pose)
        expression_design = root_w[:, None] * projected_basis(self._expression_by_axis.take(rows, axis=1), pose)
        return root_w, residual, identity_design, expression_design

    def _gauss_newton_step(self, targets, weights, pose, rows, current, identity, expression, solve_identity=True):
        """One joint Gauss–Newton step in pose, identity and expression (MAP).

        Linearised about the current pose and shape X₀, the landmarks are

            (x − t − sΠR X̄)/s ≈ ΠR B α + ΠR C β + δ ΠR X₀ + Π(ω × R X₀) + Δt/s,

        linear in the rotation increment ω, the relative scale change δ, the
        translation change Δt and the (absolute) coefficients α, β. Solving
        them together avoids the slow zig-zag of alternating pose and shape
        (scale and face size pull on each other). One design matrix holds all
        of them, so one Gram product gives every block; the unbounded block
        (pose, α) is eliminated by its Schur complement, leaving a box QP in β.

        With ``solve_identity`` False the identity stays as given (its modes
        leave the design, a fifth of the work) and there is no evidence.

        Returns the new pose, identity and expression, and this frame's
        identity evidence (AᵀWA/σ², AᵀW(r − J Δpose − Cβ)/σ²) for the running sum, or None.
        """
        config = self.config
        count = rows.size
        # √(w/σ²): the Gram matrix and right-hand side come out divided by σ².
        root_w = root_weights(weights) / config.landmark_sigma_cm
        if solve_identity:
            modes, base = self._modes_by_axis, self.model.mean[rows]
        else:
            modes = self._expression_by_axis
            base = self._neutral(identity)[rows]
        residual = root_w * image_residual(pose, base, targets)
        # Columns: pose increments (ω₀, ω₁, ω₂, δ, Δt/s), identity modes (when solved), expression
        # blendshapes; rows x0, …, x_{n−1}, y0, …, y_{n−1}, image plane, y down.
        design = np.empty((2 * count, POSE_PARAMETERS + modes.shape[2]))
        pose_block = design[:, :POSE_PARAMETERS].reshape(2, count, POSE_PARAMETERS)
        vx, vy, vz = (current @ pose.rotation.T).T
        # Π(e_k × v) for ω, Πv for δ, the identity for Δt/s.
        pose_block[0, :, 0], pose_block[0, :, 1], pose_block[0, :, 2] = 0.0, vz, -vy
        pose_block[0, :, 3], pose_block[0, :, 4], pose_block[0, :, 5] = vx, 1.0, 0.0
        pose_block[1, :, 0], pose_block[1, :, 1], pose_block[1, :, 2] = vz, 0.0, -vx
        pose_block[1, :, 3], pose_block[1, :, 4], pose_block[1, :, 5] = -vy, 0.0, 1.0
        design[:, POSE_PARAMETERS:] = projected_basis(modes.take(rows, axis=1), pose)
        design *= root_w[:, None]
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
                - self._expression_sparsity
            expression = solve_box_qp(expression_hessian, expression_linear, self._expression_lower,
                                      self._expression_upper, start=expression)
        free_linear -= cross @ expression
        solution = cholesky_solve(factor, free_linear)
        pose_step = solution[:POSE_PARAMETERS]
        omega, delta, shift = pose_step[:3], pose_step[3], pose_step[4:]
        # A product of two rotations: orthonormal to rounding, no SVD needed (over a million frames the
        # drift stays below 1e-9).
        rotation = rotation_from_vector(omega) @ pose.rotation
        new_pose = Pose(rotation, pose.translation + pose.scale * shift, pose.scale * (1.0 + delta))
        if not solve_identity:
            return new_pose, identity, expression, None
        identity = clip(solution[POSE_PARAMETERS:], -config.identity_limit, config.identity_limit)
        # Aᵀ W (r − J Δpose − C β)/σ², from the Gram's blocks instead of the design.
        explained = linear[identity_block] - gram[identity_block, :POSE_PARAMETERS] @ pose_step \
            - gram[identity_block, free:] @ expression
        return new_pose, identity, expression, (identity_normal, explained)

    def _paper_step(self, targets, weights, pose, rows, identity, expression):
        """Expression, then identity by the paper's eq. 5–6, for a fixed pose."""
        config = self.config
        root_w, residual, identity_design, expression_design = self._designs(targets, weights, pose, rows)
        if config.fit_expression:
            expression = self._solve_expression(expression_design, residual - identity_design @ identity,
                                                1.0 / config.landmark_sigma_cm ** 2, expression)
        identity = self._solve_identity_paper(identity_design, residual - expression_design @ expression,
                                              root_w, pose, rows)
        return identity, expression

    def _solve_expression(self, design, residual, inverse_variance, start) -> np.ndarray:
        """Bounded ridge least squares for β ∈ [0, 1] alone (the paper mode's step)."""
        hessian = inverse_variance * design.T @ design
        add_to_diagonal(hessian, self.config.expression_prior)
        return solve_box_qp(hessian, inverse_variance * design.T @ residual - self._expression_sparsity,
                            self._expression_lower, self._expression_upper, start=start)

    def _solve_identity_paper(self, identity_design, residual, root_w, pose, rows) -> np.ndarray:
        """Eq. 5–6 over the sample faces, with the pseudo-inverse for the singular SᵀS.

        The solution a combines whole sample faces, mean included, so its
        mean weight Σa acts as a scale; we return the equivalent identity
        coefficients Cᵀa / Σa and let the camera scale absorb Σa.
        """
        samples = self._sample_coefficients
        mean_projected = root_w * projected_basis(self.model.mean[rows].T[:, :, None], pose)[:, 0]
        # Columns: each sample face projected without translation (eq. 2), in cm.
        design = mean_projected[:, None] + identity_design @ samples.T
        # residual is the landmarks minus the projected mean: add the mean back for S a.
        combination = np.linalg.pinv(design) @ (residual + mean_projected)
        mean_weight = combination.sum()
        if abs(mean_weight) < 1e-6:
            raise ValueError("the paper's solution gives the mean face no weight")
        return clip(samples.T @ combination / mean_weight, -self.config.identity_limit, self.config.identity_limit)

    def _robust_weights(self, valid, error) -> np.ndarray:
        """Huber weights from the reprojection errors (pixels, (n,)); 0 for missing landmarks."""
        scale = max(MAD_TO_SIGMA * median(error[valid]), ROBUST_SCALE_FLOOR_PX)
        threshold = self.config.robust_threshold * scale
        weights = np.minimum(1.0, threshold / np.maximum(error, 1e-12))
        return np.where(valid, weights * self._point_weights, 0.0)
