"""Pure mesh geometry: which triangles a warp turns over."""

import numpy as np

from stream_cari.model.geometry import turned_over


def test_a_warp_that_folds_a_triangle_over_is_told_from_one_that_stretches_or_turns_the_whole():
    # Two triangles side by side in the plane z = 0, both facing +z.
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    triangles = np.array([[0, 1, 2], [1, 3, 2]])
    stretched = vertices * [3.0, 0.5, 1.0] + [0.0, 0.0, 2.0]
    np.testing.assert_array_equal(turned_over(triangles, vertices, stretched), [False, False])
    folded = vertices.copy()
    folded[3] = [0.2, 0.2, 0.0]  # the far corner pulled back over the shared edge
    np.testing.assert_array_equal(turned_over(triangles, vertices, folded), [False, True])
    tilted = vertices.copy()
    tilted[3] = [1.0, 1.0, 0.5]  # tilted, not turned over
    np.testing.assert_array_equal(turned_over(triangles, vertices, tilted), [False, False])
    flattened = vertices.copy()
    flattened[3] = [0.5, 0.5, 0.0]  # squashed onto the edge: no side faces out any more
    np.testing.assert_array_equal(turned_over(triangles, vertices, flattened), [False, True])


def test_triangle_normals_are_twice_the_area_along_the_counter_clockwise_normal():
    from stream_cari.model.geometry import triangle_normals

    vertices = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 1.0]])
    normals = triangle_normals(vertices, np.array([[0, 1, 2], [0, 2, 1], [0, 1, 3]]))
    np.testing.assert_allclose(normals, [[0.0, 0.0, 6.0], [0.0, 0.0, -6.0], [0.0, -2.0, 0.0]])
