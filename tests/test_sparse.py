"""The sparse layout on the ICT model: S_a, contour candidates, sample faces, face region."""

import numpy as np
import pytest

from stream_cari.model.sparse import (LEFT_JAWLINE, ORGANS, RIGHT_JAWLINE, SLIDING_CONTOUR, SparseModel,
                                      face_region_vertices, points_in_polygon, sparse_vertex_ids)


@pytest.fixture(scope="module")
def face_model(face_model_available):
    from stream_cari.assets import load_face_model

    return load_face_model()


def test_sparse_ids_are_ibug_without_inner_lip_with_jawline_substitutes(face_model):
    ids = sparse_vertex_ids(face_model)
    assert ids.shape == (60,)
    np.testing.assert_array_equal(ids[17:], face_model.landmark_vertex_ids[17:60])
    np.testing.assert_array_equal(ids[:8], RIGHT_JAWLINE)
    np.testing.assert_array_equal(ids[9:17], LEFT_JAWLINE)
    assert ids[8] == face_model.landmark_vertex_ids[8]


def test_mean_sparse_face_is_the_gfm_at_the_sparse_vertices(face_model):
    model = SparseModel.from_face_model(face_model)
    np.testing.assert_array_equal(model.mean[:60], face_model.neutral[sparse_vertex_ids(face_model)])
    np.testing.assert_array_equal(model.mean[model.landmark_rows], face_model.neutral[face_model.landmark_vertex_ids])
    assert model.identity.shape == (100, model.vertex_ids.size, 3)


def test_each_contour_point_can_stay_on_its_vertex(face_model):
    model = SparseModel.from_face_model(face_model)
    assert len(model.candidate_rows) == len(SLIDING_CONTOUR)
    for point, rows in zip(SLIDING_CONTOUR, model.candidate_rows):
        assert point in rows
        assert np.all(np.sign(model.mean[rows, 0]) == np.sign(model.mean[point, 0]))


def test_sample_faces_centre_on_the_mean(face_model):
    model = SparseModel.from_face_model(face_model)
    samples = model.sample_faces(200, seed=1)
    assert samples.shape == (200, 60, 3)
    spread = samples.std(axis=0).mean()
    assert np.abs(samples.mean(axis=0) - model.mean[:60]).mean() < 0.3 * spread


def test_face_region_is_inside_the_outline(face_model):
    region = face_region_vertices(face_model)
    start, stop = face_model.part_ranges["face"]
    assert start <= region.min() and region.max() < stop
    assert 3000 < region.size < 9000
    nose_tip = face_model.landmark_vertex_ids[30]
    assert nose_tip in region


def test_points_in_polygon():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    inside = points_in_polygon(np.array([[0.5, 0.5], [1.5, 0.5], [-0.1, 0.2], [0.9, 0.99]]), square)
    np.testing.assert_array_equal(inside, [True, False, False, True])


def test_organs_cover_the_sixty_points():
    np.testing.assert_array_equal(np.sort(np.concatenate(list(ORGANS.values()))), np.arange(60))
