"""Helpers shared by the benchmarks: where the test data is, and reading it."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stream_cari.model.correspondence import similarity_transform
from stream_cari.model.layouts import IBUG_LEFT_EYE_OUTER, IBUG_RIGHT_EYE_OUTER
from stream_cari.types import FaceBox, FaceResult
from stream_cari.vision.tracking import STILL_SETTLE_PASSES, FaceTracker

SHARED_ENV = "STREAM_CARI_SHARED"
REPO_ROOT = Path(__file__).resolve().parent.parent
RESULTS_DIR = REPO_ROOT / "benchmarks" / "results"


def similarity_aligned(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``source`` moved by the least-squares similarity onto ``target`` (Umeyama 1991); (n, d) points, d = 2 or 3."""
    scale, rotation, translation = similarity_transform(source, target)
    return scale * source @ rotation.T + translation


def aligned_error_mm(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Mean point distance after aligning ``estimate`` onto ``truth`` (both cm), in mm."""
    return float(np.linalg.norm(similarity_aligned(estimate, truth) - truth, axis=1).mean() * 10.0)


def shared_dir() -> Path:
    """The test-data folder: ``$STREAM_CARI_SHARED``, default ``../shared`` beside the repo."""
    return Path(os.environ.get(SHARED_ENV, REPO_ROOT.parent / "shared"))


def linked_clips(scratch: Path, clips: list[Path]) -> Path:
    """A folder ``clips`` under ``scratch`` holding a link to each of ``clips``: a batch's input folder."""
    folder = scratch / "clips"
    folder.mkdir()
    for clip in clips:
        (folder / clip.name).symlink_to(clip)
    return folder


def read_pts(path: Path, one_based: bool) -> np.ndarray:
    """Points of an iBUG ``.pts`` file, shape (N, 2), float64, 0-based pixel coordinates."""
    body = path.read_text().split("{", 1)[1].split("}", 1)[0]
    points = np.array(body.split(), dtype=np.float64).reshape(-1, 2)
    return points - 1.0 if one_based else points


@dataclass(frozen=True)
class AnnotatedFace:
    name: str
    image: np.ndarray
    points: np.ndarray
    manual: bool
    source: str

    @property
    def eye_distance(self) -> float:
        return float(np.linalg.norm(self.points[IBUG_RIGHT_EYE_OUTER] - self.points[IBUG_LEFT_EYE_OUTER]))


def annotated_faces() -> list[AnnotatedFace]:
    """Every face in ``shared/faces/index.json``; empty when the folder is absent."""
    folder = shared_dir() / "faces"
    if not (folder / "index.json").is_file():
        return []
    faces = []
    for entry in json.loads((folder / "index.json").read_text()):
        faces.append(AnnotatedFace(
            name=entry["name"],
            image=cv2.imread(str(folder / entry["image"]), cv2.IMREAD_COLOR),
            points=read_pts(folder / entry["points"], entry["one_based_coords"]),
            manual=entry["annotation"].startswith("manual"),
            source=entry["source"].split()[0],
        ))
    return faces


def detection_for(face: AnnotatedFace, boxes: list[FaceBox]) -> FaceBox | None:
    """The detection whose centre is nearest the annotation's, if it covers it."""
    centre = face.points.mean(axis=0)
    covering = [b for b in boxes if b.x <= centre[0] <= b.x + b.width and b.y <= centre[1] <= b.y + b.height]
    if not covering:
        return None
    return min(covering, key=lambda b: np.hypot(*np.subtract(b.centre, centre)))


def track_annotated(face: AnnotatedFace, tracker: FaceTracker) -> FaceResult | None:
    """The tracker's landmarks on an annotated photo, as every benchmark on the photos takes them.

    The detector runs thoroughly; the detection nearest the annotation (see
    :func:`detection_for`) starts a track refined as a still. None when no
    detection covers the annotated face.
    """
    box = detection_for(face, tracker.detector.detect(face.image, thorough=True))
    return tracker.start_from(face.image, box, STILL_SETTLE_PASSES) if box is not None else None


def write_json(name: str, data: dict) -> Path:
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / name
    path.write_text(json.dumps(data, indent=1))
    return path
