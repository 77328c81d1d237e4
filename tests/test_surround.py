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


def test_the_visible_outline_is_the_outline_seen_from_the_front_and_the_silhouette_where_a_turn_hides_it():
    from stream_cari.model.geometry import outer_border_points
    from stream_cari.warp.surround import EDGE_SECTORS, VisibleOutline

    points, triangles = _sphere_cap()
    outline = outer_border_points(triangles, points, 32)
    visible = VisibleOutline(triangles, points, outline, band_cm=4.0)
    # From the front the whole rim (80° from the pole) faces the camera: outline points alone, all round.
    frontal = visible.rows(points, np.eye(3))
    assert set(frontal) <= set(outline) and frontal.size >= 0.75 * outline.size
    # Turned by 25°, the far rim lies behind the sphere's edge: 115° from the view, facing away.
    rotation = _turned(25.0)
    rows = visible.rows(points, rotation)
    assert rows.size <= EDGE_SECTORS
    towards = (points / np.linalg.norm(points, axis=1, keepdims=True)) @ rotation[2]
    kept_outline = rows[np.isin(rows, outline)]
    # The mesh's normals at the rim stand a ring's spacing (5°) off the sphere's.
    assert (towards[kept_outline] > -np.sin(np.radians(6.0))).all(), "only outline points that face the camera"
    silhouette = rows[~np.isin(rows, outline)]
    # The sphere's edge seen from the camera: the normal across the view (to a ring's spacing) ...
    assert silhouette.size >= 4 and np.abs(towards[silhouette]).max() < np.sin(np.radians(6.0))
    # ... on the far side, where the outline was left out, from its top to its bottom.
    camera = points @ rotation.T
    far_side = np.sign(camera[outline[towards[outline] < 0.0], 0].mean())
    assert (np.sign(camera[silhouette, 0]) == far_side).all()
    assert np.ptp(camera[silhouette, 1]) > 0.5 * np.ptp(camera[outline, 1])
    # Every point taken is the edge seen from the camera: as far out as the cap reaches in its direction.
    centre = camera[outline, :2].mean(axis=0)
    offset, taken = camera[:, :2] - centre, camera[rows, :2] - centre
    angle = np.arctan2(offset[:, 1], offset[:, 0])
    for point in taken:
        around = np.abs(np.angle(np.exp(1j * (angle - np.arctan2(point[1], point[0]))))) < np.pi / 32
        assert np.hypot(*point) >= 0.95 * np.hypot(*offset[around].T).max()


def test_a_silhouette_inside_the_face_is_not_taken_for_its_edge():
    """A dimple (an eye socket's walls) inside a cap seen from the front: its walls' silhouette lies
    nearer the centre than the rim, and the rim alone is the edge."""
    from stream_cari.model.geometry import outer_border_points
    from stream_cari.warp.surround import VisibleOutline

    points, triangles = _sphere_cap(reach_deg=60.0, rings=24)
    radius = np.hypot(points[:, 0], points[:, 1])
    # An undercut pit 2 cm across at 4 cm off the pole, its floor wider than its mouth: its walls face
    # away from a camera looking on.
    pit = np.hypot(points[:, 0] - 4.0, points[:, 1]) < 1.0
    points = points.copy()
    points[pit, 2] -= 3.0
    points[pit, :2] = [4.0, 0.0] + 1.8 * (points[pit, :2] - [4.0, 0.0])
    corners = points[triangles]
    towards = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])[:, 2]
    assert (towards[pit[triangles].any(axis=1)] < 0.0).any(), "the pit has walls facing away"
    outline = outer_border_points(triangles, points, 32)
    rows = VisibleOutline(triangles, points, outline, band_cm=20.0).rows(points, np.eye(3))
    assert rows.size >= 24
    assert radius[rows].min() > 0.95 * radius[outline].min(), "no point of the pit's walls"


def test_a_face_turned_away_or_without_a_border_gives_no_edge():
    from stream_cari.warp.surround import VisibleOutline

    from stream_cari.model.geometry import outer_border_points

    points, triangles = _sphere_cap()
    outline = outer_border_points(triangles, points, 32)
    assert VisibleOutline(triangles, points, outline).rows(points, _turned(180.0)).size == 0
    # Without an outline only a silhouette can be the edge: the cap turned by 25° still has one.
    unbordered = VisibleOutline(triangles, points, np.zeros(0, np.int64))
    assert unbordered.rows(points, np.eye(3)).size == 0
    assert unbordered.rows(points, _turned(25.0)).size > 0
