"""The dense caricature displacement: the TPS field, the mouth socket carried whole with the lips' opening."""

import numpy as np
import pytest

from stream_cari.warp.dense import CARRIED_PART, OPENING_LANDMARKS, DenseFaceBuilder


@pytest.fixture(scope="module")
def model(face_model_available):
    from stream_cari.assets import load_face_model

    return load_face_model()


@pytest.fixture(scope="module")
def builder(model):
    return DenseFaceBuilder(model)


def sparse_moves(seed=0):
    """A move of each of the 60 sparse points as an exaggeration gives (a few millimetres, smooth or not)."""
    return np.random.default_rng(seed).normal(0.0, 0.3, (60, 3))


def test_no_move_moves_nothing(builder):
    np.testing.assert_array_equal(builder.caricature_move(np.zeros((60, 3))), 0.0)


def test_the_mouth_socket_moves_whole_with_the_opening(model, builder):
    moves = sparse_moves()
    moved = builder.caricature_move(moves)
    start, stop = model.part_ranges[CARRIED_PART]
    centre = model.neutral[model.landmark_vertex_ids[OPENING_LANDMARKS]].mean(axis=0)
    at_centre = builder.tps.warp(centre[None], moves)[0]
    np.testing.assert_allclose(moved[start:stop], np.broadcast_to(at_centre, (stop - start, 3)), atol=1e-9)
    # Where it lies, deep behind the skin, the field would have moved the socket by other amounts.
    own_place = builder.tps.warp_points(moves)[start:stop]
    assert np.abs(own_place - at_centre).max() > 0.05


def test_everything_else_moves_by_the_tps_field(model, builder):
    """The skin and the eyeballs, which fill their lids too closely to move whole."""
    moves = sparse_moves(1)
    start, stop = model.part_ranges[CARRIED_PART]
    rest = np.r_[0:start, stop:model.vertex_count]
    np.testing.assert_allclose(builder.caricature_move(moves)[rest], builder.tps.warp_points(moves)[rest], atol=1e-9)


def test_a_builder_of_some_rows_moves_them_as_the_whole_one_does(model, builder):
    """The drawn rows of a frame get the same moves as the same vertices of the full mesh."""
    start, stop = model.part_ranges[CARRIED_PART]
    sparse_ids = builder.rows[builder.sparse_ids]
    rows = np.union1d(np.r_[np.arange(0, 4000, 7), np.arange(start, stop, 5)], sparse_ids)
    some = DenseFaceBuilder(model, rows=rows)
    moves = sparse_moves(2)
    np.testing.assert_allclose(some.caricature_move(moves), builder.caricature_move(moves)[rows], atol=1e-9)
