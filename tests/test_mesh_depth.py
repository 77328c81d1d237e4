"""The face-mesh network's depth as a weak cue of the fit: its relation to the model, and what it adds."""

import json
from dataclasses import replace

import numpy as np
import pytest

from stream_cari.config import FitConfig
from stream_cari.errors import PackageDataError
from stream_cari.fitting.camera import rotation_from_vector
from stream_cari.fitting.design import (depth_basis, depth_pose_columns, depth_residual, depth_rows, image_residual,
                                        root_weights)
from stream_cari.fitting.morphable import MorphableFitter
from stream_cari.model.correspondence import MESH_POINT_COUNT
from stream_cari.model.mesh_depth import MAX_OFFSET_CM, MeshDepth
from stream_cari.types import Pose, rotation_from_euler


@pytest.fixture(scope="module")
def sparse_model(face_model_available):
    from stream_cari.assets import load_face_model
    from stream_cari.model.sparse import SparseModel

    return SparseModel.from_face_model(load_face_model())


#: A fit that takes the network's depth (the default leaves it out).
WITH_DEPTH = FitConfig(depth_sigma_cm=0.5)


def network_points(fitter, pose, identity, expression, relation, frame_offset=37.0):
    """The 468 points as the network gives them: image x, y and its depth, away from the camera, with
    the per-point offset of ``relation`` and an offset of the frame's own; shape (468, 3)."""
    # The network's depth is its own relief: ICT's surface plus the offset every face shares, which the rows
    # of a fitter matching the points at that relief hold already.
    relief = fitter.shape(identity, expression)[fitter.model.mesh_rows] @ pose.rotation[2]
    if not fitter.config.takes_relief:
        relief = relief + relation.offset_cm
    model_depth_px = pose.scale * relief
    depth = -relation.scale * model_depth_px + frame_offset
    return np.column_stack([fitter.project_landmarks(pose, identity, expression), depth])


def a_face(sparse_model, seed, yaw=15.0):
    rng = np.random.default_rng(seed)
    identity = rng.standard_normal(sparse_model.identity_count)
    expression = np.zeros(sparse_model.expression_count)
    pose = Pose(rotation_from_euler(yaw, -5.0, 2.0), np.array([320.0, 240.0]), 12.0)
    return identity, expression, pose


def shape_error_cm(fitter, fit, identity, expression):
    truth = fitter.shape(identity, expression, fitter.model.sparse_rows)
    return float(np.linalg.norm(fit.sparse60 - truth, axis=1).mean())


def test_the_packaged_relation_loads():
    relation = MeshDepth.load()
    assert 0.5 <= relation.scale <= 2.0
    assert relation.offset_cm.shape == (MESH_POINT_COUNT,) and np.isfinite(relation.offset_cm).all()
    assert abs(relation.offset_cm.mean()) < 1e-3
    np.testing.assert_allclose(relation.model_depth_px(np.array([2.0 * relation.scale])), [-2.0])


@pytest.mark.parametrize("record, named", [
    ("not json", "not JSON"), ("[]", "must hold a JSON object"),
    ({"offset_cm": [0.0] * MESH_POINT_COUNT}, "scale must be a number"),
    ({"scale": 5.0, "offset_cm": [0.0] * MESH_POINT_COUNT}, "scale must be a number"),
    ({"scale": True, "offset_cm": [0.0] * MESH_POINT_COUNT}, "scale must be a number"),
    ({"scale": 1.0, "offset_cm": [0.0] * 60}, "offset_cm must be a list of 468"),
    ({"scale": 1.0, "offset_cm": ["0"] * MESH_POINT_COUNT}, "offset_cm must be a list of 468"),
    ({"scale": 1.0, "offset_cm": [MAX_OFFSET_CM + 1.0] * MESH_POINT_COUNT}, "offset_cm must be finite numbers"),
])
def test_a_damaged_relation_is_refused_naming_what_is_wrong(record, named):
    text = record if isinstance(record, str) else json.dumps(record)
    with pytest.raises(PackageDataError, match=f"mesh_depth.json: .*{named}"):
        MeshDepth.load(text)


def test_the_frames_own_depth_offset_is_free():
    rng = np.random.default_rng(0)
    pose = Pose(rotation_from_euler(10.0, 5.0, 0.0), np.zeros(2), 9.0)
    points, depths, offset = rng.normal(size=(30, 3)), rng.normal(size=30), rng.normal(size=30)
    root_w = rng.uniform(0.0, 2.0, 30)
    residual = depth_residual(pose, points, depths, offset, root_w)
    np.testing.assert_allclose(depth_residual(pose, points, depths + 5.0, offset, root_w), residual, atol=1e-12)
    # Weighted, the residual and every column of the design are orthogonal to a constant row.
    basis = rng.normal(size=(3, 30, 4))
    assert abs(root_w @ residual) < 1e-10
    np.testing.assert_allclose(root_w @ depth_basis(basis, pose, root_w), 0.0, atol=1e-10)


def test_the_depth_rows_follow_the_model_as_the_pose_and_identity_change(sparse_model):
    # The linearisation of the depth rows against a finite difference of the residual.
    fitter = MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=MeshDepth.load())
    identity, expression, pose = a_face(sparse_model, seed=1)
    rows = fitter.landmark_rows(pose, fitter.shape(identity, expression))
    root_w = np.ones(rows.size)
    depths = np.random.default_rng(2).normal(size=rows.size)
    offset = np.zeros(rows.size)

    def residual(coefficients):
        return depth_residual(pose, fitter.shape(coefficients, expression, rows), depths, offset, root_w)

    step = np.zeros(sparse_model.identity_count)
    step[[0, 7, 30]] = [1e-3, -2e-3, 1.5e-3]
    design = depth_basis(np.ascontiguousarray(sparse_model.identity.transpose(2, 1, 0)).take(rows, axis=1), pose,
                         root_w)
    np.testing.assert_allclose(residual(identity) - residual(identity + step), design @ step, atol=1e-9)


def test_the_depth_rows_pose_columns_follow_a_turn_and_a_change_of_scale(sparse_model):
    # The network's depth of a face, moved by a small rotation ω and scale change δ, changes the
    # (centred) residual by minus the columns times (ω, δ): the scale moves the whole relief the
    # network sees, the shared offset included.
    identity, expression, pose = a_face(sparse_model, seed=3)
    fitter = MorphableFitter(sparse_model, FitConfig())
    rows = fitter.landmark_rows(pose, fitter.shape(identity, expression))
    points = fitter.shape(identity, expression, rows)
    offset = np.random.default_rng(4).normal(0.0, 0.4, rows.size)
    depths = pose.scale * (points @ pose.rotation[2] + offset) + 25.0
    root_w = np.random.default_rng(5).uniform(0.5, 1.5, rows.size)
    before = depth_residual(pose, points, depths, offset, root_w)
    columns = depth_rows(depth_pose_columns(points @ pose.rotation.T, offset), root_w)
    for increment in ([1e-4, 0, 0, 0], [0, -2e-4, 0, 0], [0, 0, 3e-4, 0], [0, 0, 0, 1e-4], [1e-4, 1e-4, 0, -1e-4]):
        omega, delta = np.array(increment[:3]), increment[3]
        moved = Pose(rotation_from_vector(omega) @ pose.rotation, pose.translation, pose.scale * (1.0 + delta))
        change = depth_residual(moved, points, depths, offset, root_w) - before
        predicted = -columns @ np.array([*omega, delta, 0.0, 0.0])
        np.testing.assert_allclose(change, predicted, atol=2e-3 * np.abs(predicted).max())


def test_a_frames_identity_evidence_holds_its_depth_rows(sparse_model):
    # The evidence with depth against the normal equations built row by row.
    relation = MeshDepth.load()
    identity, expression, pose = a_face(sparse_model, seed=9)
    fitter = MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=relation)
    rows = fitter.landmark_rows(pose, fitter.shape(identity, expression))
    points = network_points(fitter, pose, identity, expression, relation)[fitter.used_points]
    rng = np.random.default_rng(10)
    targets = points[:, :2] + rng.normal(0.0, 1.0, (rows.size, 2))
    depths = relation.model_depth_px(points[:, 2]) + rng.normal(0.0, 2.0, rows.size)
    offset = relation.offset_cm[fitter.used_points]
    weights, depth_w = rng.uniform(0.2, 1.0, rows.size), rng.uniform(0.5, 2.0, rows.size)
    shape = fitter.shape(identity, expression, rows)
    plane = fitter.method.identity_evidence(image_residual(pose, shape, targets), weights, pose, rows, identity)
    both = fitter.method.identity_evidence(image_residual(pose, shape, targets), weights, pose, rows, identity,
                                           depth_residual(pose, shape, depths, offset, depth_w), depth_w)
    without_identity = fitter.shape(np.zeros_like(identity), expression, rows)
    raw = depths / pose.scale - offset - without_identity @ pose.rotation[2]
    share = depth_w ** 2 / (depth_w ** 2).sum()
    direct_residual = depth_w * (raw - share @ raw)
    modes = np.einsum("a,kia->ik", pose.rotation[2], sparse_model.identity[:, rows])
    direct = depth_w[:, None] * (modes - share @ modes)
    np.testing.assert_allclose(both.normal - plane.normal, direct.T @ direct, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(both.rhs - plane.rhs, direct.T @ direct_residual, rtol=1e-9, atol=1e-7)


@pytest.mark.parametrize("network_relief", [False, True])
def test_a_clean_depth_counts_its_points_weight_at_the_depth_sigma(sparse_model, network_relief):
    # At the network's relief the rows hold the shared offset: it must not be taken off the depth again.
    relation = MeshDepth.load()
    identity, expression, pose = a_face(sparse_model, seed=11)
    config = FitConfig(depth_sigma_cm=0.8, network_relief=network_relief)
    fitter = MorphableFitter(sparse_model, config, mesh_depth=relation)
    rows = fitter.landmark_rows(pose, fitter.shape(identity, expression))
    points = network_points(fitter, pose, identity, expression, relation)
    depths = relation.model_depth_px(points[fitter.used_points, 2])
    weights = sparse_model.mesh_weights[fitter.used_points] * (config.landmark_sigma_cm / config.mesh_sigma_cm) ** 2
    root_w = fitter._depth_weights(weights, np.ones(rows.size, bool), pose, fitter.shape(identity, expression, rows),
                                   depths)
    # A point of image σ 0.3 cm and depth σ 0.8 cm: its depth row weighs 1/0.8 per cm, as its image rows 1/0.3.
    np.testing.assert_allclose(root_w, np.sqrt(sparse_model.mesh_weights[fitter.used_points]) / 0.8)
    np.testing.assert_allclose(root_weights(weights)[:rows.size] / config.landmark_sigma_cm,
                               np.sqrt(sparse_model.mesh_weights[fitter.used_points]) / 0.3)
    # A point the image plane weighs down is weighed down in depth alike; a depth 3 cm off, by its own error.
    used = np.flatnonzero(sparse_model.mesh_weights[fitter.used_points] > 0)[:2]
    down, off = weights.copy(), depths.copy()
    down[used[0]] *= 0.25
    off[used[1]] += 3.0 * pose.scale
    robust = fitter._depth_weights(down, np.ones(rows.size, bool), pose, fitter.shape(identity, expression, rows), off)
    assert robust[used[0]] == pytest.approx(0.5 * root_w[used[0]])
    assert 0.0 < robust[used[1]] < 0.3 * root_w[used[1]]


def test_wild_depths_do_not_carry_the_fit_off(sparse_model):
    relation = MeshDepth.load()
    identity, expression, pose = a_face(sparse_model, seed=12)
    fitter = MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=relation)
    points = network_points(fitter, pose, identity, expression, relation)
    clean = fitter.fit(points, accumulate=False)
    plane = MorphableFitter(sparse_model, FitConfig()).fit(points[:, :2], accumulate=False)
    one_wild = points.copy()
    one_wild[fitter.used_points[7], 2] += 1000.0
    fit = fitter.fit(one_wild, accumulate=False)
    assert fit and shape_error_cm(fitter, fit, identity, expression) < 1.2 * shape_error_cm(fitter, clean, identity,
                                                                                            expression) + 0.01
    for scale in (1e6, 1e300):  # every depth absurd, or overflowing: the image plane alone
        absurd = points.copy()
        absurd[:, 2] *= scale
        fit = fitter.fit(absurd, accumulate=False)
        assert fit and fit.pose.scale > 0 and np.isfinite(fit.identity).all()
        np.testing.assert_allclose(fit.identity, plane.identity, atol=1e-9)
    # A video: one frame with a wild depth leaves no trace in the frames after it.
    steady, glitched = (MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=relation) for _ in range(2))
    for frame in range(12):
        turned = replace(pose, rotation=rotation_from_euler(10.0 + 2.0 * frame, -5.0, 2.0))
        frame_points = network_points(steady, turned, identity, expression, relation)
        last_steady = steady.fit(frame_points)
        if frame == 4:
            frame_points = frame_points.copy()
            frame_points[fitter.used_points[:5], 2] += 3.0e4
        last_glitched = glitched.fit(frame_points)
    np.testing.assert_allclose(last_glitched.sparse60, last_steady.sparse60, atol=0.02)


def test_the_papers_method_fits_a_video_given_the_depth_it_does_not_take(sparse_model):
    relation = MeshDepth.load()
    identity, expression, pose = a_face(sparse_model, seed=13)
    for landmarks in ("mesh", "sparse60"):
        fitter = MorphableFitter(sparse_model, replace(WITH_DEPTH, landmarks=landmarks, identity_method="paper"),
                                 mesh_depth=relation)
        plane_fitter = MorphableFitter(sparse_model, FitConfig(landmarks=landmarks, identity_method="paper"))
        for frame in range(4):
            turned = replace(pose, rotation=rotation_from_euler(10.0 + 3.0 * frame, -5.0, 2.0))
            points = network_points(MorphableFitter(sparse_model, FitConfig()), turned, identity, expression, relation)
            fit = fitter.fit(points if landmarks == "mesh" else points[:60, :2])
            plane = plane_fitter.fit(points[:, :2] if landmarks == "mesh" else points[:60, :2])
            assert fit and np.isfinite(fit.identity).all()
            np.testing.assert_array_equal(fit.identity, plane.identity)


def test_the_depth_pins_the_face_where_the_image_plane_is_noisy(sparse_model):
    relation = MeshDepth.load()
    errors = {"plane": [], "depth": []}
    for seed in range(4):
        identity, expression, pose = a_face(sparse_model, seed=seed)
        plane = MorphableFitter(sparse_model, FitConfig())
        with_depth = MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=relation)
        points = network_points(with_depth, pose, identity, expression, relation)
        points[:, :2] += np.random.default_rng(seed + 10).normal(0.0, 1.5, (points.shape[0], 2))
        errors["plane"].append(shape_error_cm(plane, plane.fit(points, accumulate=False), identity, expression))
        errors["depth"].append(shape_error_cm(with_depth, with_depth.fit(points, accumulate=False), identity,
                                              expression))
    assert np.mean(errors["depth"]) < 0.85 * np.mean(errors["plane"]), errors


def test_the_offset_every_face_shares_is_not_read_as_the_persons(sparse_model):
    # The network's relief differs from ICT's in a way a face could differ (the depth of two identity modes
    # at 4 σ): told of it, the fit takes the depth as it is; not told, it reads it as the person's.
    identity, expression, pose = a_face(sparse_model, seed=6)
    relief = 4.0 * (sparse_model.identity[3] - sparse_model.identity[11])[sparse_model.mesh_rows] @ pose.rotation[2]
    relation = MeshDepth(0.95, relief - relief.mean())
    told = MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=relation)
    points = network_points(told, pose, identity, expression, relation)
    untold = MorphableFitter(sparse_model, WITH_DEPTH,
                             mesh_depth=replace(relation, offset_cm=np.zeros(MESH_POINT_COUNT)))
    told_error = shape_error_cm(told, told.fit(points, accumulate=False), identity, expression)
    untold_error = shape_error_cm(untold, untold.fit(points, accumulate=False), identity, expression)
    assert told_error < 0.6 * untold_error, (told_error, untold_error)


def test_without_a_relation_or_with_a_zero_sigma_the_depth_is_ignored(sparse_model):
    relation = MeshDepth.load()
    identity, expression, pose = a_face(sparse_model, seed=7)
    reference = MorphableFitter(sparse_model, FitConfig())
    points = network_points(reference, pose, identity, expression, relation)
    plane = reference.fit(points[:, :2], accumulate=False)
    for fitter in (MorphableFitter(sparse_model, FitConfig()),
                   MorphableFitter(sparse_model, FitConfig(depth_sigma_cm=0.0), mesh_depth=relation)):
        np.testing.assert_array_equal(fitter.fit(points, accumulate=False).identity, plane.identity)
    sparse = np.column_stack([points[:60, :2], np.full(60, 50.0)])
    sparse_plane = MorphableFitter(sparse_model, FitConfig(landmarks="sparse60")).fit(sparse[:, :2], accumulate=False)
    sparse_given = MorphableFitter(sparse_model, replace(WITH_DEPTH, landmarks="sparse60"), mesh_depth=relation).fit(
        sparse, accumulate=False)
    np.testing.assert_array_equal(sparse_given.identity, sparse_plane.identity)
    taken = MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=relation).fit(points, accumulate=False)
    assert not np.array_equal(taken.identity, plane.identity)


def test_missing_depths_drop_out_and_the_video_evidence_takes_the_depth(sparse_model):
    relation = MeshDepth.load()
    identity, expression, pose = a_face(sparse_model, seed=8)
    fitter = MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=relation)
    points = network_points(fitter, pose, identity, expression, relation)
    points[::3, 2] = np.nan
    for yaw in (15.0, 18.0, 21.0, 30.0):
        fit = fitter.fit(network_points(fitter, replace(pose, rotation=rotation_from_euler(yaw, -5.0, 2.0)),
                                        identity, expression, relation))
        assert fit and np.isfinite(fit.identity).all()
    assert fitter.track.frames_accumulated > 0
    fit = fitter.fit(points, accumulate=False)
    assert fit and np.isfinite(fit.identity).all() and np.isfinite(fit.sparse60).all()


def test_a_videos_gathered_identity_evidence_holds_the_depth(sparse_model):
    relation = MeshDepth.load()
    identity, expression, pose = a_face(sparse_model, seed=14)
    with_depth = MorphableFitter(sparse_model, WITH_DEPTH, mesh_depth=relation)
    plane = MorphableFitter(sparse_model, FitConfig())
    for frame in range(10):
        turned = replace(pose, rotation=rotation_from_euler(-20.0 + 5.0 * frame, -5.0, 2.0))
        points = network_points(plane, turned, identity, expression, relation)
        assert with_depth.fit(points) and plane.fit(points)
    # Each depth row adds (R B)_z ᵀ(R B)_z at (mesh σ / depth σ)² of its point's weight: about a third more.
    ratio = np.trace(with_depth.track.evidence.normal) / np.trace(plane.track.evidence.normal)
    assert ratio > 1.1, ratio


@pytest.mark.parametrize("sigma", [-0.5, 0.001, 1e-200, 101.0, float("nan"), float("inf")])
def test_a_depth_sigma_out_of_range_is_named(sigma):
    from stream_cari.errors import InputError

    with pytest.raises(InputError, match="depth_sigma_cm"):
        FitConfig(depth_sigma_cm=sigma)


def test_the_fit_stage_takes_the_depth_only_where_asked(face_model_available):
    from stream_cari.stages import FitStage

    assert FitStage(FitConfig()).fitter._mesh_depth is None
    assert FitStage(WITH_DEPTH).fitter._mesh_depth is not None
    assert FitStage(replace(WITH_DEPTH, landmarks="sparse60")).fitter._mesh_depth is None


def test_a_fit_that_diverges_is_refused_not_returned(sparse_model):
    # A round that ends at a non-positive scale or a non-finite identity (what absurd input can drive
    # a least-squares step to) gives no fit and leaves the track as it was.
    from stream_cari.fitting.design import RoundResult

    class Diverging:
        """The fitter's own method, its round's pose broken by ``broken_pose`` and identity scaled by ``factor``."""

        def __init__(self, method, broken_pose, factor):
            self.method, self.broken_pose, self.factor = method, broken_pose, factor

        def step(self, problem):
            done = self.method.step(problem)
            return RoundResult(self.broken_pose(done.pose), done.identity * self.factor, done.expression, None)

        def identity_evidence(self, *args):
            return self.method.identity_evidence(*args)

    identity, expression, pose = a_face(sparse_model, seed=15)
    for broken_pose, identity_factor in ((lambda p: replace(p, scale=-p.scale), 1.0), (lambda p: p, np.nan)):
        fitter = MorphableFitter(sparse_model, FitConfig())
        points = fitter.project_landmarks(pose, identity, expression)
        fitter.method = Diverging(fitter.method, broken_pose, identity_factor)
        fit = fitter.fit(points)
        assert not fit and fit.reason == "the fit diverged"
        assert fitter.track.last_frame is None and fitter.track.frames_accumulated == 0
