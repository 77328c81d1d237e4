"""Decimation for drawing: fewer triangles, same vertices, borders, labels and surface."""

import numpy as np
import pytest
import trimesh

from stream_cari.model.decimate import border_vertices, decimate, label_borders


def open_edges(triangles):
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() <= 2, "an edge is shared by more than two triangles"
    return {tuple(edge) for edge in unique[counts == 1]}


def normals(vertices, triangles):
    cross = np.cross(vertices[triangles[:, 1]] - vertices[triangles[:, 0]],
                     vertices[triangles[:, 2]] - vertices[triangles[:, 0]])
    return cross / np.linalg.norm(cross, axis=1, keepdims=True)


def grid(size=24):
    """A flat square of size × size cells, two triangles each, counter-clockwise seen from +z."""
    xs, ys = np.meshgrid(np.arange(size + 1.0), np.arange(size + 1.0))
    vertices = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    index = np.arange(vertices.shape[0]).reshape(size + 1, size + 1)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, 1:].ravel(), index[1:, :-1].ravel()
    return vertices, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


def test_a_flat_square_keeps_its_border_labels_area_and_orientation():
    vertices, triangles = grid()
    centroids = vertices[triangles].mean(axis=1)
    labels = (centroids[:, 0] > 9.0).astype(np.int64)  # a straight label border at x = 9
    locked = label_borders(triangles, labels, vertices.shape[0])
    source, kept = decimate(vertices, triangles, 200, locked, texture_coordinates=vertices[:, :2] / 24.0)

    assert 190 <= len(kept) <= 202 and len(kept) == len(source)
    assert np.all(np.diff(source) > 0)
    assert open_edges(kept) == open_edges(triangles), "the outline is kept edge for edge"
    used = np.unique(kept)
    assert np.all(np.isin(np.flatnonzero(locked | border_vertices(triangles, vertices.shape[0])), used))
    area = 0.5 * np.linalg.norm(np.cross(vertices[kept[:, 1]] - vertices[kept[:, 0]],
                                         vertices[kept[:, 2]] - vertices[kept[:, 0]]), axis=1)
    np.testing.assert_allclose(area.sum(), 24.0 ** 2)
    for label, expected in ((0, 9.0 * 24.0), (1, 15.0 * 24.0)):
        np.testing.assert_allclose(area[labels[source] == label].sum(), expected)
    assert np.all(normals(vertices, kept)[:, 2] > 0.999), "no triangle folds over"


def test_a_sphere_stays_round_and_closed():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    vertices, triangles = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    source, kept = decimate(vertices, triangles, len(triangles) // 3)

    assert len(kept) <= len(triangles) // 3 + 2
    assert open_edges(kept) == set(), "still closed"
    result = trimesh.Trimesh(vertices, kept, process=False)
    assert result.is_watertight and result.is_winding_consistent
    # Every point of the coarser surface stays near the sphere (triangle centres fall inside it by
    # the sagitta), and it faces the way its source triangle did.
    centres = vertices[kept].mean(axis=1)
    assert np.linalg.norm(centres, axis=1).min() > 9.5
    np.testing.assert_allclose(result.volume, sphere.volume, rtol=0.03)
    assert np.all(np.einsum("ij,ij->i", normals(vertices, kept), normals(vertices, triangles[source])) > 0.85)


def test_bad_arguments_name_themselves():
    vertices, triangles = grid(4)
    with pytest.raises(ValueError, match="target_count"):
        decimate(vertices, triangles, 0)
    with pytest.raises(ValueError, match="locked"):
        decimate(vertices, triangles, 10, locked=np.zeros(3, bool))
    with pytest.raises(ValueError, match="texture_coordinates"):
        decimate(vertices, triangles, 10, texture_coordinates=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="vertices"):
        decimate(vertices[:, :2], triangles, 10)


def test_the_drawn_face_keeps_overlay_outline_and_seams(face_model_available, tmp_path, monkeypatch):
    from stream_cari.assets import load_drawn_mesh, load_face_model
    from stream_cari.model.atlas import build_atlas
    from stream_cari.model.drawn_mesh import DRAWN_SHARE, HIDDEN_PARTS, HIDDEN_SHARE, full_mesh
    from stream_cari.model.geometry import overlay_region

    model = load_face_model()
    atlas = build_atlas(model)
    _, overlay = overlay_region(model, 1.5)
    monkeypatch.setenv("STREAM_CARI_CACHE", str(tmp_path))
    drawn = load_drawn_mesh(model, atlas, overlay)
    assert len(list(tmp_path.glob("drawn-mesh-*.npz"))) == 1
    again = load_drawn_mesh(model, atlas, overlay)
    np.testing.assert_array_equal(again.faces, drawn.faces)

    full = full_mesh(model, atlas)

    def hidden(mesh):
        first = mesh.vertex_ids[mesh.faces[:, 0]]
        return np.any([(first >= start) & (first < stop)
                       for start, stop in (model.part_ranges[part] for part in HIDDEN_PARTS)], axis=0)

    skin, skin_full = (~hidden(drawn)).sum(), (~hidden(full)).sum()
    assert abs(skin - DRAWN_SHARE * skin_full) < 0.01 * skin_full
    # At least their share (the eyeballs stop short of it where a triangle would turn more than 30°),
    # and well under the skin's.
    assert HIDDEN_SHARE * hidden(full).sum() <= hidden(drawn).sum() <= DRAWN_SHARE / 2 * hidden(full).sum()
    assert np.unique(drawn.faces).size == drawn.vertex_ids.size, "every drawn vertex is used"

    def corners(mesh, faces):
        # A seam-split vertex is its (model vertex, texture coordinate) pair.
        return (mesh.vertex_ids * 1_000_000 + mesh.uv_ids)[faces]

    # Seams and borders (open edges of the seam-split mesh) and overlay mode's outline stay exact.
    assert open_edges(corners(drawn, drawn.faces)) == open_edges(corners(full, full.faces))
    assert (open_edges(corners(drawn, drawn.faces[overlay[drawn.source]]))
            == open_edges(corners(full, full.faces[overlay])))
