"""The one module that wires the stages together.

Today: source → face tracking → One Euro smoothing → SMM fit → (landmark
drawing) → sink, with per-stage timings and a report of what went in and out;
and the single-photo mode (landmarks → fit → JSON and dense mesh).

The fit runs BLAS on one thread: its products are small, and OpenBLAS's
threads made them ten times slower on two cores.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from threadpoolctl import ThreadpoolController

from stream_cari.assets import load_face_model
from stream_cari.config import FitConfig, TrackingConfig
from stream_cari.errors import InputError
from stream_cari.fitting.morphable import FitResult, MorphableFitter
from stream_cari.fitting.smoothing import OneEuroFilter
from stream_cari.io.mesh import check_mesh_path, write_mesh
from stream_cari.io.overlay import draw_landmarks
from stream_cari.io.sinks import open_sink, write_file_atomic
from stream_cari.io.sources import open_source
from stream_cari.model.face_model import FaceModel
from stream_cari.model.layouts import IBUG_LEFT_EYE_OUTER, IBUG_RIGHT_EYE_OUTER
from stream_cari.model.sparse import SparseModel
from stream_cari.types import FaceResult, Frame, TrackedFace
from stream_cari.vision.tracking import FaceTracker, box_around
from stream_cari.warp.dense import DenseFaceBuilder

STAGES = ("decode", "detect", "landmarks", "smoothing", "fit", "draw", "encode")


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
        self.last_smoothing_ms = 0.0

    def reset(self) -> None:
        self.tracker.reset()
        self.filter.reset()
        self._track_id = None

    def __call__(self, frame: Frame) -> FaceResult:
        result = self.tracker.track(frame.image)
        start = time.perf_counter()
        try:
            if not result:
                self.filter.reset()
                self._track_id = None
                return result
            if not self.config.smoothing.enabled:
                return result
            return FaceResult(self._smooth(result.face, frame.timestamp_s), result.detected)
        finally:
            self.last_smoothing_ms = (time.perf_counter() - start) * 1e3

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

    Parameters
    ----------
    config : FitConfig
    face_model : FaceModel, optional
        Default: :func:`stream_cari.assets.load_face_model`.
    """

    def __init__(self, config: FitConfig = FitConfig(), face_model: FaceModel | None = None) -> None:
        self.face_model = face_model or load_face_model()
        self.sparse_model = SparseModel.from_face_model(self.face_model)
        self.fitter = MorphableFitter(self.sparse_model, config)
        self._blas = ThreadpoolController()
        self._track_id: int | None = None
        self.last_fit_ms = 0.0

    def reset(self) -> None:
        self.fitter.reset()
        self._track_id = None

    def __call__(self, face: TrackedFace | None, accumulate: bool = True) -> FitResult:
        start = time.perf_counter()
        try:
            if face is None:
                self.reset()
                return FitResult(pose=None, reason="no face")
            if face.track_id != self._track_id:
                # A new person (or the same one re-acquired): their identity evidence starts again.
                self.fitter.reset()
                self._track_id = face.track_id
            with self._blas.limit(limits=1, user_api="blas"):
                return self.fitter.fit(face.sparse60, accumulate=accumulate)
        finally:
            self.last_fit_ms = (time.perf_counter() - start) * 1e3


def fit_json(fit: FitResult, expression_names: tuple[str, ...]) -> dict:
    """Per-face fit fields of the JSON outputs: pose and expression (or why there is none)."""
    if not fit:
        return {"pose": None, "expression": None, "fit_failure": fit.reason}
    return {"pose": fit.pose.as_json(),
            "expression": {name: round(float(w), 4) for name, w in zip(expression_names, fit.expression)},
            "reprojection_px": round(fit.reprojection_px, 3)}


@dataclass
class JobReport:
    """What a run read, wrote and how long each stage took."""

    input: str
    frames_in: int = 0
    frames_out: int = 0
    frames_with_face: int = 0
    detections: int = 0
    frames_in_header: int = 0
    warnings: list[str] = field(default_factory=list)
    stage_ms: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})
    wall_s: float = 0.0

    def summary(self) -> dict:
        """JSON-ready figures: counts, per-stage median and p95 ms, fps."""
        stages = {}
        for name, values in self.stage_ms.items():
            if values:
                stages[name] = {"median_ms": float(np.median(values)), "p95_ms": float(np.percentile(values, 95)),
                                "frames": len(values)}
        return {"input": self.input, "frames_in": self.frames_in, "frames_out": self.frames_out,
                "frames_with_face": self.frames_with_face, "detections": self.detections,
                "frames_in_header": self.frames_in_header, "warnings": self.warnings, "stages": stages,
                "wall_s": self.wall_s, "fps": self.frames_in / self.wall_s if self.wall_s > 0 else 0.0}


def face_json(face: TrackedFace) -> dict:
    """The per-face record of ``stream-cari landmarks --json``."""
    return {"box": face.box.as_list(), "score": float(face.presence),
            "ibug68": np.round(face.ibug68.astype(np.float64), 3).tolist(),
            "sparse60": np.round(face.sparse60.astype(np.float64), 3).tolist(),
            "mesh468": np.round(face.mesh468.astype(np.float64), 3).tolist()}


def _timed_frames(source, report: JobReport) -> Iterator[Frame]:
    frames = iter(source)
    while True:
        start = time.perf_counter()
        frame = next(frames, None)
        if frame is None:
            return
        report.stage_ms["decode"].append((time.perf_counter() - start) * 1e3)
        yield frame


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON under a temporary name and rename it into place."""
    write_file_atomic(path, json.dumps(data).encode())


def run_landmarks(input_path: str | Path | None = None, camera: int | None = None, *,
                  config: TrackingConfig = TrackingConfig(), fit_config: FitConfig = FitConfig(),
                  json_path: Path | None = None,
                  video_path: Path | None = None, max_frames: int | None = None,
                  progress: Callable[[int, int, float], None] | None = None) -> JobReport:
    """Track landmarks through an input; write JSON and/or a video with them drawn.

    Parameters
    ----------
    input_path, camera
        The source (see :func:`stream_cari.io.sources.open_source`).
    config : TrackingConfig
    fit_config : FitConfig
        The SMM fit behind the JSON's per-frame pose and expression.
    json_path : Path, optional
        Per-frame landmarks, pose and expression in the documented JSON layout.
    video_path : Path, optional
        The input with the landmarks drawn; audio copied through.
    max_frames : int, optional
        Stop after this many frames (cameras run until stopped otherwise).
    progress : callable, optional
        Called as ``progress(frames_done, frames_expected, elapsed_s)``.

    Returns
    -------
    JobReport

    Raises
    ------
    InputError
        Bad input, or an input that yields no frame; no output is left behind.
    OutputError
        An output that cannot be written; no partial file is left behind.
    """
    source = open_source(input_path, camera)
    report = JobReport(input=str(source.path), frames_in_header=getattr(source, "frames_in_header", 0))
    stage = LandmarkStage(config)
    fit_stage = FitStage(fit_config) if json_path is not None else None
    frames_json = []
    started = time.perf_counter()
    with source:
        sink = None
        if video_path is not None:
            sink = open_sink(video_path, source.size, source.fps, audio_from=source.audio_path,
                             single_frame=source.is_still)
        try:
            for frame in _timed_frames(source, report):
                result = stage(frame)
                report.frames_in += 1
                report.detections += int(result.detected)
                report.frames_with_face += int(bool(result))
                report.stage_ms["landmarks"].append(stage.tracker.last_landmarks_ms)
                report.stage_ms["smoothing"].append(stage.last_smoothing_ms)
                if result.detected:
                    report.stage_ms["detect"].append(stage.tracker.last_detect_ms)
                if fit_stage is not None:
                    fit = fit_stage(result.face)
                    report.stage_ms["fit"].append(fit_stage.last_fit_ms)
                    faces = [face_json(result.face) | fit_json(fit, fit_stage.sparse_model.expression_names)
                             ] if result else []
                    frames_json.append({"index": frame.index, "timestamp_s": frame.timestamp_s, "faces": faces})
                if sink is not None:
                    start = time.perf_counter()
                    drawn = draw_landmarks(frame.image, result.face)
                    report.stage_ms["draw"].append((time.perf_counter() - start) * 1e3)
                    start = time.perf_counter()
                    sink.write(drawn)
                    report.stage_ms["encode"].append((time.perf_counter() - start) * 1e3)
                    report.frames_out += 1
                if progress is not None:
                    progress(report.frames_in, report.frames_in_header, time.perf_counter() - started)
                if max_frames is not None and report.frames_in >= max_frames:
                    break
            if report.frames_in == 0:
                raise InputError(f"input {source.path}: no frame could be decoded")
            if sink is not None:
                sink.close()
        except BaseException:
            if sink is not None:
                sink.abort()
            raise
    decode_error = getattr(source, "decode_error", None)
    if decode_error:
        report.warnings.append(f"decoding stopped after {report.frames_in} frames: {decode_error}")
    if max_frames is None and report.frames_in_header and report.frames_in != report.frames_in_header:
        report.warnings.append(f"the container claims {report.frames_in_header} frames; "
                               f"{report.frames_in} decoded and processed")
    if json_path is not None:
        write_json_atomic(json_path, {"input": str(source.path), "fps": source.fps, "frames": frames_json})
    report.wall_s = time.perf_counter() - started
    return report


def photo_json(source_path: Path, size: tuple[int, int], face: TrackedFace, fit: FitResult,
               expression_names: tuple[str, ...], dense_source: str) -> dict:
    """The record of ``stream-cari photo --json``."""
    def rounded(array: np.ndarray, digits: int) -> list:
        return np.round(np.asarray(array, np.float64), digits).tolist()

    return {"input": str(source_path), "image_size": list(size), "box": face.box.as_list(),
            "landmarks_ibug68_px": rounded(face.ibug68, 3),
            "pose": fit.pose.as_json(), "identity": rounded(fit.identity, 5),
            "expression": {name: round(float(w), 5) for name, w in zip(expression_names, fit.expression)},
            "sparse60_3d_cm": rounded(fit.sparse60, 5), "ibug68_3d_cm": rounded(fit.ibug68, 5),
            "reprojection_px": round(fit.reprojection_px, 4), "dense_source": dense_source}


def run_photo(image_path: str | Path, *, config: TrackingConfig = TrackingConfig(),
              fit_config: FitConfig = FitConfig(), json_path: Path | None = None,
              mesh_path: Path | None = None) -> dict:
    """The paper's single-photo mode: landmarks → SMM fit → JSON and the dense fitted mesh.

    Parameters
    ----------
    image_path : str or Path
        One image file.
    config : TrackingConfig
    fit_config : FitConfig
        ``dense_source`` picks the mesh written to ``mesh_path``.
    json_path : Path, optional
        The fit (see :func:`photo_json`).
    mesh_path : Path, optional
        ``.obj`` or ``.glb``: the dense fitted face with UVs, in metres.

    Returns
    -------
    dict
        The JSON record.

    Raises
    ------
    InputError
        Not an image, an unreadable image, or no face in it.
    OutputError
        An output that cannot be written; nothing is left under its name.
    """
    check_mesh_path(mesh_path)
    source = open_source(image_path)
    with source:
        if not source.is_still:
            raise InputError(f"input {source.path}: photo takes one image; use `stream-cari landmarks` for video")
        frame = next(iter(source))
    stage = LandmarkStage(config)
    fit_stage = FitStage(fit_config)
    result = stage(frame)
    if not result:
        raise InputError(f"input {source.path}: no face found ({result.reason})")
    fit = fit_stage(result.face, accumulate=False)
    if not fit:
        raise InputError(f"input {source.path}: the face model could not be fitted ({fit.reason})")
    record = photo_json(source.path, frame.size, result.face, fit, fit_stage.sparse_model.expression_names,
                        fit_config.dense_source)
    if mesh_path is not None:
        model = fit_stage.face_model
        dense = DenseFaceBuilder(model).build(fit_config.dense_source, fit.identity, fit.expression, fit.sparse60)
        write_mesh(mesh_path, dense, model.triangles, model.triangle_uvs, model.uvs)
    if json_path is not None:
        write_json_atomic(json_path, record)
    return record
