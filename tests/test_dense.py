"""The dense caricature displacement: the TPS field, the mouth socket moved with the lips' opening."""

import numpy as np
import pytest

from stream_cari.warp.dense import (CARRIED_PART, OPENING_LANDMARKS, SOCKET_BLEND_CM, SOCKET_SHOWN_OVER_CM,
                                    SOCKET_SHOWN_UNDER_CM, DenseFaceBuilder, socket_heights)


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


def lips_line(model):
    return model.neutral[model.landmark_vertex_ids[OPENING_LANDMARKS]].astype(np.float64).mean(axis=0)


def test_socket_heights_hold_the_shown_band_at_the_line_and_give_back_the_rest():
    under, over = SOCKET_SHOWN_UNDER_CM, SOCKET_SHOWN_OVER_CM
    np.testing.assert_array_equal(socket_heights(np.array([-under, -0.3, 0.0, 0.2, over])), 0.0)
    far = np.array([-under - SOCKET_BLEND_CM, -9.0, over + SOCKET_BLEND_CM, 7.0])
    np.testing.assert_array_equal(socket_heights(far), far)
    fine = np.linspace(-12.0, 12.0, 24001)
    heights = socket_heights(fine)
    assert np.all(np.diff(heights) >= 0.0), "non-decreasing: the socket does not fold over itself"
    assert np.abs(np.diff(heights)).max() < 1e-2, "continuous"


def test_no_move_moves_nothing(builder):
    np.testing.assert_array_equal(builder.caricature_move(np.zeros((60, 3))), 0.0)


def test_the_socket_takes_the_field_at_the_lips_depth_and_where_shown_their_height(model, builder):
    moves = sparse_moves()
    moved = builder.caricature_move(moves)
    start, stop = model.part_ranges[CARRIED_PART]
    line = lips_line(model)
    socket = model.neutral[start:stop].astype(np.float64)
    expected_at = np.column_stack([socket[:, 0], line[1] + socket_heights(socket[:, 1] - line[1]),
                                   np.full(len(socket), line[2])])
    np.testing.assert_allclose(moved[start:stop], builder.tps.warp(expected_at, moves), atol=1e-9)
    shown = (socket[:, 1] > line[1] - SOCKET_SHOWN_UNDER_CM) & (socket[:, 1] < line[1] + SOCKET_SHOWN_OVER_CM)
    assert shown.sum() > 100 and (~shown).sum() > 100
    # Where it lies, deep behind the skin, the field would have moved the socket by other amounts.
    own_place = builder.tps.warp_points(moves)[start:stop]
    assert np.abs(own_place - moved[start:stop]).max() > 0.05


def test_a_mouth_opened_by_the_caricature_keeps_the_teeth_in_the_opening(model, builder):
    """The field rising from the upper lip to the chin (a short chin exaggerated): the part of the
    socket an open mouth shows moves as the lips' line does, not as the lower lip and chin do."""
    line = lips_line(model)
    anchors = builder.tps.anchors
    moves = np.zeros((60, 3))
    moves[:, 1] = np.clip((line[1] - anchors[:, 1]) * 0.5, 0.0, None)
    moved = builder.caricature_move(moves)
    start, stop = model.part_ranges[CARRIED_PART]
    socket = model.neutral[start:stop]
    shown = np.abs(socket[:, 1] - (line[1] - 1.0)) < 0.5
    at_line = builder.tps.warp(np.column_stack([socket[shown, 0], np.full(shown.sum(), line[1]),
                                                np.full(shown.sum(), line[2])]), moves)
    np.testing.assert_allclose(moved[start:stop][shown], at_line, atol=1e-9)
    assert np.abs(builder.tps.warp_points(moves)[start:stop][shown, 1] - at_line[:, 1]).max() > 0.1


def test_a_narrowed_mouth_takes_the_socket_sides_in_with_its_corners(model, builder):
    """The socket's sides follow the corners inwards, so they stay behind the cheeks."""
    moves = np.zeros((60, 3))
    corners = {48: 1.0, 54: -1.0}
    for row, inwards in corners.items():
        moves[row, 0] = inwards
    moved = builder.caricature_move(moves)
    start, stop = model.part_ranges[CARRIED_PART]
    socket = model.neutral[start:stop]
    line = lips_line(model)
    near_line = np.abs(socket[:, 1] - line[1]) < 1.0
    right, left = near_line & (socket[:, 0] < -2.0), near_line & (socket[:, 0] > 2.0)
    assert moved[start:stop][right, 0].mean() > 0.3 and moved[start:stop][left, 0].mean() < -0.3
    assert moved[start:stop][near_line & (np.abs(socket[:, 0]) < 0.3), 0].std() < 0.1


def test_everything_else_moves_by_the_tps_field(model, builder):
    """The skin and the eyeballs, which fill their lids too closely to move otherwise."""
    moves = sparse_moves(1)
    start, stop = model.part_ranges[CARRIED_PART]
    rest = np.r_[0:start, stop:model.vertex_count]
    np.testing.assert_allclose(builder.caricature_move(moves)[rest], builder.tps.warp_points(moves)[rest], atol=1e-9)


def test_a_builder_of_some_rows_moves_them_as_the_whole_one_does(model, builder):
    """The drawn rows of a frame get the same moves as the same vertices of the full mesh."""
    start, stop = model.part_ranges[CARRIED_PART]
    sparse_ids = builder.rows[builder.sparse_ids]
    moves = sparse_moves(2)
    for rows in (np.union1d(np.r_[np.arange(0, 4000, 7), np.arange(start, stop, 5)], sparse_ids),
                 np.union1d(np.arange(0, 4000, 7), sparse_ids)):
        some = DenseFaceBuilder(model, rows=rows)
        np.testing.assert_allclose(some.caricature_move(moves), builder.caricature_move(moves)[rows], atol=1e-9)


def test_a_shared_spline_must_reach_the_builders_rows(model, builder):
    sparse_ids = builder.rows[builder.sparse_ids]
    with pytest.raises(ValueError, match="tps must be a spline to the builder's"):
        DenseFaceBuilder(model, tps=builder.tps, rows=np.union1d(np.arange(0, 4000, 7), sparse_ids))
