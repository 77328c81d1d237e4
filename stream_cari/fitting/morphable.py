"""Fitting the sparse morphable model to landmarks: pose, identity, expression.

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
network's relative depth of those points can be a weak cue too (with a
``depth_sigma_cm`` above 0 and a ``mesh_depth``; off by default, see
:class:`~stream_cari.config.FitConfig`): :mod:`stream_cari.model.mesh_depth`
gives its scale and the offset against ICT's surface that every face shares,
the frame's own offset is free, and a depth far off is weighed down or left
out. A single view leaves a face's relief to the prior; the depth pins part of it.
The network's 2D points are not quite those surface points: as the head
turns they move as points of the network's own relief do, and where that
relief differs from ICT's, a turned face's points are partly read as a jaw
and a mouth moved sideways with the turn. ``network_relief`` matches each
point where that relief puts it instead: its surface point moved along the
model's depth by the offset every face shares
(:meth:`SparseModel.with_mesh_relief`; off by default, see
:class:`~stream_cari.config.FitConfig`).
The paper's 60 with the sliding contour stay selectable (``landmarks="sparse60"``):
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
the eye's state, not a shape a face could have instead), and the jaw's and the
mouth's sideways ones pay ``sideways_sparsity`` times more (in the image they
move the points as a small turn of the head does, and took what the fit missed
of a turn). The pose starts from the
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

The rounds themselves are the identity method's (``FitConfig.identity_method``):
:mod:`stream_cari.fitting.map_identity` (the above) or
:mod:`stream_cari.fitting.paper_identity` (the paper's eq. 5–6, each frame on
its own); what a track carries from frame to frame is a
:class:`~stream_cari.fitting.track.TrackState`.

Pure numpy/scipy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stream_cari.config import FitConfig
from stream_cari.fitting.camera import estimate_pose, refine_scale_translation
from stream_cari.fitting.design import FitRound, ModeDesigns, depth_residual, image_residual
from stream_cari.fitting.detail import LandmarkDetail, PoseDrift
from stream_cari.fitting.map_identity import MapIdentity
from stream_cari.fitting.paper_identity import PaperIdentity
from stream_cari.fitting.track import LastFrame, TrackState
from stream_cari.model.linear_shape import LinearShape
from stream_cari.model.mesh_depth import MeshDepth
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
#: Floor (model cm) of the depth's robust error scale: a face-mesh point's depth, its shared offset
#: taken off, errs by about 0.2 cm (``benchmarks/fit_mesh_depth.py``).
DEPTH_ROBUST_SCALE_FLOOR_CM = 0.1
#: A depth this far (model cm) from the fitted face's, after the frame's offset, is no point of a face:
#: it is left out rather than weighed down.
MAX_DEPTH_ERROR_CM = 10.0
#: A video frame starts from the last frame's rotation while the landmarks' median distance from it
#: (after scale and offset) stays below this, in model cm: a turn of about 4° a frame.
WARM_START_MAX_CM = 0.5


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
    detail60 : ndarray, shape (60, 3), float64
        The person's landmark detail at the 60 sparse points, model space, cm:
        what the landmarks show and the fitted face does not
        (:mod:`stream_cari.fitting.detail`), the track's running mean over a
        video (the latest ``DETAIL_AVERAGING_FRAMES``), the frame's own for a photo;
        less the people's drift with the yaw where the fitter was given it.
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
    detail60: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    matched_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    reprojection_px: float = float("nan")
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reason: str = ""

    def __bool__(self) -> bool:
        return self.pose is not None


def image_distances(pose: Pose, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Pixel distance of each projected model point from its target; (n, 3), (n, 2) → (n,)."""
    offset = pose.project(points) - targets
    return np.hypot(offset[:, 0], offset[:, 1])


def median(values: np.ndarray) -> float:
    """The median of a 1-D array by partial sorting, without ``np.median``'s full sort and checks."""
    count = values.size
    middle = np.partition(values, [(count - 1) // 2, count // 2])
    return 0.5 * float(middle[(count - 1) // 2] + middle[count // 2])


class MorphableFitter:
    """Fits the SMM frame after frame, accumulating identity evidence.

    Parameters
    ----------
    model : SparseModel
    config : FitConfig
    detail_drift : PoseDrift, optional
        The people's landmark detail per degree of yaw, taken off each
        frame's (:mod:`stream_cari.fitting.detail`); None keeps it.
    mesh_depth : MeshDepth, optional
        How the face-mesh network's depth relates to the model's. With it,
        a fit of the face-mesh points by the MAP identity takes their depth
        too, at ``config.depth_sigma_cm`` (> 0); None fits the image plane alone.
        Its offsets place the face-mesh points at the network's relief
        (``config.network_relief``; None there: the packaged relation).

    Attributes
    ----------
    model : SparseModel
        The model the landmarks are matched to: ``model``, its face-mesh
        points at the network's relief where ``config.network_relief`` says so.
    track : TrackState
        The tracked person's state: identity evidence, where the next frame starts.
    method : MapIdentity or PaperIdentity
        The identity method of ``config.identity_method``, which solves each round.
    """

    def __init__(self, model: SparseModel, config: FitConfig = FitConfig(),
                 detail_drift: PoseDrift | None = None, mesh_depth: MeshDepth | None = None) -> None:
        surface = model
        if config.takes_relief:
            model = model.with_mesh_relief((mesh_depth or MeshDepth.load()).offset_cm)
        self.model = model
        self.config = config
        self._shape = LinearShape(model.mean, model.identity, model.expression, layout="modes_last")
        self._candidates = np.concatenate(model.candidate_rows)
        # Per sliding contour point, its candidates' positions in ``_candidates``, padded with its last one
        # (a repeat never wins argmax over the first occurrence), and the side of the face it is on.
        starts = np.cumsum([0] + [c.size for c in model.candidate_rows])
        widest = max(c.size for c in model.candidate_rows)
        self._candidate_table = np.array([np.minimum(np.arange(start, start + widest), end - 1)
                                          for start, end in zip(starts[:-1], starts[1:])])
        self._candidate_side = np.sign(model.mean[SLIDING_CONTOUR, 0])[:, None]
        designs = ModeDesigns(model, config)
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
        # The network's depth, where the fit takes it, counts (mesh σ / depth σ)² of its point's weight.
        self._mesh_depth = mesh_depth if config.takes_depth else None
        self._depth_share = (config.mesh_sigma_cm / config.depth_sigma_cm) ** 2 if self._mesh_depth else 0.0
        # At the network's relief the matched rows hold the shared offset already.
        self._depth_offset = None
        if self._mesh_depth:
            self._depth_offset = (np.zeros(self._used_points.size) if config.takes_relief
                                  else mesh_depth.offset_cm[self._used_points])
        # The detail is spread from where each point is on the face: its surface point.
        self._detail = LandmarkDetail(surface.mean[self._fixed_rows], model.mean[model.sparse_rows],
                                      same_points=config.landmarks == "sparse60", drift=detail_drift)
        self.track = TrackState(model.identity_count, model.expression_count, config)
        self._held_identity: np.ndarray | None = None
        if config.held_identity is not None:
            self._held_identity = np.asarray(config.held_identity, np.float64)
            if self._held_identity.shape != (model.identity_count,):
                raise ValueError(f"config.held_identity must have the model's {model.identity_count} coefficients, "
                                 f"got {self._held_identity.size}")
        self._held_detail = None if config.held_detail is None else np.asarray(config.held_detail, np.float64)
        self.method: MapIdentity | PaperIdentity
        if config.identity_method == "paper":
            self.method = PaperIdentity(model, config, designs)
        else:
            self.method = MapIdentity(model, config, designs, self._shape, self.track.evidence)

    def reset(self) -> None:
        """Forget the accumulated identity (the tracked person changed)."""
        self.track.reset()

    def shape(self, identity: np.ndarray, expression: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Model shape at ``rows`` (default: every row of the SMM); shape (n, 3), cm.

        A video frame holds one identity through its warm start, its rounds
        and the smoothed shape, so mean + B α is kept for the last identity
        (:class:`~stream_cari.model.linear_shape.LinearShape`).
        """
        return self._shape.shape(identity, expression, rows)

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
            Image pixels, y down, and the face-mesh network's relative depth
            (image pixels, growing away from the camera; taken only by the
            face-mesh MAP fit with a ``mesh_depth`` and ``depth_sigma_cm`` > 0,
            otherwise ignored): the network's 468 points (``landmarks="mesh"``)
            or the sparse-60 layout (:attr:`point_count`); NaN rows are missing.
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
        depths = None
        if self._mesh_depth is not None and points.shape[1] == 3:
            depths = self._mesh_depth.model_depth_px(points[self._used_points, 2])
        points = points[self._used_points, :2]
        valid = np.isfinite(points).all(axis=1)
        if np.count_nonzero(valid) < MIN_LANDMARKS:
            return FitResult(pose=None, reason=f"only {np.count_nonzero(valid)} usable landmarks "
                                               f"(need {MIN_LANDMARKS})")
        model, config, track, held = self.model, self.config, self.track, self._held_identity
        targets = np.where(valid[:, None], points, 0.0)
        weights = np.where(valid, self._point_weights, 0.0)
        if depths is not None:
            depth_valid = valid & np.isfinite(depths)
            depths = np.where(depth_valid, depths, 0.0)
        try:
            start = self._warm_start(targets, valid) if track.last_frame is not None else None
            if start is not None:
                pose, rows, identity, expression, shape, weights = start
            else:
                if held is not None:
                    identity, expression = held, np.zeros(model.expression_count)
                elif track.frames_accumulated:
                    identity, expression = track.identity_estimate, track.last_expression
                else:
                    identity, expression = np.zeros(model.identity_count), np.zeros(model.expression_count)
                rows = self._fixed_rows.copy()
                shape = self.shape(identity, expression)
                # Down-weight wild landmarks before they shape anything: re-weighted pose solves.
                for _ in range(ROBUST_POSE_ROUNDS):
                    pose = estimate_pose(targets, shape[rows], weights)
                    weights = self._robust_weights(valid, image_distances(pose, shape[rows], targets))
            # A warm video frame fits pose and expression to the settled identity; the identity follows the
            # evidence accumulated below. A held identity is never solved for, nor moved by evidence.
            solve_identity = start is None and held is None
            settled = track.frames_accumulated or (held is not None and start is not None)
            evidence = None
            for _ in range(config.video_iterations if settled else config.iterations):
                rows = self.landmark_rows(pose, shape)
                depth_weights = None if depths is None else self._depth_weights(weights, depth_valid, pose,
                                                                                shape[rows], depths)
                result = self.method.step(FitRound(targets, weights, pose, rows, shape[rows], identity, expression,
                                                   solve_identity, depths, self._depth_offset, depth_weights))
                pose, identity, expression, evidence = result.pose, result.identity, result.expression, result.evidence
                shape = self.shape(identity, expression)
                residual = image_residual(pose, shape[rows], targets)
                weights = self._robust_weights(valid, pose.scale * np.hypot(residual[:rows.size], residual[rows.size:]))
            if accumulate and not solve_identity and held is None and track.evidence_due(config.identity_interval):
                depth = None
                if depths is not None:
                    depth_weights = self._depth_weights(weights, depth_valid, pose, shape[rows], depths)
                    depth = depth_residual(pose, shape[rows], depths, self._depth_offset, depth_weights)
                evidence = self.method.identity_evidence(residual, weights, pose, rows, identity, depth,
                                                         depth_weights)
        except (ValueError, np.linalg.LinAlgError) as exc:
            return FitResult(pose=None, reason=f"the fit failed: {exc}")
        if not (pose.scale > 0.0 and np.isfinite(pose.scale) and np.isfinite(pose.rotation).all()
                and np.isfinite(pose.translation).all() and np.isfinite(identity).all()
                and np.isfinite(expression).all()):
            return FitResult(pose=None, reason="the fit diverged")
        track.last_expression = expression
        if accumulate:
            if evidence is not None:
                track.add_evidence(evidence, pose)
                if not solve_identity:
                    identity = track.identity_estimate
                    shape = self.shape(identity, expression)
            else:
                track.skip_evidence()
            track.last_frame = LastFrame(pose, rows, identity)
        residual = image_residual(pose, shape[rows], targets)
        if self._held_detail is not None:
            detail = self._held_detail
        else:
            detail = self._detail.frame_detail(pose, residual, weights / self._point_weights)
            if accumulate:
                track.detail.add(detail)
                detail = track.detail.mean
        error = pose.scale * np.hypot(residual[:rows.size], residual[rows.size:])[valid]
        return FitResult(pose=pose, identity=identity, expression=expression,
                         sparse60=shape[model.sparse_rows], ibug68=shape[model.landmark_rows], detail60=detail,
                         matched_rows=rows, reprojection_px=float(error.sum()) / error.size, weights=weights)

    def _warm_start(self, targets, valid):
        """Start a video frame from the last one's fit, or None when the face moved too far for that.

        The last rotation, with this frame's scale and offset (a closed form),
        is close enough to weigh the landmarks robustly and to linearise about
        while the head turns by less than about ``WARM_START_MAX_CM`` of
        landmark motion a frame; a faster turn starts over from the linear pose.
        """
        last = self.track.last_frame
        previous_pose, rows, identity = last.pose, last.rows, last.identity
        expression = self.track.last_expression
        shape = self.shape(identity, expression)
        points = shape[rows]
        pose = refine_scale_translation(targets, points, previous_pose.rotation, valid.astype(np.float64))
        error = image_distances(pose, points, targets)
        if median(error[valid]) > WARM_START_MAX_CM * pose.scale:
            return None
        weights = self._robust_weights(valid, error)
        return pose, rows, identity, expression, shape, weights

    def _depth_weights(self, weights: np.ndarray, depth_valid: np.ndarray, pose: Pose, points: np.ndarray,
                       depths: np.ndarray) -> np.ndarray:
        """√ of each depth's weight, 1/cm: its point's weight (the image plane's robust weight too) at
        σ = ``depth_sigma_cm``, times a Huber weight of the depth's own error about the median's.

        A depth further than ``MAX_DEPTH_ERROR_CM`` from the fitted face's, or not finite, counts for
        nothing: one wild depth must not carry the pose or the identity off.
        """
        error = depths / pose.scale - self._depth_offset - points @ pose.rotation[2]
        usable = depth_valid & np.isfinite(error)
        if not usable.any():
            return np.zeros_like(weights)
        error = np.abs(error - median(error[usable]))
        usable &= error < MAX_DEPTH_ERROR_CM
        if not usable.any():
            return np.zeros_like(weights)
        scale = max(MAD_TO_SIGMA * median(error[usable]), DEPTH_ROBUST_SCALE_FLOOR_CM)
        huber = np.minimum(1.0, self.config.robust_threshold * scale / np.maximum(error, 1e-12))
        return np.where(usable, np.sqrt(weights * self._depth_share * huber), 0.0) / self.config.landmark_sigma_cm

    def _robust_weights(self, valid, error) -> np.ndarray:
        """Huber weights from the reprojection errors (pixels, (n,)); 0 for missing landmarks."""
        scale = max(MAD_TO_SIGMA * median(error[valid]), ROBUST_SCALE_FLOOR_PX)
        threshold = self.config.robust_threshold * scale
        weights = np.minimum(1.0, threshold / np.maximum(error, 1e-12))
        return np.where(valid, weights * self._point_weights, 0.0)
