"""Jitter and tracking error on the clips in ``recordings/`` (known motion).

Each clip's sidecar gives the exact portrait-to-frame transform A_t. The
reference landmarks are the raw tracker's mean over the still hold, carried to
the portrait by A_t⁻¹; in frame t the truth is then A_t applied to them.

* jitter: RMS distance of each landmark from its mean over the still hold
  (after the first frames, where the filter settles), in % of the outer-eye
  distance;
* settle drift: over those first frames of the hold, the largest mean
  distance of the landmarks from that mean (where they settle), in % of the
  outer-eye distance: a still face must not swim while the tracker settles;
* tracking error: mean distance from the truth over the moving part, in % of
  the outer-eye distance and in pixels — this is where smoothing lag would show.

    python -m benchmarks.tracking_jitter [CLIP.mp4 ...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from benchmarks.common import REPO_ROOT, write_json
from stream_cari.config import SmoothingConfig, TrackingConfig
from stream_cari.io.sources import open_source
from stream_cari.stages import LandmarkStage
from stream_cari.vision.tracking import FaceTracker

#: Frames at the start of the hold ignored for jitter while the filter settles.
SETTLE_FRAMES = 10


def load_motion(clip: Path) -> dict:
    return json.loads(clip.with_suffix(".motion.json").read_text())


def track_clip(clip: Path, stage: LandmarkStage) -> np.ndarray:
    """iBUG-68 points per frame, shape (T, 68, 2); NaN where no face was found."""
    stage.reset()
    tracks = []
    with open_source(clip) as source:
        for frame in source:
            result = stage(frame)
            tracks.append(result.face.ibug68 if result else np.full((68, 2), np.nan, np.float32))
    return np.stack(tracks).astype(np.float64)


def apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ matrix[:, :2].T + matrix[:, 2]


def measure(tracks: np.ndarray, reference_portrait: np.ndarray, motion: dict) -> dict:
    matrices = np.array(motion["portrait_to_frame"])
    still_start, still_stop = motion["still_frames"]
    truth = np.stack([apply(m, reference_portrait) for m in matrices])
    eye = np.linalg.norm(truth[:, 36] - truth[:, 45], axis=1)
    still = tracks[still_start + SETTLE_FRAMES:still_stop]
    deviation = np.linalg.norm(still - still.mean(axis=0), axis=2)
    jitter = float(np.sqrt(np.mean(deviation ** 2)) / eye[still_start] * 100)
    # While the tracker settles: each of the hold's first frames against where the points settle.
    settling = tracks[still_start:still_start + SETTLE_FRAMES]
    drift = np.linalg.norm(settling - still.mean(axis=0), axis=2).mean(axis=1) / eye[still_start] * 100
    error_px = np.linalg.norm(tracks - truth, axis=2)
    moving = slice(still_stop, len(tracks))
    return {
        "jitter_pct_eye": jitter,
        "settle_drift_pct_eye": float(np.nanmax(drift)),
        "tracking_error_pct_eye": float(np.nanmean(error_px[moving] / eye[moving, None]) * 100),
        "tracking_error_px": float(np.nanmean(error_px[moving])),
        "tracking_error_p95_px": float(np.nanpercentile(error_px[moving], 95)),
        "frames_without_face": int(np.isnan(tracks[:, 0, 0]).sum()),
    }


def reference_from(raw: np.ndarray, motion: dict) -> np.ndarray:
    """Mean raw landmarks over the hold, carried into portrait pixels."""
    still_start, still_stop = motion["still_frames"]
    matrix = np.array(motion["portrait_to_frame"][still_start])
    inverse = np.linalg.inv(np.vstack([matrix, [0, 0, 1]]))[:2]
    return apply(inverse, np.nanmean(raw[still_start:still_stop], axis=0))


def main(argv: list[str]) -> int:
    clips = [Path(a) for a in argv] or sorted((REPO_ROOT / "recordings").glob("*.mp4"))
    tracker = FaceTracker()
    stages = {
        "raw": LandmarkStage(TrackingConfig(smoothing=SmoothingConfig(enabled=False)), tracker),
        "smoothed": LandmarkStage(TrackingConfig(), tracker),
    }
    report = {}
    print(f"{'clip':<16} {'mode':<9} {'jitter %eye':>11} {'settle %eye':>11} {'track %eye':>11} {'track px':>9} "
          f"{'p95 px':>7} {'lost':>5}")
    for clip in clips:
        motion = load_motion(clip)
        tracks = {label: track_clip(clip, stage) for label, stage in stages.items()}
        reference = reference_from(tracks["raw"], motion)
        report[clip.name] = {}
        for label, points in tracks.items():
            row = measure(points, reference, motion)
            report[clip.name][label] = row
            print(f"{clip.stem:<16} {label:<9} {row['jitter_pct_eye']:11.3f} {row['settle_drift_pct_eye']:11.3f} "
                  f"{row['tracking_error_pct_eye']:11.2f} "
                  f"{row['tracking_error_px']:9.2f} {row['tracking_error_p95_px']:7.2f} {row['frames_without_face']:5d}")
    print(f"\nwrote {write_json('tracking_jitter.json', report)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
