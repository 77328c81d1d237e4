"""The stages before the GL side of a frame: landmarks, the SMM fit, the fitted and caricature meshes.

Each is a small object with a ``reset``, called once a frame, timing its
steps into the frame's :class:`~stream_cari.timings.FrameTimings`;
:mod:`stream_cari.pipeline` wires them to the render stage.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import replace

import numpy as np
from threadpoolctl import ThreadpoolController

from stream_cari.assets import load_face_model
from stream_cari.config import FitConfig, SmoothingConfig, TrackingConfig
from stream_cari.fitting.camera import nearest_rotation
from stream_cari.fitting.morphable import FitResult, MorphableFitter
from stream_cari.fitting.smoothing import OneEuroFilter, PoseExpressionSmoother
from stream_cari.model.face_model import FaceModel
from stream_cari.model.layouts import IBUG_LEFT_EYE_OUTER, IBUG_RIGHT_EYE_OUTER
from stream_cari.model.linear_shape import LinearShape
from stream_cari.model.mesh_depth import MeshDepth
from stream_cari.model.population import PopulationNorm
from stream_cari.model.sparse import SparseModel
from stream_cari.timings import FrameTimings
from stream_cari.types import FaceResult, Frame, Pose, TrackedFace
from stream_cari.vision.tracking import FaceTracker, box_around
from stream_cari.warp.caricature import CaricatureParams, caricature_sparse, departure_faces
from stream_cari.warp.dense import DenseFaceBuilder


class LandmarkStage:
    """Tracking plus causal smoothing: one frame in, one :class:`FaceResult` out.

    Parameters
    ----------
    config : TrackingConfig
    tracker : FaceTracker, optional
        A prebuilt tracker (to share loaded networks).
    """

    def __init__(self, config: TrackingConfig = TrackingConfig(), tracker: FaceTracker | None = None) -> None:
        self.config = config
        self.tracker = tracker or FaceTracker(config.detector, config.tracker)
        self.filter = OneEuroFilter(config.smoothing)
        self._track_id: int | None = None

    def reset(self) -> None:
        self.tracker.reset()
        self.filter.reset()
        self._track_id = None

    def __call__(self, frame: Frame, timings: FrameTimings | None = None) -> FaceResult:
        """The frame's face, smoothed; ``detect`` (when the detector ran), ``landmarks`` and
        ``smoothing`` milliseconds into ``timings``."""
        timings = FrameTimings() if timings is None else timings
        result = self.tracker.track(frame.image, timings)
        with timings.stage("smoothing"):
            if not result:
                self.filter.reset()
                self._track_id = None
                return result
            if not self.config.smoothing.enabled:
                return result
            return FaceResult(self._smooth(result.face, frame.timestamp_s), result.detected)

    def _smooth(self, face: TrackedFace, timestamp_s: float) -> TrackedFace:
        if face.track_id != self._track_id:
            self.filter.reset()
            self._track_id = face.track_id
        eye_distance = float(np.linalg.norm(face.ibug68[IBUG_RIGHT_EYE_OUTER] - face.ibug68[IBUG_LEFT_EYE_OUTER]))
        mesh = self.filter(face.mesh468, timestamp_s, eye_distance).astype(np.float32)
        layout = self.tracker.layout
        ibug68 = layout.ibug68(mesh)
        return replace(face, mesh468=mesh, ibug68=ibug68, sparse60=layout.sparse60(ibug68),
                       box=box_around(ibug68, face.presence))


class FitStage:
    """The SMM fit per frame, with the identity accumulated per tracked person.

    Pose and expression then go through causal One Euro filters (the landmark
    stage's parameters): the pose from landmarks wobbles more than they do.

    Parameters
    ----------
    config : FitConfig
    face_model : FaceModel, optional
        Default: :func:`stream_cari.assets.load_face_model`.
    smoothing : SmoothingConfig
        ``enabled=False`` passes pose and expression through as fitted.
    limit_blas : bool
        Hold BLAS to one thread during each fit (OpenBLAS's threads only
        wait on a 100-column problem). False when the caller already holds
        the limit around whole frames, as :class:`Pipeline` does: setting it
        has a cost of its own, paid there once a frame.
    raw_detail : bool
        Keep each frame's landmark detail as the residual gives it, without
        taking off the people's drift with the yaw (to measure that drift:
        ``benchmarks/fit_population_mean.py``).

    Attributes
    ----------
    keeps_detail : bool
        Whether fits carry the landmark detail. The population's detail and
        its drift were measured with the default fit (the face-mesh points,
        the MAP identity); the paper's 60 points or its eq. 6 err otherwise,
        and have no norm to depart from, so their fits' ``detail60`` is zero.
    """

    def __init__(self, config: FitConfig = FitConfig(), face_model: FaceModel | None = None,
                 smoothing: SmoothingConfig = SmoothingConfig(), limit_blas: bool = True,
                 raw_detail: bool = False) -> None:
        self.face_model = face_model or load_face_model()
        self.sparse_model = SparseModel.from_face_model(self.face_model)
        self.keeps_detail = config.landmarks == "mesh" and config.identity_method == "map"
        drift = None if raw_detail else PopulationNorm.load(identity_count=self.sparse_model.identity_count).drift
        depth = MeshDepth.load() if config.takes_depth else None
        self.fitter = MorphableFitter(self.sparse_model, config, detail_drift=drift, mesh_depth=depth)
        self.smoothing = smoothing
        self.smoother = PoseExpressionSmoother(smoothing)
        self._blas = ThreadpoolController() if limit_blas else None
        self._track_id: int | None = None

    def reset(self) -> None:
        self.fitter.reset()
        self.smoother.reset()
        self._track_id = None

    def __call__(self, face: TrackedFace | None, accumulate: bool = True, timestamp_s: float = 0.0,
                 timings: FrameTimings | None = None) -> FitResult:
        """Fit one frame's face (``None``: no face, which also resets the per-person state); its
        milliseconds into ``timings`` as ``fit``."""
        with (FrameTimings() if timings is None else timings).stage("fit"):
            if face is None:
                self.reset()
                return FitResult(pose=None, reason="no face")
            if face.track_id != self._track_id:
                # A new person (or the same one re-acquired): their identity evidence starts again.
                self.fitter.reset()
                self.smoother.reset()
                self._track_id = face.track_id
            with self._blas.limit(limits=1, user_api="blas") if self._blas else nullcontext():
                points = face.mesh468 if self.fitter.config.landmarks == "mesh" else face.sparse60
                fit = self.fitter.fit(points, accumulate=accumulate)
                if fit and not self.keeps_detail:
                    fit = replace(fit, detail60=np.zeros_like(fit.detail60))
                if fit and self.smoothing.enabled:
                    fit = self._smoothed(fit, timestamp_s)
                return fit

    def _smoothed(self, fit: FitResult, timestamp_s: float) -> FitResult:
        rotation, translation, scale, expression = self.smoother(
            fit.pose.rotation, fit.pose.translation, fit.pose.scale, fit.expression, timestamp_s)
        shape = self.fitter.shape(fit.identity, expression)
        return replace(fit, pose=Pose(nearest_rotation(rotation), translation, scale), expression=expression,
                       sparse60=shape[self.sparse_model.sparse_rows], ibug68=shape[self.sparse_model.landmark_rows])


class CaricatureStage:
    """Dense meshes from a fit: the person's (for texturing) and the caricature (eq. 13–16, then TPS).

    The caricature mesh is the fitted dense mesh plus the TPS displacement,
    anchored at the GFM's 60 sparse vertices, that takes its sparse points to
    S_c (products with the cached maps; the mouth socket's moves with the
    lips' opening: :meth:`DenseFaceBuilder.caricature_move`). S_a, the face the exaggeration
    departs from, is the params' norm: the population's mean face
    (:mod:`stream_cari.model.population`) or ICT's. With ``identity_only`` the
    exaggeration is of the neutral face mean + B α and the expression's offset
    is carried over unchanged (:func:`~stream_cari.warp.caricature.departure_faces`).
    Each frame builds only the builder's rows (what is drawn); :meth:`full_meshes`
    gives every vertex on demand.

    Parameters
    ----------
    sparse_model : SparseModel
    builder : DenseFaceBuilder
        The rows built every frame.
    dense_source : {"model", "tps"}
    params : CaricatureParams
    """

    def __init__(self, sparse_model: SparseModel, builder: DenseFaceBuilder, dense_source: str,
                 params: CaricatureParams = CaricatureParams()) -> None:
        self.builder = builder
        self.dense_source = dense_source
        self.params = params
        # mean + B α at the 60 sparse points, for the population's norm and each fit's neutral face.
        self._sparse_shape = LinearShape(sparse_model.mean, sparse_model.identity, sparse_model.expression,
                                         sparse_model.sparse_rows, layout="per_row")
        #: ICT's mean sparse face, (60, 3) float64 cm.
        self.mean_sparse = self._sparse_shape.mean
        population = PopulationNorm.load(identity_count=sparse_model.identity_count)
        #: S_a of eq. 13 under each norm (``CaricatureParams.norm``) and the landmark detail it has,
        #: each (60, 3) cm.
        # The people's mean detail is the landmarks' convention against ICT's surface, no one's trait:
        # it is taken off against either mean face.
        self.norm_sparse = {"ict": (self.mean_sparse, population.detail),
                            "population": (self._sparse_shape.neutral(population.identity), population.detail)}
        self._full_builder: DenseFaceBuilder | None = None

    def __call__(self, fit: FitResult, timings: FrameTimings | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The fitted and the caricature dense meshes at the builder's rows; each (R, 3), float32, model cm.

        The milliseconds of its three steps go into ``timings``: ``dense``
        (the fitted mesh), ``exaggerate`` (eq. 13–16) and ``tps`` (the warp).
        """
        return self._meshes(self.builder, fit, FrameTimings() if timings is None else timings)

    def full_meshes(self, fit: FitResult) -> tuple[np.ndarray, np.ndarray]:
        """The fitted and the caricature meshes of ``fit`` at every model vertex; each (V, 3), float32, model cm."""
        if self._full_builder is None:
            self._full_builder = DenseFaceBuilder(self.builder.model)
        return self._meshes(self._full_builder, fit, FrameTimings())

    def exaggerated_sparse(self, fit: FitResult) -> np.ndarray:
        """The sparse face the caricature mesh is warped to: the fitted S_p moved by eq. 13–16's
        S_c − S_p; (60, 3), float64, model cm."""
        norm, person = self.departure(fit)
        return fit.sparse60 + (caricature_sparse(norm, person, self.params, drawn=fit.sparse60) - person)

    def departure(self, fit: FitResult) -> tuple[np.ndarray, np.ndarray]:
        """S_a and S_p of eq. 13 for ``fit`` under the current params (:func:`departure_faces`); each
        (60, 3), float64, model cm."""
        return departure_faces(self.params, self.norm_sparse, fit.sparse60, self.neutral_sparse(fit), fit.detail60)

    def neutral_sparse(self, fit: FitResult) -> np.ndarray:
        """The fitted person without expression, mean + B α, at the 60 sparse points; (60, 3), float64, model cm."""
        return self._sparse_shape.neutral(fit.identity)

    def _meshes(self, builder: DenseFaceBuilder, fit: FitResult,
                timings: FrameTimings) -> tuple[np.ndarray, np.ndarray]:
        with timings.stage("dense"):
            fitted = builder.build(self.dense_source, fit.identity, fit.expression, fit.sparse60)
        with timings.stage("exaggerate"):
            norm, person = self.departure(fit)
            exaggerated = caricature_sparse(norm, person, self.params, drawn=fit.sparse60)
        with timings.stage("tps"):
            # The fitted mesh moved by the exaggeration's own displacement S_c − S_p: at strength 0 the
            # caricature is the fitted mesh itself, bit for bit (the mesh's anchors may stand a rounding or
            # a kept identity's 0.03 cm off S_p, and a displacement onto S_p would move the face by as much).
            caricature = fitted + builder.caricature_move(exaggerated - person).astype(np.float32)
        return fitted, caricature
