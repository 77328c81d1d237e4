"""The per-frame fit on the embedded clips against their exactly known 2D motion.

The clips move a still portrait by a known similarity transform (rotation in
the image plane, zoom, shift), so the fitted roll must turn by the same angle,
the camera scale must follow the zoom, and yaw and pitch must stay put.
"""

import numpy as np
import pytest

from benchmarks.tracking_jitter import load_motion
from conftest import RECORDINGS
from stream_cari.config import TrackingConfig
from stream_cari.io.sources import open_source
from stream_cari.stages import FitStage, LandmarkStage

#: Stated bounds (degrees, relative scale); the clips' faces are 70–110 px between the eyes.
#: The first frames are left out while the identity evidence builds up (it moves the pose too).
WARM_UP_FRAMES = 10
MAX_ROLL_ERROR_DEG = 2.0
MAX_YAW_PITCH_DRIFT_DEG = 4.0
MAX_SCALE_ERROR = 0.04


@pytest.fixture(scope="module")
def fit_stage(face_model_available):
    return FitStage()


@pytest.mark.parametrize("clip", ["astronaut", "grace_hopper"])
def test_fitted_pose_follows_the_known_motion(tracker, fit_stage, clip):
    path = RECORDINGS / f"{clip}.mp4"
    matrices = np.array(load_motion(path)["portrait_to_frame"])
    # Image y points down: a positive angle here turns clockwise on screen, a negative camera roll.
    image_angle = np.degrees(np.arctan2(matrices[:, 1, 0], matrices[:, 0, 0]))
    image_scale = np.sqrt(np.abs(np.linalg.det(matrices[:, :, :2])))
    stage = LandmarkStage(TrackingConfig(), tracker)
    stage.reset()
    fit_stage.reset()
    poses = []
    with open_source(path) as source:
        for frame in source:
            result = stage(frame)
            fit = fit_stage(result.face, timestamp_s=frame.timestamp_s)
            assert fit, fit.reason
            poses.append((*fit.pose.euler_degrees(), fit.pose.scale))
    yaw, pitch, roll, scale = np.array(poses)[WARM_UP_FRAMES:].T
    image_angle, image_scale = image_angle[WARM_UP_FRAMES:], image_scale[WARM_UP_FRAMES:]
    roll_error = (roll - roll[0]) + (image_angle - image_angle[0])
    assert np.abs(roll_error).max() < MAX_ROLL_ERROR_DEG
    assert np.abs(yaw - yaw[0]).max() < MAX_YAW_PITCH_DRIFT_DEG
    assert np.abs(pitch - pitch[0]).max() < MAX_YAW_PITCH_DRIFT_DEG
    scale_error = scale / scale[0] / (image_scale / image_scale[0]) - 1.0
    assert np.abs(scale_error).max() < MAX_SCALE_ERROR
