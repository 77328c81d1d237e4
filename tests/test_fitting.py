"""The SMM fit on synthetic faces: round trips, the paper's singular eq. 6, bad landmarks.

Most tests run for both landmark layouts: the face-mesh network's 468 points
(the default) and the paper's 60 with the sliding contour.
"""

from dataclasses import replace

import numpy as np
import pytest

from benchmarks.common import similarity_aligned
from stream_cari.config import FIT_LANDMARKS, FitConfig
from stream_cari.types import Pose, rotation_from_euler
from stream_cari.fitting.design import FitRound, image_residual, projected_basis
from stream_cari.fitting.morphable import MorphableFitter
from stream_cari.model.sparse import SLIDING_CONTOUR, SPARSE_POINT_COUNT


@pytest.fixture(scope="module")
def face_model(face_model_available):
    from stream_cari.assets import load_face_model

    return load_face_model()


@pytest.fixture(scope="module")
def sparse_model(face_model):
    from stream_cari.model.sparse import SparseModel

    return SparseModel.from_face_model(face_model)


@pytest.fixture(params=FIT_LANDMARKS)
def layout(request):
    """A fit configuration for each landmark layout: ``layout(**changes)``."""
    return lambda **changes: FitConfig(landmarks=request.param, **changes)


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


def test_exact_round_trip_on_a_small_model(sparse_model, layout):
    # Few modes and a negligible prior: the landmarks determine everything, so it must all come back.
    # Mode 0 is left out: it is 89 % a uniform scaling, which a weak-perspective camera cannot tell
    # from the face's distance, so only the prior decides it.
    small = replace(sparse_model, identity=sparse_model.identity[1:9], expression=sparse_model.expression[[26, 45]],
                    expression_names=tuple(sparse_model.expression_names[k] for k in (26, 45)))
    fitter = MorphableFitter(small, layout(landmark_sigma_cm=1e-3, mesh_sigma_cm=1e-3, expression_prior=1e-6,
                                           expression_sparsity=0.0, iterations=6))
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
def test_full_model_round_trip_within_tolerance(sparse_model, layout, yaw):
    identity, expression, pose = synthetic(sparse_model, seed=int(yaw) + 50, yaw=yaw)
    fitter = MorphableFitter(sparse_model, layout())
    landmarks = fitter.project_landmarks(pose, identity, expression)
    landmarks += np.random.default_rng(1).normal(0.0, 1.0, landmarks.shape)
    fit = fitter.fit(landmarks, accumulate=False)
    rotation = fit.pose.rotation
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-10)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-10)
    angle = np.degrees(np.arccos(np.clip((np.trace(rotation.T @ pose.rotation) - 1) / 2, -1, 1)))
    assert angle < 4.0
    # 100 modes and 53 blendshapes from noisy landmarks: the sparse face comes back (mean error
    # under 2.5 mm), each coefficient only roughly (a long chin and an open jaw look alike in one view).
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


def test_paper_mode_is_reachable_finite_and_worse_than_map(sparse_model, layout):
    identity, expression, pose = synthetic(sparse_model, seed=3, yaw=0.0, pitch=0.0, roll=0.0)
    paper = MorphableFitter(sparse_model, layout(identity_method="paper"))
    landmarks = paper.project_landmarks(pose, identity, expression)
    fit = paper.fit(landmarks, accumulate=False)
    assert fit and np.all(np.isfinite(fit.identity)) and np.all(np.isfinite(fit.sparse60))
    truth = paper.shape(identity, expression, sparse_model.sparse_rows)
    map_fit = MorphableFitter(sparse_model, layout()).fit(landmarks, accumulate=False)
    assert aligned_error_cm(map_fit.sparse60, truth) < aligned_error_cm(fit.sparse60, truth)


def test_missing_landmarks_are_dropped(sparse_model, layout):
    identity, expression, pose = synthetic(sparse_model, seed=4)
    fitter = MorphableFitter(sparse_model, layout())
    landmarks = fitter.project_landmarks(pose, identity, expression)
    clean = fitter.fit(landmarks, accumulate=False)
    dropped = [0, 5, 20, 33, 50]
    landmarks[fitter.used_points[dropped]] = np.nan
    fit = fitter.fit(landmarks, accumulate=False)
    assert fit and np.all(np.isfinite(fit.sparse60)) and np.all(np.isfinite(fit.identity))
    assert np.all(fit.weights[dropped] == 0.0) and np.all(clean.weights[dropped] > 0.0)
    assert aligned_error_cm(fit.sparse60, clean.sparse60) < 0.25


def test_too_few_landmarks_is_a_value_not_an_exception(sparse_model, layout):
    fitter = MorphableFitter(sparse_model, layout())
    fit = fitter.fit(np.full((fitter.point_count, 2), np.nan))
    assert not fit and "usable landmarks" in fit.reason


def test_wild_landmarks_give_a_bounded_fit(sparse_model, layout):
    identity, expression, pose = synthetic(sparse_model, seed=5)
    fitter = MorphableFitter(sparse_model, layout())
    landmarks = fitter.project_landmarks(pose, identity, expression)
    clean = fitter.fit(landmarks, accumulate=False)
    wild = landmarks.copy()
    moved = [3, 9, 30, 41, 55]
    wild[fitter.used_points[moved]] += np.array([[400, -300], [-250, 500], [600, 0], [0, -800], [300, 300]])
    fit = fitter.fit(wild, accumulate=False)
    assert fit and np.all(np.isfinite(fit.identity))
    assert np.abs(fit.identity).max() <= FitConfig().identity_limit
    assert np.all((fit.expression >= 0) & (fit.expression <= 1))
    assert np.all(fit.weights[moved] < 0.1 * clean.weights[moved])
    assert aligned_error_cm(fit.sparse60, clean.sparse60) < 0.25


def test_garbage_landmarks_stay_finite(sparse_model, layout):
    fitter = MorphableFitter(sparse_model, layout())
    fit = fitter.fit(np.random.default_rng(0).uniform(0, 640, (fitter.point_count, 2)))
    if fit:
        assert np.all(np.isfinite(fit.identity)) and np.abs(fit.identity).max() <= FitConfig().identity_limit


def test_identity_evidence_accumulates_and_resets(sparse_model, layout):
    # One person seen in varied poses and expressions: the accumulated identity beats any single frame's.
    rng = np.random.default_rng(0)
    identity = rng.standard_normal(sparse_model.identity_count)
    neutral = np.zeros(sparse_model.expression_count)
    fitter = MorphableFitter(sparse_model, layout())
    truth = fitter.shape(identity, neutral, sparse_model.sparse_rows)

    def identity_error(coefficients):
        return aligned_error_cm(fitter.shape(coefficients, neutral, sparse_model.sparse_rows), truth)

    single_errors = []
    for _ in range(30):
        expression = np.zeros(sparse_model.expression_count)
        expression[rng.choice(sparse_model.expression_count, 2)] = rng.uniform(0.0, 0.6, 2)
        pose = Pose(rotation_from_euler(rng.uniform(-30, 30), rng.uniform(-15, 15), 0.0), np.array([320.0, 240.0]),
                    20.0)
        landmarks = fitter.project_landmarks(pose, identity, expression)
        landmarks += rng.normal(0.0, 2.0, landmarks.shape)
        single_errors.append(identity_error(MorphableFitter(sparse_model, layout()).fit(landmarks,
                                                                                        accumulate=False).identity))
        last = fitter.fit(landmarks)
    assert fitter.track.frames_accumulated == 30
    # (With 468 points one frame is already within about 1 mm; the expressions' sparsity prior leaves a
    # floor that more views do not lower.)
    assert identity_error(last.identity) < 0.9 * np.mean(single_errors)
    fitter.reset()
    assert fitter.track.frames_accumulated == 0 and not np.any(fitter.track.identity_estimate)


def test_a_held_identity_stays_through_a_video_while_pose_and_expression_follow(sparse_model, layout):
    identity, expression, pose = synthetic(sparse_model, seed=3)
    other = np.random.default_rng(4).standard_normal(sparse_model.identity_count)
    held = tuple(float(value) for value in other)
    fitter = MorphableFitter(sparse_model, layout(held_identity=held))
    for yaw in (0.0, 10.0, 20.0, 30.0):
        turned = replace(pose, rotation=rotation_from_euler(yaw, -10.0, 5.0))
        fit = fitter.fit(fitter.project_landmarks(turned, identity, expression))
        assert fit and np.array_equal(fit.identity, other)
        assert abs(float(fit.pose.rotation[0, 2]) - float(turned.rotation[0, 2])) < 0.05
    assert fitter.track.frames_accumulated == 0
    jaw = sparse_model.expression_names.index("jawOpen")
    assert fit.expression[jaw] > 0.2
    fitter.reset()
    assert np.array_equal(fitter.fit(fitter.project_landmarks(pose, identity, expression)).identity, other)
    with pytest.raises(ValueError, match="held_identity must have the model's"):
        MorphableFitter(sparse_model, layout(held_identity=(0.0, 1.0)))


def test_identity_evidence_from_the_whole_face_equals_the_direct_normal_equations(sparse_model):
    # (The 60-point layout: the evidence is the same code for either layout's rows.)
    # The evidence is built from the residual of the face with its identity and corrected by Aα; the
    # direct form builds the residual to mean + Cβ and the weighted design row by row.
    identity, expression, pose = synthetic(sparse_model, seed=8)
    fitter = MorphableFitter(sparse_model, FitConfig(landmarks="sparse60"))
    rows = fitter.silhouette_rows(pose, fitter.shape(identity, expression))
    targets = fitter.project_landmarks(pose, identity, expression) + np.random.default_rng(8).normal(0, 2.0, (60, 2))
    weights = np.random.default_rng(9).uniform(0.2, 1.0, 60)
    residual = image_residual(pose, fitter.shape(identity, expression, rows), targets)
    evidence = fitter.method.identity_evidence(residual, weights, pose, rows, identity)
    normal, rhs = evidence.normal, evidence.rhs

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


def test_a_round_that_holds_the_identity_keeps_it_and_gives_no_evidence(sparse_model):
    identity, expression, pose = synthetic(sparse_model, seed=3)
    fitter = MorphableFitter(sparse_model)
    shape = fitter.shape(identity, expression)
    rows = fitter.landmark_rows(pose, shape)
    targets = fitter.project_landmarks(pose, identity, expression)[fitter.used_points]
    start = FitRound(targets, np.ones(rows.size), pose, rows, shape[rows], identity, expression, solve_identity=False)
    held = fitter.method.step(start)
    assert held.evidence is None and held.identity is identity
    solved = fitter.method.step(replace(start, solve_identity=True))
    count = sparse_model.identity_count
    assert solved.evidence.normal.shape == (count, count) and solved.evidence.rhs.shape == (count,)
    assert not np.array_equal(solved.identity, identity)


def test_a_video_solves_the_identity_every_interval_and_it_still_settles(sparse_model, layout):
    # A head swinging slowly: every frame starts from the last, the identity is solved every fourth.
    rng = np.random.default_rng(3)
    identity = rng.standard_normal(sparse_model.identity_count)
    neutral = np.zeros(sparse_model.expression_count)
    errors = {}
    for interval in (1, 4):
        fitter = MorphableFitter(sparse_model, layout(identity_interval=interval))
        truth = fitter.shape(identity, neutral, sparse_model.sparse_rows)
        noise = np.random.default_rng(4)
        for frame in range(40):
            pose = Pose(rotation_from_euler(20.0 * np.sin(frame / 6.0), 5.0, 0.0), np.array([320.0, 240.0]), 20.0)
            landmarks = fitter.project_landmarks(pose, identity, neutral)
            fit = fitter.fit(landmarks + noise.normal(0.0, 1.0, landmarks.shape))
        assert fitter.track.frames_accumulated == 1 + 39 // interval
        errors[interval] = aligned_error_cm(fitter.shape(fit.identity, neutral, sparse_model.sparse_rows), truth)
    single = MorphableFitter(sparse_model, layout()).fit(landmarks, accumulate=False).identity
    single_error = aligned_error_cm(fitter.shape(single, neutral, sparse_model.sparse_rows), truth)
    assert errors[4] < 0.8 * single_error and errors[4] < 1.25 * errors[1], (errors, single_error)


def test_contour_slides_to_the_silhouette(sparse_model):
    fitter = MorphableFitter(sparse_model, FitConfig(landmarks="sparse60"))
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


def test_bad_points_shape_is_named(sparse_model, layout):
    with pytest.raises(ValueError, match="points"):
        MorphableFitter(sparse_model, layout()).fit(np.zeros((68, 2)))


def test_video_fit_follows_a_turning_head_and_a_sudden_jump(sparse_model, layout):
    # Frames start from the last fit while the head turns smoothly; a jump of 60° starts over.
    identity, expression, _ = synthetic(sparse_model, 7)
    fitter = MorphableFitter(sparse_model, layout())
    rng = np.random.default_rng(7)
    yaws = [*np.arange(-30.0, 31.0, 3.0), -30.0]
    for frame, yaw in enumerate(yaws):
        rotation = rotation_from_euler(yaw, 5.0, 0.0)
        pose = Pose(rotation, np.array([320.0 + 2.0 * frame, 240.0]), 20.0)
        landmarks = fitter.project_landmarks(pose, identity, expression)
        fit = fitter.fit(landmarks + rng.normal(0.0, 0.5, landmarks.shape))
        cosine = (np.trace(fit.pose.rotation.T @ rotation) - 1.0) / 2.0
        assert np.degrees(np.arccos(min(cosine, 1.0))) < 2.0, f"frame {frame} at yaw {yaw}"
        assert fit.reprojection_px < 1.5, f"frame {frame} at yaw {yaw}"


def identity_error_cm(fitter, sparse_model, identity, truth_identity):
    neutral = np.zeros(sparse_model.expression_count)
    truth = fitter.shape(truth_identity, neutral, sparse_model.sparse_rows)
    return aligned_error_cm(fitter.shape(identity, neutral, sparse_model.sparse_rows), truth)


def test_a_head_turn_lowers_the_identity_error_and_a_long_still_stretch_does_not_pull_it_back(sparse_model):
    # Landmarks off by the same few pixels in every frame of a view (as a network's reading of a face
    # is): frames of one view add nothing new, a turn adds views.
    rng = np.random.default_rng(11)
    identity = rng.standard_normal(sparse_model.identity_count)
    neutral = np.zeros(sparse_model.expression_count)
    fitter = MorphableFitter(sparse_model)
    bias = rng.normal(0.0, 1.5, (fitter.point_count, 2))

    def frame(yaw):
        pose = Pose(rotation_from_euler(yaw, 3.0, 0.0), np.array([320.0, 240.0]), 20.0)
        landmarks = fitter.project_landmarks(pose, identity, neutral)
        return fitter.fit(landmarks + bias + rng.normal(0.0, 0.5, landmarks.shape))

    for _ in range(40):
        still = frame(0.0)
    still_error = identity_error_cm(fitter, sparse_model, still.identity, identity)
    fitter.reset()
    for yaw in np.linspace(-35.0, 35.0, 40):
        turned = frame(yaw)
    turned_error = identity_error_cm(fitter, sparse_model, turned.identity, identity)
    estimates = []
    for _ in range(200):
        estimates.append(frame(0.0).identity)
    after_error = identity_error_cm(fitter, sparse_model, estimates[-1], identity)
    assert turned_error < 0.9 * still_error, (turned_error, still_error)
    assert after_error < 1.1 * turned_error, (after_error, turned_error)
    # It settles: over the second half of the still stretch the identity hardly moves.
    assert np.linalg.norm(estimates[-1] - estimates[100]) < 0.1 * np.linalg.norm(estimates[-1])


def test_a_neutral_face_turning_its_head_fits_to_near_zero_expressions(sparse_model):
    # A real face is not quite a model face: smooth bumps of a few millimetres that no identity mode
    # makes, which the blendshapes' local motions (a puffed cheek, a raised brow) could soak up.
    rng = np.random.default_rng(12)
    identity = rng.standard_normal(sparse_model.identity_count)
    neutral = np.zeros(sparse_model.expression_count)
    fitter = MorphableFitter(sparse_model)
    face = fitter.shape(identity, neutral, sparse_model.mesh_rows)
    for centre in face[rng.choice(len(face), 8, replace=False)]:
        reach = np.exp(-np.sum((face - centre) ** 2, axis=1) / (2 * 1.5 ** 2))
        face = face + reach[:, None] * rng.normal(0.0, 0.3, 3)
    largest = []
    for frame in range(120):
        yaw = 35.0 * np.sin(frame / 12.0)
        pose = Pose(rotation_from_euler(yaw, 5.0 * np.cos(frame / 17.0), 0.0), np.array([320.0, 240.0]), 20.0)
        landmarks = pose.project(face)
        largest.append(fitter.fit(landmarks + rng.normal(0.0, 1.0, landmarks.shape)).expression.max())
    # (Without the expressions' sparsity prior: 0.15 and 0.23.)
    assert np.median(largest) <= 0.1 and np.percentile(largest, 90) <= 0.2, (np.median(largest),
                                                                               np.percentile(largest, 90))


def sideways_on_a_turn_at_the_relief(sparse_model, config):
    """A face whose points sit at the network's relief turning ±35°, fitted as a video with ``config``:
    each frame's largest sideways jaw or mouth weight."""
    from stream_cari.model.mesh_depth import MeshDepth

    relief = sparse_model.with_mesh_relief(MeshDepth.load().offset_cm)
    names = sparse_model.expression_names
    sideways = [names.index(name) for name in ("jawLeft", "jawRight", "mouthLeft", "mouthRight")]
    rng = np.random.default_rng(3)
    identity = rng.standard_normal(sparse_model.identity_count)
    face = relief.mean[relief.mesh_rows] + np.einsum("k,kia->ia", identity, relief.identity[:, relief.mesh_rows])
    fitter = MorphableFitter(sparse_model, config)
    largest = []
    for frame in range(90):
        pose = Pose(rotation_from_euler(35.0 * np.sin(frame / 10.0), 0.0, 0.0), np.array([320.0, 240.0]), 20.0)
        fit = fitter.fit(pose.project(face) + rng.normal(0.0, 0.5, (face.shape[0], 2)))
        largest.append(fit.expression[sideways].max())
    return np.array(largest)


def test_points_turning_as_the_networks_do_are_not_read_as_a_sideways_jaw_by_default(sparse_model):
    """The network's points turn as points of its own relief: fitted at ICT's surface (the default), the
    difference was read as a jaw and a mouth moved sideways with the turn until they paid twice."""
    default, paying_alike = (sideways_on_a_turn_at_the_relief(sparse_model, config)
                             for config in (FitConfig(), FitConfig(sideways_sparsity=1.0)))
    # (At the default 0.02 / 0.08; paying as the others do, 0.20 / 0.27.)
    assert np.percentile(default, 90) <= 0.15 and np.median(paying_alike) >= 0.1


def test_a_sideways_jaw_or_mouth_pays_more_than_other_blendshapes_and_the_eyes_nothing(sparse_model):
    from stream_cari.fitting.design import ModeDesigns

    sparsity = dict(zip(sparse_model.expression_names,
                        ModeDesigns(sparse_model, FitConfig(expression_sparsity=10.0, sideways_sparsity=2.5))
                        .expression_sparsity))
    assert [sparsity[name] for name in ("jawLeft", "jawRight", "mouthLeft", "mouthRight")] == [25.0] * 4
    assert sparsity["jawOpen"] == sparsity["mouthSmile_L"] == 10.0 and sparsity["eyeBlink_L"] == 0.0


def test_points_at_the_networks_relief_are_not_read_as_a_jaw_moved_with_the_turn(sparse_model):
    """The mechanism of ``network_relief``: points that turn as points of the relief do are read back
    neutral at the relief, and at ICT's surface as a jaw and a mouth moved sideways with the head (the
    sideways blendshapes at the others' sparsity, as before ``sideways_sparsity``)."""
    from stream_cari.model.mesh_depth import MeshDepth

    offset = MeshDepth.load().offset_cm
    relief = sparse_model.with_mesh_relief(offset)
    moved = relief.mean - sparse_model.mean
    np.testing.assert_allclose(moved[sparse_model.mesh_rows, 2], offset, atol=1e-12)
    assert not np.delete(moved, sparse_model.mesh_rows, axis=0).any() and not moved[:, :2].any()
    with pytest.raises(ValueError, match="offset_cm"):
        sparse_model.with_mesh_relief(offset[:10])

    largest = {matched: sideways_on_a_turn_at_the_relief(sparse_model, FitConfig(network_relief=matched,
                                                                                  sideways_sparsity=1.0))
               for matched in (True, False)}
    assert np.percentile(largest[True], 90) <= 0.05, np.percentile(largest[True], 90)
    # (0.21 and 0.27 with the packaged offsets.)
    assert np.median(largest[False]) >= 0.1, np.median(largest[False])


@pytest.mark.parametrize("name, weight, least_share", [
    ("jawOpen", 0.5, 0.6), ("eyeBlink_L", 1.0, 0.6), ("mouthSmile_R", 0.7, 0.6),
    # A sideways mouth or jaw pays more (it could be a turn of the head), and is read less fully: mouthLeft
    # 0.6 shares 0.91 of its motion (0.98 paying as the others do), jawRight 0.8 0.54 (0.64).
    ("mouthLeft", 0.6, 0.8), ("jawRight", 0.8, 0.4)])
def test_talking_blinking_and_smiling_still_come_through(sparse_model, name, weight, least_share):
    rng = np.random.default_rng(13)
    identity = rng.standard_normal(sparse_model.identity_count)
    fitter = MorphableFitter(sparse_model)
    names = sparse_model.expression_names
    for frame in range(30):
        expression = np.zeros(sparse_model.expression_count)
        # Neutral frames, then the expression: the identity has settled on the neutral face first.
        if frame >= 20:
            expression[names.index(name)] = weight
        pose = Pose(rotation_from_euler(10.0 * np.sin(frame / 5.0), 0.0, 0.0), np.array([320.0, 240.0]), 20.0)
        landmarks = fitter.project_landmarks(pose, identity, expression)
        fit = fitter.fit(landmarks + rng.normal(0.0, 1.0, landmarks.shape))
    # What counts is the face's motion: an eyelid closing reads as a blink or partly as looking down
    # (the landmarks cannot tell them apart), so compare the displacement the expressions make.
    true_motion = (sparse_model.expression[:, sparse_model.mesh_rows].T @ expression).T
    fitted_motion = (sparse_model.expression[:, sparse_model.mesh_rows].T @ fit.expression).T
    share = float((fitted_motion * true_motion).sum() / (true_motion * true_motion).sum())
    assert share >= least_share, (share, dict(zip(names, fit.expression.round(2))))


@pytest.mark.parametrize("changes, named", [
    ({"landmarks": "dlib"}, "landmarks"), ({"mesh_sigma_cm": float("nan")}, "mesh_sigma_cm"),
    ({"mesh_sigma_cm": 0.0}, "mesh_sigma_cm"), ({"expression_sparsity": -1.0}, "expression_sparsity"),
    ({"expression_sparsity": float("inf")}, "expression_sparsity"), ({"view_bin_deg": 0.0}, "view_bin_deg"),
    ({"sideways_sparsity": -1.0}, "sideways_sparsity"), ({"sideways_sparsity": float("nan")}, "sideways_sparsity"),
    ({"frames_per_view": float("nan")}, "frames_per_view"), ({"landmark_sigma_cm": float("inf")}, "landmark_sigma_cm"),
    ({"held_identity": (0.0, float("nan"))}, "held_identity"),
    ({"held_detail": ((0.0, float("inf"), 0.0),) * 60}, "held_detail must hold finite"),
    ({"held_detail": ((0.0, 0.0),) * 60}, "held_detail must be 60 rows"), ({"held_detail": ()}, "held_detail must be 60"),
])
def test_fit_config_names_a_bad_value(changes, named):
    from stream_cari.errors import InputError

    with pytest.raises(InputError, match=named):
        FitConfig(**changes)
