"""The SMM fit on synthetic faces: round trips, the paper's singular eq. 6, bad landmarks."""

from dataclasses import replace

import numpy as np
import pytest

from benchmarks.common import similarity_aligned
from stream_cari.config import FitConfig
from stream_cari.fitting.camera import Pose, rotation_from_euler
from stream_cari.fitting.morphable import MorphableFitter, image_residual, projected_basis
from stream_cari.model.sparse import SLIDING_CONTOUR, SPARSE_POINT_COUNT


@pytest.fixture(scope="module")
def face_model(face_model_available):
    from stream_cari.assets import load_face_model

    return load_face_model()


@pytest.fixture(scope="module")
def sparse_model(face_model):
    from stream_cari.model.sparse import SparseModel

    return SparseModel.from_face_model(face_model)


def synthetic(sparse_model, seed, yaw=25.0, pitch=-10.0, roll=5.0, modes=100):
    rng = np.random.default_rng(seed)
    identity = np.zeros(sparse_model.identity_count)
    identity[:modes] = rng.standard_normal(modes)
    expression = np.zeros(sparse_model.expression_count)
    expression[sparse_model.expression_names.index("jawOpen")] = 0.4
    expression[sparse_model.expression_names.index("mouthSmile_L")] = 0.6
    pose = Pose(rotation_from_euler(yaw, pitch, roll), np.array([320.0, 240.0]), 20.0)
    return identity, expression, pose


def aligned_error_cm(estimate, truth):
    return np.linalg.norm(similarity_aligned(estimate, truth) - truth, axis=1).mean()


def test_exact_round_trip_on_a_small_model(sparse_model):
    # Few modes and a negligible prior: the landmarks determine everything, so it must all come back.
    # Mode 0 is left out: it is 89 % a uniform scaling, which a weak-perspective camera cannot tell
    # from the face's distance, so only the prior decides it.
    small = replace(sparse_model, identity=sparse_model.identity[1:9], expression=sparse_model.expression[[26, 45]])
    fitter = MorphableFitter(small, FitConfig(landmark_sigma_cm=1e-3, expression_prior=1e-6, iterations=6))
    identity = np.array([1.2, -0.8, 0.5, 1.5, -1.0, 0.3, 0.9, -0.4])
    expression = np.array([0.35, 0.6])
    pose = Pose(rotation_from_euler(20.0, -8.0, 4.0), np.array([300.0, 250.0]), 18.0)
    fit = fitter.fit(fitter.project_landmarks(pose, identity, expression), accumulate=False)
    np.testing.assert_allclose(fit.identity, identity, atol=2e-3)
    np.testing.assert_allclose(fit.expression, expression, atol=2e-3)
    np.testing.assert_allclose(fit.pose.rotation, pose.rotation, atol=1e-4)
    assert fit.pose.scale == pytest.approx(pose.scale, rel=1e-4)
    assert fit.reprojection_px < 1e-2


@pytest.mark.parametrize("yaw", [-40.0, 0.0, 40.0])
def test_full_model_round_trip_within_tolerance(sparse_model, yaw):
    identity, expression, pose = synthetic(sparse_model, seed=int(yaw) + 50, yaw=yaw)
    fitter = MorphableFitter(sparse_model)
    landmarks = fitter.project_landmarks(pose, identity, expression)
    landmarks += np.random.default_rng(1).normal(0.0, 1.0, landmarks.shape)
    fit = fitter.fit(landmarks, accumulate=False)
    rotation = fit.pose.rotation
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-10)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-10)
    angle = np.degrees(np.arccos(np.clip((np.trace(rotation.T @ pose.rotation) - 1) / 2, -1, 1)))
    assert angle < 4.0
    # 100 modes and 53 blendshapes from 120 noisy equations: the sparse face comes back (mean error
    # under 2 mm), each coefficient only roughly (a long chin and an open jaw look alike in one view).
    truth = fitter.shape(identity, expression, sparse_model.sparse_rows)
    assert aligned_error_cm(fit.sparse60, truth) < 0.25
    assert fit.expression[sparse_model.expression_names.index("jawOpen")] == pytest.approx(0.4, abs=0.25)
    assert fit.expression[sparse_model.expression_names.index("mouthSmile_L")] == pytest.approx(0.6, abs=0.4)
    assert fit.reprojection_px < 2.5


def test_paper_eq6_is_singular_with_200_samples(sparse_model):
    pose = Pose(np.eye(3), np.zeros(2), 1.0)
    samples = sparse_model.sample_faces(200)
    assert samples.shape == (200, SPARSE_POINT_COUNT, 3)
    # S: one column per sample face, its orthographic projection (eq. 2): 120 rows.
    design = projected_basis(samples.transpose(2, 1, 0), pose)
    assert design.shape == (2 * SPARSE_POINT_COUNT, 200)
    normal = design.T @ design
    assert np.linalg.matrix_rank(normal) <= 2 * SPARSE_POINT_COUNT < normal.shape[0]


def test_paper_mode_is_reachable_finite_and_worse_than_map(sparse_model):
    identity, expression, pose = synthetic(sparse_model, seed=3, yaw=0.0, pitch=0.0, roll=0.0)
    paper = MorphableFitter(sparse_model, FitConfig(identity_method="paper"))
    landmarks = paper.project_landmarks(pose, identity, expression)
    fit = paper.fit(landmarks, accumulate=False)
    assert fit and np.all(np.isfinite(fit.identity)) and np.all(np.isfinite(fit.sparse60))
    truth = paper.shape(identity, expression, sparse_model.sparse_rows)
    map_fit = MorphableFitter(sparse_model).fit(landmarks, accumulate=False)
    assert aligned_error_cm(map_fit.sparse60, truth) < aligned_error_cm(fit.sparse60, truth)


def test_missing_landmarks_are_dropped(sparse_model):
    identity, expression, pose = synthetic(sparse_model, seed=4)
    fitter = MorphableFitter(sparse_model)
    landmarks = fitter.project_landmarks(pose, identity, expression)
    clean = fitter.fit(landmarks, accumulate=False)
    landmarks[[0, 5, 20, 33, 50]] = np.nan
    fit = fitter.fit(landmarks, accumulate=False)
    assert fit and np.all(np.isfinite(fit.sparse60)) and np.all(np.isfinite(fit.identity))
    assert np.all(fit.weights[[0, 5, 20, 33, 50]] == 0.0)
    assert aligned_error_cm(fit.sparse60, clean.sparse60) < 0.25


def test_too_few_landmarks_is_a_value_not_an_exception(sparse_model):
    fit = MorphableFitter(sparse_model).fit(np.full((60, 2), np.nan))
    assert not fit and "usable landmarks" in fit.reason


def test_wild_landmarks_give_a_bounded_fit(sparse_model):
    identity, expression, pose = synthetic(sparse_model, seed=5)
    fitter = MorphableFitter(sparse_model)
    landmarks = fitter.project_landmarks(pose, identity, expression)
    clean = fitter.fit(landmarks, accumulate=False)
    wild = landmarks.copy()
    wild[[3, 9, 30, 41, 55]] += np.array([[400, -300], [-250, 500], [600, 0], [0, -800], [300, 300]])
    fit = fitter.fit(wild, accumulate=False)
    assert fit and np.all(np.isfinite(fit.identity))
    assert np.abs(fit.identity).max() <= FitConfig().identity_limit
    assert np.all((fit.expression >= 0) & (fit.expression <= 1))
    assert np.all(fit.weights[[3, 9, 30, 41, 55]] < 0.1)
    assert aligned_error_cm(fit.sparse60, clean.sparse60) < 0.25


def test_garbage_landmarks_stay_finite(sparse_model):
    fit = MorphableFitter(sparse_model).fit(np.random.default_rng(0).uniform(0, 640, (60, 2)))
    if fit:
        assert np.all(np.isfinite(fit.identity)) and np.abs(fit.identity).max() <= FitConfig().identity_limit


def test_identity_evidence_accumulates_and_resets(sparse_model):
    # One person seen in varied poses and expressions: the accumulated identity beats any single frame's.
    rng = np.random.default_rng(0)
    identity = rng.standard_normal(sparse_model.identity_count)
    neutral = np.zeros(sparse_model.expression_count)
    fitter = MorphableFitter(sparse_model, FitConfig(forgetting=1.0, identity_interval=1))
    truth = fitter.shape(identity, neutral, sparse_model.sparse_rows)

    def identity_error(coefficients):
        return aligned_error_cm(fitter.shape(coefficients, neutral, sparse_model.sparse_rows), truth)

    single_errors = []
    for _ in range(30):
        expression = np.zeros(sparse_model.expression_count)
        expression[rng.choice(sparse_model.expression_count, 2)] = rng.uniform(0.0, 0.6, 2)
        pose = Pose(rotation_from_euler(rng.uniform(-30, 30), rng.uniform(-15, 15), 0.0), np.array([320.0, 240.0]),
                    20.0)
        landmarks = fitter.project_landmarks(pose, identity, expression) + rng.normal(0.0, 2.0, (60, 2))
        single_errors.append(identity_error(MorphableFitter(sparse_model).fit(landmarks, accumulate=False).identity))
        last = fitter.fit(landmarks)
    assert fitter.frames_accumulated == 30
    assert identity_error(last.identity) < 0.8 * np.mean(single_errors)
    fitter.reset()
    assert fitter.frames_accumulated == 0 and not np.any(fitter.identity_estimate)


def test_identity_evidence_from_the_whole_face_equals_the_direct_normal_equations(sparse_model):
    # The evidence is built from the residual of the face with its identity and corrected by Aα; the
    # direct form builds the residual to mean + Cβ and the weighted design row by row.
    identity, expression, pose = synthetic(sparse_model, seed=8)
    fitter = MorphableFitter(sparse_model)
    rows = fitter.silhouette_rows(pose, fitter.shape(identity, expression))
    targets = fitter.project_landmarks(pose, identity, expression) + np.random.default_rng(8).normal(0, 2.0, (60, 2))
    weights = np.random.default_rng(9).uniform(0.2, 1.0, 60)
    residual = image_residual(pose, fitter.shape(identity, expression, rows), targets)
    normal, rhs = fitter._identity_evidence(residual, weights, pose, rows, identity)

    sigma = FitConfig().landmark_sigma_cm
    linear = (np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]) @ pose.rotation)
    base = fitter.shape(np.zeros_like(identity), expression, rows)
    design, direct_residual = [], []
    for point, row in enumerate(rows):
        projected = linear @ sparse_model.identity[:, row].T
        offset = (targets[point] - pose.project(base[point][None])[0]) / pose.scale
        for axis in range(2):
            design.append(np.sqrt(weights[point]) / sigma * projected[axis])
            direct_residual.append(np.sqrt(weights[point]) / sigma * offset[axis])
    design, direct_residual = np.array(design), np.array(direct_residual)
    np.testing.assert_allclose(normal, design.T @ design, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(rhs, design.T @ direct_residual, rtol=1e-10, atol=1e-8)


def test_a_video_solves_the_identity_every_interval_and_it_still_settles(sparse_model):
    # A head swinging slowly: every frame starts from the last, the identity is solved every fourth.
    rng = np.random.default_rng(3)
    identity = rng.standard_normal(sparse_model.identity_count)
    neutral = np.zeros(sparse_model.expression_count)
    errors = {}
    for interval in (1, 4):
        fitter = MorphableFitter(sparse_model, FitConfig(identity_interval=interval))
        truth = fitter.shape(identity, neutral, sparse_model.sparse_rows)
        noise = np.random.default_rng(4)
        for frame in range(40):
            pose = Pose(rotation_from_euler(20.0 * np.sin(frame / 6.0), 5.0, 0.0), np.array([320.0, 240.0]), 20.0)
            landmarks = fitter.project_landmarks(pose, identity, neutral) + noise.normal(0.0, 1.0, (60, 2))
            fit = fitter.fit(landmarks)
        assert fitter.frames_accumulated == 1 + 39 // interval
        errors[interval] = aligned_error_cm(fitter.shape(fit.identity, neutral, sparse_model.sparse_rows), truth)
    single = MorphableFitter(sparse_model).fit(landmarks, accumulate=False).identity
    single_error = aligned_error_cm(fitter.shape(single, neutral, sparse_model.sparse_rows), truth)
    assert errors[4] < 0.8 * single_error and errors[4] < 1.25 * errors[1], (errors, single_error)


def test_contour_slides_to_the_silhouette(sparse_model):
    fitter = MorphableFitter(sparse_model)
    zero_i, zero_e = np.zeros(sparse_model.identity_count), np.zeros(sparse_model.expression_count)
    mean = fitter.shape(zero_i, zero_e)
    frontal = fitter.silhouette_rows(Pose(np.eye(3), np.zeros(2), 1.0), mean)
    turned = fitter.silhouette_rows(Pose(rotation_from_euler(35.0, 0, 0), np.zeros(2), 1.0), mean)
    # Turning to the subject's left hides the left cheek's edge: its contour points move forward (larger z).
    left = SLIDING_CONTOUR[SLIDING_CONTOUR > 8]
    assert np.all(sparse_model.mean[turned[left], 2] >= sparse_model.mean[frontal[left], 2])
    assert np.any(turned[left] != frontal[left])
    np.testing.assert_array_equal(turned[np.setdiff1d(np.arange(60), SLIDING_CONTOUR)],
                                  np.setdiff1d(np.arange(60), SLIDING_CONTOUR))


def test_bad_points_shape_is_named(sparse_model):
    with pytest.raises(ValueError, match="points"):
        MorphableFitter(sparse_model).fit(np.zeros((68, 2)))


def test_video_fit_follows_a_turning_head_and_a_sudden_jump(sparse_model):
    # Frames start from the last fit while the head turns smoothly; a jump of 60° starts over.
    identity, expression, _ = synthetic(sparse_model, 7)
    fitter = MorphableFitter(sparse_model)
    rng = np.random.default_rng(7)
    yaws = [*np.arange(-30.0, 31.0, 3.0), -30.0]
    for frame, yaw in enumerate(yaws):
        rotation = rotation_from_euler(yaw, 5.0, 0.0)
        pose = Pose(rotation, np.array([320.0 + 2.0 * frame, 240.0]), 20.0)
        landmarks = fitter.project_landmarks(pose, identity, expression) + rng.normal(0.0, 0.5, (60, 2))
        fit = fitter.fit(landmarks)
        cosine = (np.trace(fit.pose.rotation.T @ rotation) - 1.0) / 2.0
        assert np.degrees(np.arccos(min(cosine, 1.0))) < 2.0, f"frame {frame} at yaw {yaw}"
        assert fit.reprojection_px < 1.5, f"frame {frame} at yaw {yaw}"
