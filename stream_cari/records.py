"""The JSON records of ``stream-cari landmarks``, ``photo`` and ``fit``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stream_cari.fitting.morphable import FitResult
from stream_cari.stages import FitStage
from stream_cari.types import TrackedFace


def face_json(face: TrackedFace) -> dict:
    """The per-face landmark record of ``stream-cari landmarks --json``."""
    return {"box": face.box.as_list(), "score": float(face.presence),
            "ibug68": np.round(face.ibug68.astype(np.float64), 3).tolist(),
            "sparse60": np.round(face.sparse60.astype(np.float64), 3).tolist(),
            "mesh468": np.round(face.mesh468.astype(np.float64), 3).tolist()}


def fit_json(fit: FitResult, expression_names: tuple[str, ...]) -> dict:
    """Per-face fit fields of the JSON outputs: pose and expression (or why there is none)."""
    if not fit:
        return {"pose": None, "expression": None, "fit_failure": fit.reason}
    return {"pose": fit.pose.as_json(),
            "expression": {name: round(float(w), 4) for name, w in zip(expression_names, fit.expression)},
            "reprojection_px": round(fit.reprojection_px, 3)}


def rounded(array: np.ndarray, digits: int) -> list:
    return np.round(np.asarray(array, np.float64), digits).tolist()


def neutral_landmarks(fit_stage: FitStage, identity: np.ndarray) -> np.ndarray:
    """The person's face without expression (mean plus identity modes) at ICT's 68 landmark vertices;
    (68, 3) cm, model space."""
    model = fit_stage.sparse_model
    return fit_stage.fitter.shape(identity, np.zeros(model.expression_count), model.landmark_rows)


def photo_json(source_path: Path, size: tuple[int, int], face: TrackedFace, fit: FitResult,
               expression_names: tuple[str, ...], dense_source: str, neutral_ibug68: np.ndarray) -> dict:
    """The record of ``stream-cari photo --json``."""
    return {"input": str(source_path), "image_size": list(size), "box": face.box.as_list(),
            "landmarks_ibug68_px": rounded(face.ibug68, 3),
            "pose": fit.pose.as_json(), "identity": rounded(fit.identity, 5),
            "expression": {name: round(float(w), 5) for name, w in zip(expression_names, fit.expression)},
            "sparse60_3d_cm": rounded(fit.sparse60, 5), "sparse60_detail_cm": rounded(fit.detail60, 5),
            "ibug68_3d_cm": rounded(fit.ibug68, 5),
            "neutral_ibug68_3d_cm": rounded(neutral_ibug68, 5),
            "reprojection_px": round(fit.reprojection_px, 4), "dense_source": dense_source}
