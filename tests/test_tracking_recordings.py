"""Landmarks on the embedded clips against their exactly known motion."""

import json

import numpy as np
import pytest

from benchmarks.tracking_jitter import load_motion, measure, reference_from, track_clip
from conftest import RECORDINGS
from stream_cari.config import SmoothingConfig, TrackingConfig
from stream_cari.stages import LandmarkStage

#: Stated bounds for the embedded clips (640×480, eye distance ≈ 70–110 px):
#: the benchmark measures about 1.4 px mean and 3 px p95 (smoothed).
MAX_MEAN_ERROR_PX = 3.0
MAX_P95_ERROR_PX = 6.0
MAX_SMOOTHED_JITTER_PCT = 0.3
#: Every frame of a fresh track within this of where the still face's points settle (% of the eye distance).
MAX_SETTLE_DRIFT_PCT = 0.5


@pytest.mark.parametrize("clip", ["astronaut", "grace_hopper"])
def test_landmarks_follow_the_known_motion(tracker, clip):
    path = RECORDINGS / f"{clip}.mp4"
    motion = load_motion(path)
    raw = track_clip(path, LandmarkStage(TrackingConfig(smoothing=SmoothingConfig(enabled=False)), tracker))
    smoothed = track_clip(path, LandmarkStage(TrackingConfig(), tracker))
    reference = reference_from(raw, motion)
    raw_figures, smooth_figures = measure(raw, reference, motion), measure(smoothed, reference, motion)
    assert smooth_figures["frames_without_face"] == 0
    assert smooth_figures["tracking_error_px"] < MAX_MEAN_ERROR_PX
    assert smooth_figures["tracking_error_p95_px"] < MAX_P95_ERROR_PX
    assert smooth_figures["jitter_pct_eye"] < MAX_SMOOTHED_JITTER_PCT
    assert raw_figures["settle_drift_pct_eye"] < MAX_SETTLE_DRIFT_PCT
    assert smooth_figures["settle_drift_pct_eye"] < MAX_SETTLE_DRIFT_PCT


def test_a_still_face_keeps_its_crop_and_a_moved_one_is_followed(tracker, astronaut_clip):
    from stream_cari.io.sources import open_source

    with open_source(astronaut_clip) as source:
        image = next(iter(source)).image
    tracker.reset()
    meshes = [tracker.track(image).face.mesh468 for _ in range(4)]
    # The same picture, the same held crop: the same points, frame after frame (no wandering).
    for mesh in meshes[1:]:
        np.testing.assert_array_equal(mesh, meshes[0])
    shifted = np.roll(image, (0, 12), axis=(0, 1))
    moved = [tracker.track(shifted).face.mesh468 for _ in range(3)]
    offset = np.median(moved[-1][:, 0] - meshes[0][:, 0])
    assert offset == pytest.approx(12.0, abs=1.0)


def first_picture(clip):
    from stream_cari.io.sources import open_source

    with open_source(clip) as source:
        return next(iter(source)).image


def test_a_noisy_still_picture_does_not_make_the_points_wander(tracker, astronaut_clip):
    # Sensor noise changes every frame: without the held crop the points' wander grew with time, to
    # 0.3 % RMS over these 120 frames (0.1 % with it).
    image = first_picture(astronaut_clip).astype(np.float64)
    rng = np.random.default_rng(0)
    tracker.reset()
    meshes = np.array([tracker.track(np.clip(image + rng.normal(0, 2, image.shape), 0, 255).astype(np.uint8))
                       .face.mesh468[:, :2] for _ in range(120)])[10:]
    eye = np.linalg.norm(meshes[0, 33] - meshes[0, 263])
    jitter = np.sqrt(np.mean(np.sum((meshes - meshes.mean(axis=0)) ** 2, axis=2))) / eye * 100
    assert jitter < 0.2


def test_a_slow_drift_moves_the_points_smoothly(tracker, astronaut_clip):
    # A fifth of a pixel a frame: a crop that snapped once the hold was exceeded moved in steps and
    # the points jumped 1.2 % of the eye distance with each step (0.9 % without the hold).
    import cv2

    image = first_picture(astronaut_clip)
    height, width = image.shape[:2]
    tracker.reset()
    meshes = []
    for frame in range(60):
        shift = np.float32([[1, 0, 0.2 * frame], [0, 1, 0]])
        drifted = cv2.warpAffine(image, shift, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        meshes.append(tracker.track(drifted).face.mesh468[:, :2] - [0.2 * frame, 0.0])
    meshes = np.array(meshes)
    eye = np.linalg.norm(meshes[0, 33] - meshes[0, 263])
    steps = np.median(np.linalg.norm(np.diff(meshes, axis=0), axis=2), axis=1) / eye * 100
    assert steps.max() < 0.5


def test_sidecar_matches_its_clip():
    for sidecar in RECORDINGS.glob("*.motion.json"):
        data = json.loads(sidecar.read_text())
        assert len(data["portrait_to_frame"]) == data["frames"]
        assert np.array(data["portrait_to_frame"]).shape[1:] == (2, 3)
        assert (RECORDINGS / data["clip"]).is_file()


def test_a_still_image_keeps_its_single_crop_refinement_and_a_video_settles(tmp_path, astronaut_clip):
    import cv2

    from stream_cari.config import TrackerConfig, TrackingConfig
    from stream_cari.errors import InputError
    from stream_cari.io.sources import open_source
    from stream_cari.job_driver import for_source
    from stream_cari.vision.tracking import STILL_SETTLE_PASSES

    picture = tmp_path / "face.png"
    cv2.imwrite(str(picture), first_picture(astronaut_clip))
    with open_source(picture) as still, open_source(astronaut_clip) as video:
        assert for_source(TrackingConfig(), still).tracker.settle_passes == STILL_SETTLE_PASSES
        assert for_source(TrackingConfig(), video).tracker.settle_passes == TrackerConfig().settle_passes
    with pytest.raises(InputError, match="settle_passes"):
        TrackerConfig(settle_passes=0)
