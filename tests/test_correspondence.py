"""The face-mesh points as points of the ICT surface."""

import json

import numpy as np
import pytest

from stream_cari.model.correspondence import (MESH_POINT_COUNT, MeshCorrespondence, build_mesh_correspondence,
                                              closest_surface_points, similarity_transform)


def brute_force_closest(point, vertices, triangles, samples=60):
    """The nearest of a dense barycentric grid over every triangle: slow, obviously right."""
    grid = np.array([(i, j, samples - i - j) for i in range(samples + 1) for j in range(samples + 1 - i)]) / samples
    best = np.inf
    for triangle in triangles:
        located = grid @ vertices[triangle]
        best = min(best, float(np.linalg.norm(located - point, axis=1).min()))
    return best


def test_closest_surface_points_agree_with_brute_force_inside_on_edges_and_at_corners():
    rng = np.random.default_rng(0)
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5], [0.5, -1, 0.2]], float)
    triangles = np.array([[0, 1, 2], [1, 3, 2], [0, 4, 1]])
    points = np.concatenate([rng.uniform(-0.5, 1.5, (20, 3)), [[0.2, 0.2, 0.3], [2.0, 2.0, 0.0], [-1, -1, -1]]])
    triangle, barycentric, distance = closest_surface_points(points, vertices, triangles)
    assert np.all(barycentric >= -1e-12) and np.allclose(barycentric.sum(axis=1), 1.0)
    located = np.einsum("pk,pkd->pd", barycentric, vertices[triangles[triangle]])
    np.testing.assert_allclose(np.linalg.norm(located - points, axis=1), distance, atol=1e-12)
    for point, found in zip(points, distance):
        assert found <= brute_force_closest(point, vertices, triangles) + 1e-9


def test_similarity_transform_recovers_a_known_one():
    rng = np.random.default_rng(1)
    source = rng.normal(size=(30, 3))
    angle = 0.7
    rotation = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    target = 2.5 * source @ rotation.T + np.array([1.0, -2.0, 3.0])
    scale, found_rotation, translation = similarity_transform(source, target)
    assert scale == pytest.approx(2.5)
    np.testing.assert_allclose(found_rotation, rotation, atol=1e-12)
    np.testing.assert_allclose(translation, [1.0, -2.0, 3.0], atol=1e-12)


def test_bad_correspondence_arrays_are_named():
    good = MeshCorrespondence.load()
    with pytest.raises(ValueError, match="barycentric"):
        MeshCorrespondence(good.triangle_vertices, good.barycentric[:10], good.weights, good.distance_cm)
    with pytest.raises(ValueError, match="weights"):
        MeshCorrespondence(good.triangle_vertices, good.barycentric, -good.weights, good.distance_cm)
    with pytest.raises(ValueError, match="triangle_vertices"):
        MeshCorrespondence(-good.triangle_vertices, good.barycentric, good.weights, good.distance_cm)
    with pytest.raises(ValueError, match="at least 8"):
        MeshCorrespondence(good.triangle_vertices, good.barycentric, 0 * good.weights, good.distance_cm)
    huge = good.weights.copy()
    huge[np.flatnonzero(huge)[0]] = 1e6
    with pytest.raises(ValueError, match="factor"):
        MeshCorrespondence(good.triangle_vertices, good.barycentric, huge, good.distance_cm)
    data = good.to_json()
    data["barycentric"] = (2 * good.barycentric).tolist()
    with pytest.raises(ValueError, match="sum to 1"):
        MeshCorrespondence.from_json(data)


def test_a_correspondence_naming_vertices_the_model_lacks_is_refused(face_model_available):
    from dataclasses import replace

    from stream_cari.assets import load_face_model
    from stream_cari.model.sparse import SparseModel

    model = load_face_model()
    good = MeshCorrespondence.load()
    with pytest.raises(ValueError, match="names vertex"):
        SparseModel.from_face_model(model, replace(good, triangle_vertices=good.triangle_vertices + model.vertex_count))


def test_packaged_correspondence_lies_on_the_face_and_keeps_the_eyes_and_lips(face_model_available):
    from stream_cari.assets import load_face_model
    from stream_cari.model.layouts import MAP_RESOURCE

    model = load_face_model()
    mesh = MeshCorrespondence.load()
    assert mesh.triangle_vertices.max() < model.part_ranges["head_and_neck"][1]
    points = mesh.points(model.neutral)
    assert points.shape == (MESH_POINT_COUNT, 3)
    # Where the published map puts iBUG's inner points, the surface points are near ICT's own landmark
    # vertices (the jaw is a silhouette, not a surface point, and is left out).
    from importlib import resources
    ibug_map = json.loads(resources.files("stream_cari.data").joinpath(MAP_RESOURCE).read_text())["correspondence"]
    mapped = np.array([points[ids].mean(axis=0) for ids in ibug_map])
    inner_error = np.linalg.norm(mapped[17:] - model.neutral[model.landmark_vertex_ids[17:]], axis=1)
    assert np.median(inner_error) < 0.15 and inner_error.max() < 0.6
    lips = np.concatenate([ibug_map[k] for k in range(48, 68)])
    blink = model.expression_basis[model.expression_names.index("eyeBlink_L")]
    eyelid = np.flatnonzero(np.linalg.norm(mesh.points(blink), axis=1) > 0.3)
    assert eyelid.size >= 8 and np.all(mesh.weights[eyelid] > 0) and np.all(mesh.weights[lips] > 0)
    assert 0 < np.count_nonzero(mesh.weights) < MESH_POINT_COUNT


def test_building_from_the_shared_meshes_gives_the_packaged_geometry(face_model_available, shared):
    from stream_cari.assets import load_face_model
    from stream_cari.model.face_model import parse_obj_vertices
    from stream_cari.model.layouts import IBUG_INNER

    canonical_path = shared / "assets/mediapipe-face-geometry/canonical_face_model.obj"
    if not canonical_path.is_file():
        pytest.skip(f"{canonical_path} is absent")
    ibug_map = json.loads((shared / "assets/landmark-maps/mediapipe468_to_ibug68.json").read_text())
    built = build_mesh_correspondence(load_face_model(), parse_obj_vertices(canonical_path.read_text()),
                                      ibug_map["ibug68_to_mediapipe"], IBUG_INNER)
    packaged = MeshCorrespondence.load()
    np.testing.assert_array_equal(built.triangle_vertices, packaged.triangle_vertices)
    np.testing.assert_allclose(built.barycentric, packaged.barycentric, atol=1e-5)
