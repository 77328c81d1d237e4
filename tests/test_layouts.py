import json

import numpy as np

from stream_cari.model.layouts import IBUG_POINT_COUNT, LandmarkLayout, yaw_cue


def fake_mesh(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(100, 300, (468, 2)), rng.normal(0, 10, 468)])


def test_sparse60_is_ibug68_without_inner_lip():
    ibug = np.arange(68 * 2, dtype=np.float32).reshape(68, 2)
    sparse = LandmarkLayout.sparse60(ibug)
    assert sparse.shape == (60, 2)
    np.testing.assert_array_equal(sparse, np.delete(ibug, np.arange(60, 68), axis=0))


def test_raw_mapping_averages_the_listed_mesh_points():
    layout = LandmarkLayout.load(corrected=False)
    from importlib import resources
    correspondence = json.loads(resources.files("stream_cari.data").joinpath(
        "ibug68_from_mesh468.json").read_text())["correspondence"]
    mesh = fake_mesh()
    expected = np.array([mesh[ids, :2].mean(axis=0) for ids in correspondence])
    np.testing.assert_allclose(layout.ibug68(mesh), expected, rtol=1e-5)


def test_corrected_mapping_commutes_with_similarity_transforms():
    layout = LandmarkLayout.load()
    mesh = fake_mesh(1)
    angle, scale, shift = 0.4, 1.7, np.array([-30.0, 55.0])
    rotation = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    moved = mesh.copy()
    moved[:, :2] = mesh[:, :2] @ rotation.T + shift
    assert abs(yaw_cue(moved[:, :2]) - yaw_cue(mesh[:, :2])) < 1e-9
    np.testing.assert_allclose(layout.ibug68(moved), layout.ibug68(mesh) @ rotation.T + shift, atol=1e-3)


def test_packaged_weights_are_affine():
    layout = LandmarkLayout.load()
    assert layout.weights.shape[0] == IBUG_POINT_COUNT
    np.testing.assert_allclose(layout.weights.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(layout.yaw_weights.sum(axis=1), 0.0, atol=1e-6)
