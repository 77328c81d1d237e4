"""The fit's 68 3D landmarks against a 3D scan's, after a similarity alignment.

Given a photo or a clip of a scanned person and the scan's 68 landmarks
(iBUG/Multi-PIE order, in 3D), runs ``stream-cari fit`` on it, aligns its
``neutral_ibug68_3d_cm`` (identity only: mean plus identity modes) and its
``ibug68_3d_cm`` (as fitted, with the last frame's expression) onto the scan's
points by the least-squares similarity (rotation, translation and scale: one
view fixes the face's size only up to the camera's distance) and reports the
point errors in mm and in % of the scan's outer-eye-corner distance — over all
68, the jaw 17 and the inner 51. The GFM's mean face, aligned the same way, is
the baseline the fit must beat.

    python -m benchmarks.scan_landmarks INPUT LANDMARKS [--units mm] [--json OUT.json]

LANDMARKS: ``.npy`` (68 × 3), ``.json`` (a 68 × 3 list, or an object holding
one under ``landmarks``, ``ibug68`` or ``ibug68_3d``), or text with 68 rows of
x y z (spaces or commas; ``#`` comments and an iBUG ``.pts``-style
``{ … }`` block are understood). ``--units`` is the scan's length unit.

Without a scan, ``--rendered`` makes its own test cases: the embedded clips'
people, fitted and textured by the pipeline, drawn unexaggerated as an avatar,
with the drawn face's 68 landmark vertices as ground truth; and each person's
neutral face (fitted with no expression) drawn turning its head by ±35°, fitted
as a clip, against its neutral landmark vertices. It checks the whole chain
(picture → landmarks → fit → 3D landmarks, axes and point order); being the
model's own faces it is easier than a real scan. Except in the turns: the
embedded portraits are frontal, so the sides of their heads are the skin
model's fill, and the network reads those side views worse than a real
turn's (the single-frame error grows with the yaw).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from benchmarks.common import REPO_ROOT, similarity_aligned, write_json
from stream_cari.assets import load_face_model
from stream_cari.config import RenderConfig
from stream_cari.errors import InputError
from stream_cari.io.sources import open_source
from stream_cari.jobs import run_fit
from stream_cari.model.layouts import IBUG_INNER, IBUG_JAW, IBUG_LEFT_EYE_OUTER, IBUG_RIGHT_EYE_OUTER
from stream_cari.model.sparse import SparseModel
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.warp.caricature import CaricatureParams

LANDMARK_COUNT = 68
#: Centimetres per unit of a scan's coordinates.
UNITS_CM = {"mm": 0.1, "cm": 1.0, "m": 100.0}
JSON_KEYS = ("landmarks", "ibug68", "ibug68_3d", "ibug68_3d_cm")
#: ``--rendered``: the head turn's amplitude, degrees.
TURN_DEG = 35.0
#: ``--rendered``: these frames of each embedded clip become test photos.
RENDERED_CLIPS = ("astronaut", "grace_hopper")
RENDERED_FRAMES = (20, 75, 130)


def read_landmarks_3d(path: Path) -> np.ndarray:
    """A scan's 68 landmarks; shape (68, 3), float64, the file's own units.

    Raises
    ------
    InputError
        The file is missing, unreadable, or does not hold 68 finite 3D points.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"landmarks {path}: no such file")
    try:
        if path.suffix.lower() == ".npy":
            points = np.load(path, allow_pickle=False)
        elif path.suffix.lower() == ".json":
            data = json.loads(path.read_text())
            if isinstance(data, dict):
                key = next((k for k in JSON_KEYS if k in data), None)
                if key is None:
                    raise InputError(f"landmarks {path}: a JSON object needs one of the keys {', '.join(JSON_KEYS)}")
                data = data[key]
            points = np.asarray(data, np.float64)
        else:
            text = path.read_text()
            if "{" in text:
                text = text.split("{", 1)[1].split("}", 1)[0]
            rows = [line.split("#", 1)[0].replace(",", " ").split() for line in text.splitlines()]
            points = np.array([[float(value) for value in row] for row in rows if row], np.float64)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"landmarks {path}: cannot read 3D points ({exc})") from exc
    points = np.asarray(points, np.float64)
    if points.shape != (LANDMARK_COUNT, 3):
        raise InputError(f"landmarks {path}: need {LANDMARK_COUNT} points of x y z, got an array of shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise InputError(f"landmarks {path}: holds non-finite coordinates")
    return points


def landmark_errors(estimate_cm: np.ndarray, scan_cm: np.ndarray) -> dict[str, float]:
    """Errors of ``estimate_cm`` aligned onto ``scan_cm`` (both (68, 3), cm).

    Returns mean point distances in mm over all 68, the jaw 17 and the inner
    51, the median and largest in mm, and the mean in % of the scan's
    outer-eye-corner distance.
    """
    aligned = similarity_aligned(np.asarray(estimate_cm, np.float64), np.asarray(scan_cm, np.float64))
    distance_mm = np.linalg.norm(aligned - scan_cm, axis=1) * 10.0
    eye_mm = float(np.linalg.norm(scan_cm[IBUG_RIGHT_EYE_OUTER] - scan_cm[IBUG_LEFT_EYE_OUTER])) * 10.0
    return {"all68_mm": float(distance_mm.mean()), "jaw17_mm": float(distance_mm[IBUG_JAW].mean()),
            "inner51_mm": float(distance_mm[IBUG_INNER].mean()), "median_mm": float(np.median(distance_mm)),
            "max_mm": float(distance_mm.max()), "all68_eye_percent": float(distance_mm.mean() / eye_mm * 100.0)}


def mean_face_landmarks() -> np.ndarray:
    """The GFM's 68 landmark vertices (the SMM's mean); (68, 3), cm."""
    model = SparseModel.from_face_model(load_face_model())
    return model.mean[model.landmark_rows]


def compare(picture: Path, scan_cm: np.ndarray, mean_face_cm: np.ndarray, as_fitted: bool = True) -> dict:
    """Fit ``picture`` (a photo or a clip) and score its 3D landmarks and the mean face's against ``scan_cm``.

    ``as_fitted`` False leaves out the landmarks with the expression (the truth is a neutral face's).
    """
    with tempfile.TemporaryDirectory() as folder:
        record = run_fit(picture, json_path=Path(folder) / "fit.json")
    row = {"photo": str(picture), "frames_used": record["frames_used"],
           "fit_identity": landmark_errors(np.array(record["neutral_ibug68_3d_cm"]), scan_cm),
           "mean_face": landmark_errors(mean_face_cm, scan_cm), "reprojection_px": record["reprojection_px"]}
    if as_fitted:
        row["fit"] = landmark_errors(np.array(record["ibug68_3d_cm"]), scan_cm)
    return row


def rendered_cases(folder: Path, clips: tuple[str, ...] = RENDERED_CLIPS,
                   frames: tuple[int, ...] = RENDERED_FRAMES) -> list[tuple[Path, np.ndarray]]:
    """Avatar renders of the embedded clips' fitted people, and their 68 landmark vertices.

    Parameters
    ----------
    folder : Path
        Where the renders are written (PNG).
    clips : names of clips in ``recordings/``
    frames : frame indices of each clip to render

    Returns
    -------
    list of (Path, ndarray of shape (68, 3), float64, model cm)
    """
    config = PipelineConfig(render=replace(RenderConfig(), mode="avatar"),
                            caricature=replace(CaricatureParams(), strength=0.0))
    cases = []
    for clip in clips:
        with open_source(REPO_ROOT / "recordings" / f"{clip}.mp4") as source, Pipeline(config) as pipeline:
            for frame in source:
                # Every frame up to the last one wanted: the texture and the identity build up as in a video.
                rendered = pipeline.process(frame)
                if frame.index in frames and rendered.has_face:
                    path = folder / f"{clip}_{frame.index:03d}.png"
                    cv2.imwrite(str(path), rendered.image)
                    cases.append((path, pipeline.last_fit.ibug68.astype(np.float64)))
                if frame.index >= max(frames):
                    break
    return cases


def rendered_turns(folder: Path, clips: tuple[str, ...] = RENDERED_CLIPS) -> list[tuple[Path, np.ndarray]]:
    """Each embedded clip's person, fitted with no expression, drawn turning its head: clips and truths.

    The whole clip is fitted first (the identity settles, the texture takes in every view), then that
    one face is drawn through a turn of ±``TURN_DEG`` (one turntable period), so every frame shows the
    same face.

    Returns
    -------
    list of (Path of an H.264 clip, ndarray of shape (68, 3), float64, model cm: the drawn neutral face's
    landmark vertices)
    """
    from stream_cari.config import FitConfig
    from stream_cari.io.sinks import open_sink
    from stream_cari.render.avatar import TURNTABLE_HZ
    from stream_cari.types import Frame

    config = PipelineConfig(fit=replace(FitConfig(), fit_expression=False),
                            render=replace(RenderConfig(), mode="avatar"),
                            caricature=replace(CaricatureParams(), strength=0.0))
    turning = replace(config.render, camera="fixed", turntable_deg=TURN_DEG)
    cases = []
    for clip in clips:
        path = folder / f"{clip}_turn.mp4"
        with open_source(REPO_ROOT / "recordings" / f"{clip}.mp4") as source, Pipeline(config) as pipeline:
            for frame in source:
                pipeline.process(frame)
                last = frame
            if not pipeline.last_fit:
                continue
            sink = open_sink(path, source.size, source.fps)
            for index in range(round(source.fps / TURNTABLE_HZ)):
                drawn_at = Frame(last.image, last.index, last.timestamp_s + index / source.fps)
                sink.write(pipeline.render_again(drawn_at, turning), index / source.fps)
            sink.close()
            cases.append((path, pipeline.last_fit.ibug68.astype(np.float64)))
    return cases


ROW_LABELS = {"fit_identity": "identity", "fit": "as fitted", "mean_face": "mean face"}


def print_row(label: str, errors: dict[str, float]) -> None:
    print(f"  {label:<10} all {errors['all68_mm']:6.2f} mm  jaw {errors['jaw17_mm']:6.2f}  "
          f"inner {errors['inner51_mm']:6.2f}  median {errors['median_mm']:6.2f}  max {errors['max_mm']:6.2f}  "
          f"({errors['all68_eye_percent']:.2f} % of the eye distance)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("photo", nargs="?", type=Path, help="a photo of the scanned person")
    parser.add_argument("landmarks", nargs="?", type=Path, help="the scan's 68 3D landmarks")
    parser.add_argument("--units", choices=sorted(UNITS_CM), default="mm", help="the scan's length unit")
    parser.add_argument("--rendered", action="store_true",
                        help="no scan: score renders of the embedded clips' fitted faces instead")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    if args.rendered == (args.photo is not None):
        parser.error("give PHOTO and LANDMARKS, or --rendered")
    if args.photo is not None and args.landmarks is None:
        parser.error("LANDMARKS is required with PHOTO")
    mean_face = mean_face_landmarks()
    try:
        if args.rendered:
            with tempfile.TemporaryDirectory() as folder:
                rows = [compare(photo, truth, mean_face) for photo, truth in rendered_cases(Path(folder))]
                turns = [compare(clip, truth, mean_face, as_fitted=False)
                         for clip, truth in rendered_turns(Path(folder))]
        else:
            scan = read_landmarks_3d(args.landmarks) * UNITS_CM[args.units]
            rows, turns = [compare(args.photo, scan, mean_face)], []
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not rows:
        print("error: no face was tracked in the embedded clips' frames to render", file=sys.stderr)
        return 1
    report = {"rendered": args.rendered}
    for label, cases in (("photos", rows), ("head turns", turns)):
        if not cases:
            continue
        keys = [key for key in ("fit_identity", "fit", "mean_face") if key in cases[0]]
        for row in cases:
            print(f"{Path(row['photo']).name}: {row['frames_used']} frames, reprojection {row['reprojection_px']:.2f} px")
            for key in keys:
                print_row(ROW_LABELS[key], row[key])
        summary = {key: {name: float(np.mean([row[key][name] for row in cases])) for name in cases[0][key]}
                   for key in keys}
        if len(cases) > 1:
            print(f"mean of {len(cases)} {label}:")
            for key in keys:
                print_row(ROW_LABELS[key], summary[key])
        report[label.replace(" ", "_")] = {"cases": cases, "summary": summary}
    written = write_json("scan_landmarks_rendered.json" if args.rendered else "scan_landmarks.json", report)
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1))
    print(f"wrote {written}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
