"""The landmark detail: what the landmarks show of a face beyond the identity modes, and its exaggeration."""

import math
from dataclasses import replace

import numpy as np
import pytest

from stream_cari.config import FIT_LANDMARKS, FitConfig
from stream_cari.errors import InputError
from stream_cari.fitting.detail import DETAIL_AVERAGING_FRAMES, DetailMean, LandmarkDetail, PoseDrift
from stream_cari.fitting.design import image_residual
from stream_cari.fitting.morphable import MorphableFitter
from stream_cari.model.sparse import ORGANS, SPARSE_POINT_COUNT
from stream_cari.types import FLIP_Y, FaceBox, Pose, TrackedFace, rotation_from_euler
from stream_cari.warp.caricature import (DETAIL_GAIN, STRENGTH_GAIN, CaricatureParams, caricature_sparse,
                                         departure_faces)


@pytest.fixture(scope="module")
def sparse_model(face_model_available):
    from stream_cari.assets import load_face_model
    from stream_cari.model.sparse import SparseModel

    return SparseModel.from_face_model(load_face_model())


def test_a_camera_plane_displacement_comes_back_into_model_space_through_the_pose():
    rng = np.random.default_rng(0)
    sparse = rng.uniform(-5.0, 5.0, (SPARSE_POINT_COUNT, 3))
    # Each landmark sits on its sparse point, far from the others: the spread keeps each one's own.
    detail = LandmarkDetail(sparse * 10.0, sparse * 10.0, same_points=False)
    pose = Pose(rotation_from_euler(30.0, -15.0, 10.0), np.array([320.0, 240.0]), 20.0)
    # Model displacements the camera sees whole: in the camera plane.
    plane = rng.normal(0.0, 0.2, (SPARSE_POINT_COUNT, 2))
    displacement = plane @ (FLIP_Y @ pose.rotation)
    residual = image_residual(pose, np.zeros((SPARSE_POINT_COUNT, 3)),
                              pose.project(displacement))
    np.testing.assert_allclose(detail.frame_detail(pose, residual, np.ones(SPARSE_POINT_COUNT)), displacement,
                               atol=1e-9)
    # A missing landmark gives its sparse point no detail; a half-trusted one half its displacement.
    weights = np.ones(SPARSE_POINT_COUNT)
    weights[3], weights[4] = 0.0, 0.5
    spread = detail.frame_detail(pose, residual, weights)
    np.testing.assert_allclose(spread[3], 0.0, atol=1e-9)
    np.testing.assert_allclose(spread[4], 0.5 * displacement[4], atol=1e-9)


def test_the_people_s_drift_with_the_yaw_is_taken_off_each_frame():
    rng = np.random.default_rng(5)
    drift = PoseDrift(rng.normal(0.0, 0.005, (SPARSE_POINT_COUNT, 3)))
    sparse = np.zeros((SPARSE_POINT_COUNT, 3))
    pose = Pose(rotation_from_euler(20.0, -10.0, 0.0), np.zeros(2), 10.0)
    residual = rng.normal(0.0, 0.1, 2 * SPARSE_POINT_COUNT)
    weights = np.ones(SPARSE_POINT_COUNT)
    kept = LandmarkDetail(sparse, sparse, same_points=True).frame_detail(pose, residual, weights)
    drifted = LandmarkDetail(sparse, sparse, same_points=True, drift=drift).frame_detail(pose, residual, weights)
    np.testing.assert_allclose(kept - drifted, 20.0 * drift.per_yaw_deg, atol=1e-12)


def test_only_the_default_fit_carries_the_detail_the_norm_was_measured_with(sparse_model, face_model_available):
    from stream_cari.stages import FitStage

    assert FitStage().keeps_detail
    for config in (FitConfig(landmarks="sparse60"), FitConfig(landmarks="sparse60", identity_method="paper")):
        stage = FitStage(config)
        assert not stage.keeps_detail
        identity = np.zeros(sparse_model.identity_count)
        pose = Pose(rotation_from_euler(0.0, 0.0, 0.0), np.array([320.0, 240.0]), 20.0)
        points, _ = _landmarks_with_trait(stage.fitter, stage.sparse_model, pose, identity,
                                          np.zeros(sparse_model.expression_count))
        box = FaceBox(200.0, 120.0, 240.0, 240.0, 1.0, np.zeros((6, 2), np.float32))
        face = TrackedFace(np.full((468, 3), np.nan, np.float32), np.full((68, 2), np.nan, np.float32),
                           points.astype(np.float32), box, 1.0, 1)
        fit = stage(face, accumulate=False)
        assert fit and fit.detail60.shape == (SPARSE_POINT_COUNT, 3) and not fit.detail60.any()


def test_the_paper_s_layout_gives_each_sparse_point_its_own_residual():
    detail = LandmarkDetail(np.zeros((SPARSE_POINT_COUNT, 3)), np.zeros((SPARSE_POINT_COUNT, 3)), same_points=True)
    pose = Pose(np.eye(3), np.zeros(2), 10.0)
    residual = np.concatenate([np.arange(SPARSE_POINT_COUNT) * 0.01, np.zeros(SPARSE_POINT_COUNT)])
    result = detail.frame_detail(pose, residual, np.ones(SPARSE_POINT_COUNT))
    np.testing.assert_allclose(result[:, 0], np.arange(SPARSE_POINT_COUNT) * 0.01)
    np.testing.assert_array_equal(result[:, 1:], 0.0)


def test_the_track_s_detail_is_a_running_mean_that_follows_a_long_video_and_resets():
    mean = DetailMean(SPARSE_POINT_COUNT)
    for value in (1.0, 2.0, 3.0):
        mean.add(np.full((SPARSE_POINT_COUNT, 3), value))
    np.testing.assert_allclose(mean.mean, 2.0)
    for _ in range(5 * DETAIL_AVERAGING_FRAMES):
        mean.add(np.full((SPARSE_POINT_COUNT, 3), 10.0))
    assert mean.mean.min() > 9.9, "a long stretch's detail is followed, not held at the first frames'"
    mean.reset()
    assert mean.frames == 0 and not mean.mean.any()


def _nose_trait(sparse_model, rows, shape_cm=0.3):
    """A displacement of +x (the subject's left) at the model rows near the nose tip, (len(rows), 3) cm:
    a crooked nose, which no identity mode makes on its own."""
    nose = ORGANS["nose"]
    nose_points = sparse_model.mean[sparse_model.sparse_rows[nose]]
    tip = nose_points[np.argmax(nose_points[:, 2])]
    near = np.linalg.norm(sparse_model.mean[rows] - tip, axis=1) < 1.5
    displacement = np.zeros((rows.size, 3))
    displacement[near, 0] = shape_cm
    return displacement, tip


def _landmarks_with_trait(fitter, sparse_model, pose, identity, expression, trait=True):
    shape = fitter.shape(identity, expression)
    rows = sparse_model.mesh_rows if fitter.config.landmarks == "mesh" else fitter.silhouette_rows(pose, shape)
    displacement, tip = _nose_trait(sparse_model, rows)
    return pose.project(shape[rows] + (displacement if trait else 0.0)), tip


@pytest.mark.parametrize("landmarks", FIT_LANDMARKS)
@pytest.mark.parametrize("yaw", [0.0, 30.0])
def test_a_trait_the_modes_do_not_reach_is_the_person_s_detail(sparse_model, landmarks, yaw):
    fitter = MorphableFitter(sparse_model, FitConfig(landmarks=landmarks))
    # The mean face, which the fit reaches exactly (a face of many modes it reaches in part, under the
    # prior: the rest is detail too).
    identity = np.zeros(sparse_model.identity_count)
    expression = np.zeros(sparse_model.expression_count)
    pose = Pose(rotation_from_euler(yaw, -5.0, 3.0), np.array([320.0, 240.0]), 20.0)
    plain, _ = _landmarks_with_trait(fitter, sparse_model, pose, identity, expression, trait=False)
    exact = fitter.fit(plain, accumulate=False)
    assert exact and np.abs(exact.detail60).max() < 0.05, "a face the model makes has next to no detail"
    fitter.reset()
    crooked, tip = _landmarks_with_trait(fitter, sparse_model, pose, identity, expression)
    fit = fitter.fit(crooked, accumulate=False)
    sparse_tip = np.argmin(np.linalg.norm(sparse_model.mean[sparse_model.sparse_rows] - tip, axis=1))
    moved = fit.detail60[sparse_tip] - exact.detail60[sparse_tip]
    # The camera sees the trait's share in its plane (cos 30° of it when turned); the identity and
    # expression take some of it.
    assert 0.05 < moved[0] < 0.3 and abs(moved[1]) < 0.5 * moved[0], moved
    jaw = ORGANS["jaw"]
    assert np.abs(fit.detail60[jaw] - exact.detail60[jaw]).max() < 0.5 * moved[0], "the trait stays at the nose"


def test_a_video_gathers_the_detail_over_its_frames_and_a_held_one_stays(sparse_model):
    fitter = MorphableFitter(sparse_model)
    identity = np.random.default_rng(2).standard_normal(sparse_model.identity_count)
    expression = np.zeros(sparse_model.expression_count)
    pose = Pose(rotation_from_euler(0.0, 0.0, 0.0), np.array([320.0, 240.0]), 20.0)
    crooked, _ = _landmarks_with_trait(fitter, sparse_model, pose, identity, expression)
    noise = np.random.default_rng(3)
    fits = [fitter.fit(crooked + noise.normal(0.0, 1.0, crooked.shape)) for _ in range(40)]
    assert fitter.track.detail.frames == 40
    # The mean over the frames moves less from frame to frame than one frame's own detail does.
    frame_to_frame = np.abs(fits[-1].detail60 - fits[-2].detail60).max()
    single = np.abs(MorphableFitter(sparse_model).fit(crooked + noise.normal(0.0, 1.0, crooked.shape),
                                                      accumulate=False).detail60 - fits[-1].detail60).max()
    assert frame_to_frame < 0.2 * single
    fitter.reset()
    assert fitter.track.detail.frames == 0

    held = tuple(tuple(float(v) for v in row) for row in np.full((SPARSE_POINT_COUNT, 3), 0.1))
    holding = MorphableFitter(sparse_model, FitConfig(held_detail=held))
    for _ in range(3):
        np.testing.assert_array_equal(holding.fit(crooked).detail60, np.asarray(held))
    with pytest.raises(InputError, match="held_detail must be 60 rows"):
        FitConfig(held_detail=((0.0, 0.0, 0.0),))


def test_the_detail_is_exaggerated_against_the_norm_s_own():
    rng = np.random.default_rng(4)
    norm, norm_detail = rng.normal(0.0, 1.0, (60, 3)), rng.normal(0.0, 0.1, (60, 3))
    neutral, fitted = norm + rng.normal(0.0, 0.3, (60, 3)), norm + rng.normal(0.0, 0.3, (60, 3))
    detail = norm_detail.copy()
    norms = {"population": (norm, norm_detail)}
    # Neither hold: the random points' neighbours would run into each other.
    params = CaricatureParams.from_style("global", strength=1.0, max_move_cm=math.inf, kept_gap=0.0)
    # A person with the norm's detail: only the identity's difference is exaggerated.
    mean, person = departure_faces(params, norms, fitted, neutral, detail)
    np.testing.assert_allclose(person - mean, neutral - norm)
    without = departure_faces(replace(params, landmark_detail=False), norms, fitted, neutral, detail)
    np.testing.assert_array_equal(without[0], norm)
    np.testing.assert_array_equal(without[1], neutral)
    # A person at the norm but for a crooked nose tip: that point alone moves, (b − 1) × gain × its detail.
    detail[40] += (0.2, 0.0, 0.0)
    mean, person = departure_faces(params, norms, fitted, norm, detail)
    step = caricature_sparse(mean, person, params) - person
    np.testing.assert_allclose(step[40], (STRENGTH_GAIN * DETAIL_GAIN * 0.2, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(np.delete(step, 40, axis=0), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="detail must have shape"):
        departure_faces(params, norms, fitted, neutral, np.zeros((3, 3)))
