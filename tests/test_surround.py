"""The surround's liquify warp: a 2D thin-plate spline that ends at the grid's border (pure numpy)."""

import numpy as np
import pytest

from stream_cari.warp.surround import (GRID_CELLS, grid_border, grid_points, grid_triangles, surround_box,
                                       surround_positions, thin_plate_2d)


def test_an_affine_field_is_reproduced_exactly():
    anchors = np.random.default_rng(0).uniform(0, 100, (30, 2))
    affine = np.array([[1.2, -0.3], [0.4, 0.9]])
    values = anchors @ affine.T + [3.0, -2.0]
    points = np.random.default_rng(1).uniform(0, 100, (50, 2))
    np.testing.assert_allclose(thin_plate_2d(anchors, values, points, smoothing=0.0), points @ affine.T + [3.0, -2.0],
                               atol=1e-8)


def test_the_spline_passes_through_its_anchors():
    anchors = np.random.default_rng(2).uniform(0, 50, (20, 2))
    values = np.random.default_rng(3).normal(0, 4, (20, 2))
    np.testing.assert_allclose(thin_plate_2d(anchors, values, anchors, smoothing=0.0), values, atol=1e-6)


def test_the_grid_covers_its_box_once():
    box = (10, 20, 58, 92)
    points, triangles = grid_points(box), grid_triangles()
    assert points.shape == ((GRID_CELLS + 1) ** 2, 2) and triangles.shape == (2 * GRID_CELLS ** 2, 3)
    corners = points[triangles]
    first, second = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area = 0.5 * np.abs(first[:, 0] * second[:, 1] - first[:, 1] * second[:, 0]).sum()
    assert area == pytest.approx(48 * 72)
    border = points[grid_border()]
    assert np.isin(border[:, 0], (10, 58)).sum() + np.isin(border[:, 1], (20, 92)).sum() >= 4 * GRID_CELLS


def test_the_surround_moves_with_the_face_and_ends_at_its_border():
    box = surround_box((100, 100, 200, 220), (400, 400))
    assert box == (50, 40, 250, 280)
    angles = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    outline = np.column_stack([150 + 50 * np.cos(angles), 160 + 60 * np.sin(angles)])
    # The face made wider: its outline moves out sideways by up to 6 px.
    displacement = np.column_stack([6 * np.cos(angles), np.zeros_like(angles)])
    moved = surround_positions(box, outline, displacement)
    still = grid_points(box)
    border = grid_border()
    np.testing.assert_array_equal(moved[border], still[border])
    shift = np.linalg.norm(moved - still, axis=1).reshape(GRID_CELLS + 1, GRID_CELLS + 1)
    assert shift.max() == pytest.approx(6, abs=1.5)
    # Smooth and without folds: the move changes by under half a pixel a pixel, and the grid keeps its order.
    cell = np.array([(box[2] - box[0]) / GRID_CELLS, (box[3] - box[1]) / GRID_CELLS])
    assert np.abs(np.diff(shift, axis=1)).max() < 0.5 * cell[0] and np.abs(np.diff(shift, axis=0)).max() < 0.5 * cell[1]
    grid = moved.reshape(GRID_CELLS + 1, GRID_CELLS + 1, 2)
    assert (np.diff(grid[..., 0], axis=1) > 0).all() and (np.diff(grid[..., 1], axis=0) > 0).all()
    assert surround_positions(box, outline, displacement * 0) is None, "nothing moves: the frame as it is"
    assert surround_positions((5, 5, 5, 9), outline, displacement) is None, "an empty box"


def test_a_move_that_would_fold_the_grid_is_shortened_until_it_does_not():
    from stream_cari.warp.surround import _signed_areas

    box = (0, 0, 120, 120)
    anchors = np.array([[40.0, 60.0], [80.0, 60.0]])
    # The two sides of the face pulled across each other: the spline alone folds the cells between.
    moved = surround_positions(box, anchors, np.array([[60.0, 0.0], [-60.0, 0.0]]))
    assert (_signed_areas(moved, grid_triangles()) > 0).all()
    assert np.abs(moved - grid_points(box)).max() > 1.0, "still moved, as far as it can without folding"


def _sphere_cap(radius: float = 10.0, reach_deg: float = 80.0, rings: int = 16, spokes: int = 48):
    """A cap of a sphere about +z (the camera's axis from the front), out to ``reach_deg`` from its pole;
    vertices (n, 3) cm and triangles counter-clockwise seen from outside."""
    from scipy.spatial import Delaunay

    polar = np.radians(np.linspace(0.0, reach_deg, rings + 1)[1:])
    around = np.linspace(0.0, 2.0 * np.pi, spokes, endpoint=False)
    polar, around = (grid.ravel() for grid in np.meshgrid(polar, around))
    points = np.vstack([[0.0, 0.0, radius], radius * np.column_stack(
        [np.sin(polar) * np.cos(around), np.sin(polar) * np.sin(around), np.cos(polar)])])
    # Triangulated on the polar angle's own disc, so that rings keep their spacing to the rim.
    angle = np.arccos(points[:, 2] / radius)
    flat = np.column_stack([angle * np.cos(np.arctan2(points[:, 1], points[:, 0])),
                            angle * np.sin(np.arctan2(points[:, 1], points[:, 0]))])
    triangles = Delaunay(flat).simplices
    corners = points[triangles]
    outward = np.einsum("ij,ij->i", np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]),
                        corners.mean(axis=1))
    triangles[outward < 0] = triangles[outward < 0][:, ::-1]
    return points, triangles


def _turned(degrees: float) -> np.ndarray:
    """Model to camera for a head turned about its vertical axis."""
    angle = np.radians(degrees)
    return np.array([[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]])


def _edge(visible, points, rotation):
    """The edge's points in camera coordinates, (n, 3), and how much each is its outline point's own."""
    rows, weights = visible.points(points, rotation)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    assert (weights >= 0.0).all()
    own = weights[np.arange(len(weights)), np.searchsorted(rows, visible.outline_rows)]
    return weights @ (points @ rotation.T)[rows], own


def test_the_visible_outline_is_the_outline_seen_from_the_front_and_the_silhouette_where_a_turn_hides_it():
    from stream_cari.model.geometry import outer_border_points
    from stream_cari.warp.surround import VisibleOutline

    points, triangles = _sphere_cap()
    outline = outer_border_points(triangles, points, 32)
    visible = VisibleOutline(triangles, points, outline)
    # From the front the whole rim (80° from the pole) faces the camera: the outline as it is.
    edge, own = _edge(visible, points, np.eye(3))
    np.testing.assert_allclose(own, 1.0)
    np.testing.assert_allclose(edge, points[outline])
    # Turned by 40°, the far rim lies behind the sphere's edge, 120° from the view, facing away.
    rotation = _turned(40.0)
    edge, own = _edge(visible, points, rotation)
    towards = (points / np.linalg.norm(points, axis=1, keepdims=True)) @ rotation[2]
    camera = points @ rotation.T
    # The outline's points that face the camera stay; those that clearly face away are replaced by the
    # sphere's edge as the camera sees it (the circle of its radius about its centre), near them.
    facing, away = towards[outline] > 0.0, towards[outline] < -0.35
    np.testing.assert_allclose(own[facing], 1.0)
    assert away.sum() >= 4 and (own[away] < 0.15).all()
    np.testing.assert_allclose(np.hypot(edge[away, 0], edge[away, 1]), 10.0, rtol=0.03)
    assert (np.linalg.norm(edge[away, :2] - camera[outline[away], :2], axis=1) < 4.0).all()
    far_side = np.sign(camera[outline[away], 0].mean())
    assert (np.sign(edge[away, 0]) == far_side).all()


def test_the_visible_outline_slides_along_the_silhouette_as_the_head_turns():
    """Turned by a quarter degree at a time, the edge moves about as far as the sphere's points do (4 mm
    at 10 cm), not by a vertex's spacing (9 mm): the frame round the face does not step."""
    from stream_cari.model.geometry import outer_border_points
    from stream_cari.warp.surround import VisibleOutline

    points, triangles = _sphere_cap()
    outline = outer_border_points(triangles, points, 32)
    visible = VisibleOutline(triangles, points, outline)
    edges = [_edge(visible, points, _turned(angle))[0] for angle in np.arange(22.0, 28.0, 0.25)]
    steps = [np.linalg.norm(after - before, axis=1).max() for before, after in zip(edges, edges[1:])]
    assert max(steps) < 0.15


def test_an_inner_silhouette_is_not_taken_for_the_edge():
    """An undercut pit on the far side of a turned cap: its walls face away too, but they lie farther
    from the hidden rim and nearer the centre than the cap's own edge, and that is the edge."""
    from stream_cari.model.geometry import outer_border_points
    from stream_cari.warp.surround import VisibleOutline

    points, triangles = _sphere_cap(reach_deg=80.0, rings=24)
    rotation = _turned(40.0)
    far_side = np.sign((points @ rotation.T)[:, 0][np.argmin(points @ rotation[2])])
    centre = np.array([4.0 * far_side, 0.0])
    pit = np.hypot(points[:, 0] - centre[0], points[:, 1] - centre[1]) < 1.0
    points = points.copy()
    points[pit, 2] -= 3.0
    points[pit, :2] = centre + 1.8 * (points[pit, :2] - centre)
    outline = outer_border_points(triangles, points, 32)
    visible = VisibleOutline(triangles, points, outline, band_cm=20.0)
    towards = (points / np.linalg.norm(points, axis=1, keepdims=True)) @ rotation[2]
    away = towards[outline] < -0.35
    edge, own = _edge(visible, points, rotation)
    rows, weights = visible.points(points, rotation)
    assert away.sum() >= 4
    assert weights[away][:, pit[rows]].sum(axis=1).max() < 0.01, "next to nothing of the pit's walls"
    # (A tenth of each is still its own hidden outline point, inside the edge.)
    np.testing.assert_allclose(np.hypot(edge[away, 0], edge[away, 1]), 10.0, rtol=0.05)


def test_a_face_turned_away_keeps_its_outline_and_one_without_a_border_has_no_edge():
    from stream_cari.model.geometry import outer_border_points
    from stream_cari.warp.surround import VisibleOutline

    points, triangles = _sphere_cap()
    outline = outer_border_points(triangles, points, 32)
    # Turned away, no silhouette faces the camera: the outline stays as it is.
    edge, own = _edge(VisibleOutline(triangles, points, outline), points, _turned(180.0))
    assert (own > 0.95).all()
    rows, weights = VisibleOutline(triangles, points, np.zeros(0, np.int64)).points(points, _turned(25.0))
    assert weights.shape == (0, rows.size)
