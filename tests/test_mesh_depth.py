"""The face-mesh network's depth as a weak cue of the fit: its relation to the model, and what it adds."""

import json
from dataclasses import replace

import numpy as np
import pytest

from stream_cari.config import FitConfig
from stream_cari.errors import PackageDataError
from stream_cari.fitting.design import depth_basis, depth_residual
from stream_cari.fitting.morphable import MorphableFitter
from stream_cari.model.correspondence import MESH_POINT_COUNT
from stream_cari.model.mesh_depth import MAX_OFFSET_CM, MeshDepth
from stream_cari.types import Pose, rotation_from_euler


@pytest.fixture(scope="module")
def sparse_model(face_model_available):
    from stream_cari.assets import load_face_model
    from stream_cari.model.sparse import SparseModel

    return SparseModel.from_face_model(load_face_model())


def network_points(fitter, pose, identity, expression, relation, frame_offset=37.0):
    """The 468 points as the network gives them: image x, y and its depth, away from the camera, with
    the per-point offset of ``relation`` and an offset of the frame's own; shape (468, 3)."""
    shape = fitter.shape(identity, expression)[fitter.model.mesh_rows]
    model_depth_px = pose.scale * (shape @ pose.rotation[2] + relation.offset_cm)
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
    fitter = MorphableFitter(sparse_model, FitConfig(), mesh_depth=MeshDepth.load())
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


def test_the_depth_pins_the_face_where_the_image_plane_is_noisy(sparse_model):
    relation = MeshDepth.load()
    errors = {"plane": [], "depth": []}
    for seed in range(4):
        identity, expression, pose = a_face(sparse_model, seed=seed)
        plane = MorphableFitter(sparse_model, FitConfig())
        with_depth = MorphableFitter(sparse_model, FitConfig(), mesh_depth=relation)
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
    told = MorphableFitter(sparse_model, FitConfig(), mesh_depth=relation)
    points = network_points(told, pose, identity, expression, relation)
    untold = MorphableFitter(sparse_model, FitConfig(), mesh_depth=replace(relation, offset_cm=np.zeros(MESH_POINT_COUNT)))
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
                   MorphableFitter(sparse_model, FitConfig(depth_sigma_cm=0.0), mesh_depth=relation),
                   MorphableFitter(sparse_model, FitConfig(landmarks="sparse60"), mesh_depth=relation)):
        fitted = fitter.fit(points if fitter.config.landmarks == "mesh" else points[:60, :2], accumulate=False)
        if fitter.config.landmarks == "mesh":
            np.testing.assert_array_equal(fitted.identity, plane.identity)
    taken = MorphableFitter(sparse_model, FitConfig(), mesh_depth=relation).fit(points, accumulate=False)
    assert not np.array_equal(taken.identity, plane.identity)


def test_missing_depths_drop_out_and_the_video_evidence_takes_the_depth(sparse_model):
    relation = MeshDepth.load()
    identity, expression, pose = a_face(sparse_model, seed=8)
    fitter = MorphableFitter(sparse_model, FitConfig(), mesh_depth=relation)
    points = network_points(fitter, pose, identity, expression, relation)
    points[::3, 2] = np.nan
    for yaw in (15.0, 18.0, 21.0, 30.0):
        fit = fitter.fit(network_points(fitter, replace(pose, rotation=rotation_from_euler(yaw, -5.0, 2.0)),
                                        identity, expression, relation))
        assert fit and np.isfinite(fit.identity).all()
    assert fitter.track.frames_accumulated > 0
    assert fitter.fit(points, accumulate=False)
