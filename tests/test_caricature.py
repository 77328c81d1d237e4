"""Exaggeration of the sparse face (eq. 13–16) on hand-made point sets."""

import math
from dataclasses import replace

import numpy as np
import pytest

from stream_cari.model.sparse import ORGANS
from stream_cari.errors import PackageDataError
from stream_cari.model.population import PopulationNorm
from stream_cari.warp import caricature
from stream_cari.warp.caricature import (DETAIL_GAIN, KEPT_GAP, MAX_MOVE_CM, STRENGTH_GAIN, CaricatureParams,
                                         caricature_sparse, departure_faces, exaggerate_difference, gap_held,
                                         held_move, neighbour_pairs)


def faces(seed=0):
    rng = np.random.default_rng(seed)
    mean = rng.normal(0.0, 5.0, (60, 3))
    return mean, mean + rng.normal(0.0, 0.4, (60, 3))


@pytest.mark.parametrize("style", ["global", "local", "balanced"])
def test_strength_zero_reproduces_the_fitted_face(style):
    mean, person = faces()
    np.testing.assert_allclose(caricature_sparse(mean, person, CaricatureParams.from_style(style, strength=0.0)),
                               person, atol=1e-12)


def test_global_rule_pushes_only_large_differences():
    mean = np.zeros((4, 3))
    person = np.array([[1.0, 0.0, 0.0], [0.1, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    strengths = np.full(4, 1.0)
    symmetric = exaggerate_difference(mean, person, strengths, "symmetric")
    # Threshold per axis: 20 % of the largest |difference| (x: 0.2, y: 0.1); b = 1 + strength = 2.
    np.testing.assert_allclose(symmetric, [[2, 0, 0], [0.1, 0, 0], [-2, 0, 0], [0, 1.0, 0]])
    positive = exaggerate_difference(mean, person, strengths, "positive")
    np.testing.assert_allclose(positive, [[2, 0, 0], [0.1, 0, 0], [-1, 0, 0], [0, 1.0, 0]])
    # Brennan's rule: every difference, however small, pushed by the same factor.
    every = exaggerate_difference(mean, person, strengths, "none")
    np.testing.assert_allclose(every, 2.0 * person)


def test_without_a_threshold_the_global_step_is_the_difference_scaled_then_held():
    mean, person = faces(4)
    params = CaricatureParams.from_style("global", strength=0.7, threshold="none")
    assert params == CaricatureParams.from_style("global", strength=0.7), "Brennan's rule is the default"
    scaled = STRENGTH_GAIN * 0.7 * (person - mean)
    # The random points' neighbours run into each other: the gaps' hold has tests of its own.
    params = replace(params, kept_gap=0.0)
    np.testing.assert_allclose(caricature_sparse(mean, person, params) - person,
                               held_move(scaled, MAX_MOVE_CM), atol=1e-12)
    unheld = replace(params, max_move_cm=math.inf)
    np.testing.assert_allclose(caricature_sparse(mean, person, unheld) - person, scaled, atol=1e-12)


def test_a_held_move_keeps_its_direction_grows_with_the_move_and_stays_under_the_limit():
    direction = np.array([0.6, -0.8, 0.0])
    lengths = np.array([0.0, 0.1, 1.25, 2.5, 5.0, 10.0, 100.0])
    held = held_move(lengths[:, None] * direction, 2.5)
    held_lengths = np.linalg.norm(held, axis=1)
    np.testing.assert_allclose(held[1:] / held_lengths[1:, None], np.tile(direction, (6, 1)), atol=1e-12)
    assert held_lengths[0] == 0.0 and np.all(np.diff(held_lengths) > 0) and held_lengths.max() < 2.5
    assert held_lengths[2] > 0.984 * 1.25, "98.5 % of the move at half the limit"
    assert held_lengths[-1] > 0.999 * 2.5
    np.testing.assert_array_equal(held_move(lengths[:, None] * direction, math.inf), lengths[:, None] * direction)
    with np.errstate(over="raise", divide="raise", invalid="raise"):  # no power overflows, however long the move
        np.testing.assert_allclose(np.linalg.norm(held_move(np.array([[1e150, 0.0, 0.0]]), 2.5)), 2.5)
        np.testing.assert_allclose(held_move(np.array([[1.0, 0.0, 0.0]]), 1e-300), [[1e-300, 0.0, 0.0]])


def test_a_stronger_caricature_moves_every_point_further_though_held():
    mean, person = faces(5)
    moves = [np.linalg.norm(caricature_sparse(mean, person, CaricatureParams(strength=s, kept_gap=0.0)) - person,
                            axis=1)
             for s in (0.5, 1.0, 2.0, 4.0)]
    assert all(np.all(later > earlier) for earlier, later in zip(moves, moves[1:]))
    assert max(move.max() for move in moves) < MAX_MOVE_CM


def test_local_shape_ignores_where_an_organ_sits():
    mean, _ = faces(1)
    person = mean.copy()
    person[ORGANS["nose"]] += [0.8, -0.5, 0.3]  # the nose moved, its shape unchanged
    local = caricature_sparse(mean, person, CaricatureParams.from_style("local", strength=2.0))
    np.testing.assert_allclose(local, person, atol=1e-12)
    global_ = caricature_sparse(mean, person, CaricatureParams.from_style("global", strength=2.0))
    assert np.abs(global_[ORGANS["nose"]] - person[ORGANS["nose"]]).max() > 0.5


def test_blend_is_linear_in_the_local_weight():
    mean, person = faces(2)
    unheld = CaricatureParams(strength=1.5, max_move_cm=math.inf, kept_gap=0.0)
    g = caricature_sparse(mean, person, replace(unheld, local_weight=0.0))
    l = caricature_sparse(mean, person, replace(unheld, local_weight=1.0))
    b = caricature_sparse(mean, person, replace(unheld, local_weight=0.3))
    np.testing.assert_allclose(b, 0.7 * g + 0.3 * l, atol=1e-12)
    held = caricature_sparse(mean, person, CaricatureParams(strength=1.5, local_weight=0.3, kept_gap=0.0))
    np.testing.assert_allclose(held, person + held_move(b - person, MAX_MOVE_CM), atol=1e-12)


def test_organ_weight_zero_freezes_that_organ():
    mean, person = faces(3)
    weights = CaricatureParams().organ_weights | {"mouth": 0.0}
    result = caricature_sparse(mean, person, CaricatureParams(strength=2.0, organ_weights=weights))
    np.testing.assert_allclose(result[ORGANS["mouth"]], person[ORGANS["mouth"]], atol=1e-12)
    assert np.abs(result[ORGANS["nose"]] - person[ORGANS["nose"]]).max() > 0.1


@pytest.mark.parametrize("kwargs, name", [({"strength": -1.0}, "strength"), ({"local_weight": 1.5}, "local_weight"),
                                          ({"threshold": "both"}, "threshold"), ({"norm": "mine"}, "norm"),
                                          ({"organ_weights": {"ear": 1.0}}, "organ_weights"),
                                          ({"max_move_cm": 0.0}, "max_move_cm"),
                                          ({"max_move_cm": math.nan}, "max_move_cm"),
                                          ({"kept_gap": 1.5}, "kept_gap"), ({"kept_gap": -0.1}, "kept_gap"),
                                          ({"kept_gap": math.nan}, "kept_gap")])
def test_bad_parameters_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CaricatureParams(**kwargs)


def test_bad_style_and_shape_are_named():
    with pytest.raises(ValueError, match="style"):
        CaricatureParams.from_style("cubist")
    with pytest.raises(ValueError, match="person"):
        caricature_sparse(np.zeros((60, 3)), np.zeros((68, 3)), CaricatureParams())


def test_strength_one_moves_a_face_by_the_gain_times_its_difference():
    assert STRENGTH_GAIN == 3.5, "b = 1 + 3.5 × strength: the README's and the CLI's scale"
    mean = np.zeros((60, 3))
    person = np.full((60, 3), 0.2)  # every coordinate past the threshold; moves of 1.2 cm, under half the limit
    unheld = CaricatureParams.from_style("global", strength=1.0, threshold="symmetric", max_move_cm=math.inf)
    result = caricature_sparse(mean, person, unheld)
    np.testing.assert_allclose(result, (1.0 + STRENGTH_GAIN) * person)
    doubled = caricature_sparse(mean, person, replace(unheld, strength=2.0))
    np.testing.assert_allclose(doubled - person, 2.0 * (result - person))
    held = caricature_sparse(mean, person, replace(unheld, max_move_cm=MAX_MOVE_CM))
    np.testing.assert_allclose(held, result, rtol=0.015)


def grid_face(seed=0):
    """60 points on a 6 × 10 grid of 1 cm, jittered by 1 mm and given depths: neighbours that are known."""
    rng = np.random.default_rng(seed)
    row, column = np.divmod(np.arange(60), 10)
    return np.column_stack([column, row, rng.normal(0.0, 1.0, 60)]) + rng.normal(0.0, 0.1, (60, 3)) * [1, 1, 0]


def closings(person, move, pairs):
    """How much nearer ``move`` brings each pair, along their frontal separation, and their gaps."""
    separation = person[pairs[:, 1], :2] - person[pairs[:, 0], :2]
    gap = np.linalg.norm(separation, axis=1)
    return -((move[pairs[:, 1], :2] - move[pairs[:, 0], :2]) * separation).sum(axis=1) / gap, gap


def test_neighbours_are_the_frontal_triangulation_s_edges():
    face = grid_face()
    pairs = neighbour_pairs(face)
    lengths = np.linalg.norm(face[pairs[:, 0], :2] - face[pairs[:, 1], :2], axis=1)
    found = {tuple(pair) for pair in pairs.tolist()}
    grid_neighbours = {(i, i + 1) for i in range(60) if i % 10 != 9} | {(i, i + 10) for i in range(50)}
    assert grid_neighbours <= found, "every point's neighbours along the grid"
    row, column = np.divmod(pairs, 10)
    inside = np.all((row > 0) & (row < 5) & (column > 0) & (column < 9), axis=1)
    assert lengths[inside].max() < 1.7, "off the grid's border (where the hull adds slivers), the nearest only"
    assert np.all(pairs[:, 0] < pairs[:, 1]) and len(found) == len(pairs)
    deeper = face + [0.0, 0.0, 5.0]
    np.testing.assert_array_equal(neighbour_pairs(deeper), pairs)  # the frontal view alone
    assert neighbour_pairs(np.zeros((60, 3))).shape == (0, 2), "points on one spot have no neighbours"


@pytest.mark.parametrize("kept", [0.25, KEPT_GAP, 1.0])
def test_every_pair_keeps_its_share_of_the_gap_and_each_move_only_shortens(kept):
    person = grid_face(1)
    pairs = neighbour_pairs(person)
    rng = np.random.default_rng(2)
    for _ in range(50):
        move = rng.normal(0.0, rng.uniform(0.2, 3.0), (60, 3))
        held = gap_held(person, move, pairs, kept)
        closing, gap = closings(person, held, pairs)
        assert np.all(closing <= (1.0 - kept) * gap + 1e-9)
        share = (held * move).sum(axis=1) / (move * move).sum(axis=1)
        np.testing.assert_allclose(held, share[:, None] * move, atol=1e-12)  # along its own move
        assert np.all((share >= 0.0) & (share <= 1.0))


@pytest.mark.parametrize("rounds", [0, 1])
def test_the_last_share_keeps_every_gap_however_few_the_rounds(monkeypatch, rounds):
    person = grid_face(6)
    pairs = neighbour_pairs(person)
    monkeypatch.setattr(caricature, "GAP_ROUNDS", rounds)
    rng = np.random.default_rng(7)
    for _ in range(20):
        move = rng.normal(0.0, 2.0, (60, 3))
        closing, gap = closings(person, gap_held(person, move, pairs, KEPT_GAP), pairs)
        assert np.all(closing <= (1.0 - KEPT_GAP) * gap + 1e-9)


def test_the_rounds_settle_the_pairs_before_the_last_share_is_needed(monkeypatch):
    person = grid_face(11)
    pairs = neighbour_pairs(person)
    rng = np.random.default_rng(12)
    moves = [rng.normal(0.0, 0.4, (60, 3)) for _ in range(20)]
    held = [gap_held(person, move, pairs, KEPT_GAP) for move in moves]
    monkeypatch.setattr(caricature, "GAP_ROUNDS", 1000)
    for move, once in zip(moves, held):
        np.testing.assert_allclose(once, gap_held(person, move, pairs, KEPT_GAP), atol=1e-9)


def test_a_point_that_barely_closes_a_gap_keeps_its_move_and_the_moves_change_smoothly():
    person = grid_face(8)
    pairs = neighbour_pairs(person)
    along = (person[33] - person[23])[:2] / np.linalg.norm((person[33] - person[23])[:2])
    across = np.array([-along[1], along[0]])
    held = {}
    for towards in (1e-6, -1e-6):
        move = np.zeros((60, 3))
        move[33, :2] = -1.4 * np.linalg.norm((person[33] - person[23])[:2]) * along  # down onto 23
        move[23, :2] = 0.3 * across + towards * along  # 23 goes sideways, a hair towards 33 or away
        held[towards] = gap_held(person, move, pairs, KEPT_GAP)
    np.testing.assert_allclose(held[1e-6], held[-1e-6], atol=1e-5)
    np.testing.assert_allclose(held[1e-6][23, :2] @ across, 0.3, atol=1e-5)  # its sideways move stays whole


def test_of_a_pair_only_the_point_moving_towards_the_other_gives_back():
    person = grid_face(9)
    pairs = neighbour_pairs(person)
    along = (person[33] - person[23])[:2] / np.linalg.norm((person[33] - person[23])[:2])
    move = np.zeros((60, 3))
    move[33, :2] = -1.2 * np.linalg.norm((person[33] - person[23])[:2]) * along  # down onto 23
    move[23, :2] = -0.1 * along  # 23 moves away from it, a little
    held = gap_held(person, move, pairs, KEPT_GAP)
    np.testing.assert_array_equal(held[23], move[23])
    assert np.linalg.norm(held[33]) < np.linalg.norm(move[33])


def test_moves_that_close_no_gap_past_the_limit_are_left_as_they_are():
    person = grid_face(3)
    pairs = neighbour_pairs(person)
    grown = (0.4 * (person - person.mean(axis=0)) + [1.0, -2.0, 0.5])  # the face moved and made larger
    np.testing.assert_array_equal(gap_held(person, grown, pairs, KEPT_GAP), grown)
    shrunk = -0.45 * (person - person.mean(axis=0))  # every gap closed by 45 %: under half of it
    np.testing.assert_array_equal(gap_held(person, shrunk, pairs, KEPT_GAP), shrunk)


def test_a_point_pressed_into_its_neighbour_stops_at_the_kept_gap_and_no_other_moves():
    person = grid_face(4)
    pairs = neighbour_pairs(person)
    move = np.zeros((60, 3))
    move[23] = 1.5 * (person[33] - person[23]) * [1, 1, 0] + [0.0, 0.0, 0.4]  # past its neighbour above
    held = gap_held(person, move, pairs, 0.5)
    gap = np.linalg.norm((person[33] - person[23])[:2])
    remaining = np.dot((person[33] + held[33] - person[23] - held[23])[:2], (person[33] - person[23])[:2]) / gap
    assert remaining >= 0.5 * gap - 1e-9
    share = np.dot(held[23], move[23]) / np.dot(move[23], move[23])
    np.testing.assert_allclose(held[23], share * move[23], atol=1e-12)
    assert 0.0 < share <= 1.0 / 3.0 + 1e-9, "at most half the gap closed of the 1.5 the move would close"
    np.testing.assert_array_equal(np.delete(held, 23, axis=0), 0.0)
    met = gap_held(person, move, pairs, 0.0)  # neighbours may meet, not pass
    np.testing.assert_allclose(np.dot((person[33] + met[33] - person[23] - met[23])[:2],
                                      (person[33] - person[23])[:2]) / gap, 0.0, atol=1e-12)


def test_the_neutral_face_s_gaps_are_kept_and_in_the_drawn_face_neighbours_at_most_meet():
    neutral = grid_face(10)
    pairs = neighbour_pairs(neutral)
    along = (neutral[33] - neutral[23])[:2] / np.linalg.norm((neutral[33] - neutral[23])[:2])
    gap = np.linalg.norm((neutral[33] - neutral[23])[:2])
    move = np.zeros((60, 3))
    move[33, :2] = -0.8 * gap * along  # down onto 23 by 80 % of the neutral gap
    opened = neutral.copy()
    opened[33, :2] += 0.5 * gap * along  # an expression opens the gap by half
    pressed = neutral.copy()
    pressed[33, :2] -= 0.7 * gap * along  # or presses it to 30 % of it
    for drawn, left in ((opened, 1.5 - 0.5), (pressed, 0.0)):
        held = gap_held(drawn, move, pairs, 0.5, reference=neutral)
        remaining = np.dot((drawn[33] + held[33] - drawn[23] - held[23])[:2], along)
        np.testing.assert_allclose(remaining, left * gap, atol=1e-9)


def test_the_caricature_keeps_the_gaps_and_without_the_hold_closes_them():
    person = grid_face(5)
    mean = person.copy()
    mean[[23, 24]] -= [0.0, 0.1, 0.0]  # the norm's two points sit lower: exaggerated, they rise
    mean[[33, 34]] += [0.0, 0.1, 0.0]  # and the two above them come down onto them
    params = CaricatureParams.from_style("global", strength=4.0)
    pairs = neighbour_pairs(mean)
    held = caricature_sparse(mean, person, params) - person
    unheld = caricature_sparse(mean, person, replace(params, kept_gap=0.0)) - person
    closing, gap = closings(person, unheld, pairs)
    assert closing.max() > 0.9 * gap[np.argmax(closing)], "unheld, the points nearly meet"
    closing, gap = closings(person, held, pairs)
    assert np.all(closing <= (1.0 - KEPT_GAP) * gap + 1e-9)
    np.testing.assert_allclose(np.delete(held, [23, 24, 33, 34], axis=0),
                               np.delete(unheld, [23, 24, 33, 34], axis=0), atol=1e-12)


def test_the_packaged_population_norm_is_a_mean_of_real_people():
    norm = PopulationNorm.load()
    assert norm.identity.shape == (100,) and np.isfinite(norm.identity).all()
    assert norm.people >= 20
    # A mean of many fitted people sits well inside the prior (a single face drawn from it has norm ≈ 10).
    assert 1.0 < np.linalg.norm(norm.identity) < 10.0
    # The landmarks' convention against ICT's surface, shared by all: millimetres, not centimetres.
    assert norm.detail.shape == (60, 3) and 0.02 < np.sqrt((norm.detail ** 2).sum(axis=1).mean()) < 0.5
    # Its drift with the yaw: fractions of a millimetre a degree, measured (not zero).
    assert norm.drift.per_yaw_deg.shape == (60, 3) and 0.0 < np.abs(norm.drift.per_yaw_deg).max() < 0.05


@pytest.mark.parametrize("text, words", [
    ("{", "not JSON"), ("[]", "JSON object"),
    ('{"people": 5, "identity": [0.0]}', "list of 100 numbers"),
    ('{"people": 5, "identity": ["0"' + ', 0.0' * 99 + ']}', "list of 100 numbers"),
    ('{"people": 5, "identity": [NaN' + ', 0.0' * 99 + ']}', "finite numbers"),
    ('{"people": 5, "identity": [1e300' + ', 0.0' * 99 + ']}', "within"),
    ('{"people": 1, "identity": [0.0' + ', 0.0' * 99 + ']}', "at least 2"),
    ('{"people": 2.9, "identity": [0.0' + ', 0.0' * 99 + ']}', "integer"),
    ('{"people": 5, "identity": [0.0' + ', 0.0' * 99 + ']}', "detail_cm must be 60 rows of 3 numbers"),
    ('{"people": 5, "identity": [0.0' + ', 0.0' * 99 + '], "detail_cm": [[0, 0]]}', "detail_cm must be 60 rows"),
    ('{"people": 5, "identity": [0.0' + ', 0.0' * 99 + '], "detail_cm": [[0, 0, 0]' + ', [0, 0, 9]' * 59 + ']}',
     "within"),
    ('{"people": 5, "identity": [0.0' + ', 0.0' * 99 + '], "detail_cm": [[0, 0, NaN]' + ', [0, 0, 0]' * 59 + ']}',
     "finite"),
    ('{"people": 5, "identity": [0.0' + ', 0.0' * 99 + '], "detail_cm": [[0, 0, 0]' + ', [0, 0, 0]' * 59 + ']}',
     "detail_per_yaw_deg_cm must be 60 rows"),
    ('{"people": 5, "identity": [0.0' + ', 0.0' * 99 + '], "detail_cm": [[0, 0, 0]' + ', [0, 0, 0]' * 59
     + '], "detail_per_yaw_deg_cm": [[0, 0, 0.5]' + ', [0, 0, 0]' * 59 + ']}',
     "detail_per_yaw_deg_cm must be finite numbers within")])
def test_a_damaged_population_norm_is_refused_with_a_reason(text, words):
    with pytest.raises(PackageDataError, match=f"population_identity.json: .*{words}"):
        PopulationNorm.load(text)


def test_exaggerating_against_the_people_s_mean_gives_each_person_their_own_step():
    """Faces that share one offset from the model's mean: against that mean every step is alike;
    against the mean of other people (the norm is estimated from a different set) each step is
    the person's own deviation, nearly independent of the others'."""
    rng = np.random.default_rng(4)
    reference = rng.normal(0.0, 5.0, (60, 3))
    shared_offset = rng.normal(0.0, 0.4, (60, 3))

    def people(count):
        return [reference + shared_offset + rng.normal(0.0, 0.2, (60, 3)) for _ in range(count)]

    population = np.mean(people(60), axis=0)
    measured = people(8)
    params = CaricatureParams.from_style("global", strength=1.0)

    def mean_pairwise_cosine(steps):
        flat = [s.ravel() / np.linalg.norm(s) for s in steps]
        return np.mean([a @ b for i, a in enumerate(flat) for b in flat[i + 1:]])

    against_reference = [caricature_sparse(reference, p, params) - p for p in measured]
    against_population = [caricature_sparse(population, p, params) - p for p in measured]
    assert mean_pairwise_cosine(against_reference) > 0.6
    assert abs(mean_pairwise_cosine(against_population)) < 0.1


def departure_inputs(seed=4):
    rng = np.random.default_rng(seed)
    norms = {"ict": (rng.normal(0.0, 5.0, (60, 3)), np.zeros((60, 3))),
             "population": (rng.normal(0.0, 5.0, (60, 3)), rng.normal(0.0, 0.1, (60, 3)))}
    neutral = norms["ict"][0] + rng.normal(0.0, 0.4, (60, 3))
    return norms, neutral + rng.normal(0.0, 0.1, (60, 3)), neutral, rng.normal(0.0, 0.1, (60, 3))


@pytest.mark.parametrize("norm", ["population", "ict"])
def test_departure_is_from_the_chosen_norm_to_the_neutral_face_or_the_fitted_one(norm):
    norms, fitted, neutral, detail = departure_inputs()
    face, face_detail = norms[norm]
    for identity_only, base in ((True, neutral), (False, fitted)):
        params = CaricatureParams(norm=norm, identity_only=identity_only)
        mean, person = departure_faces(params, norms, fitted, neutral, detail)
        np.testing.assert_array_equal(mean, face + DETAIL_GAIN * face_detail)
        np.testing.assert_array_equal(person, base + DETAIL_GAIN * detail)
        mean, person = departure_faces(replace(params, landmark_detail=False), norms, fitted, neutral, detail)
        assert mean is face and person is base


def test_departure_names_a_missing_norm_and_a_bad_face():
    norms, fitted, neutral, detail = departure_inputs()
    with pytest.raises(ValueError, match="norms must hold the face of norm 'population'"):
        departure_faces(CaricatureParams(), {"ict": norms["ict"]}, fitted, neutral, detail)
    with pytest.raises(ValueError, match=r"neutral must have shape \(60, 3\)"):
        departure_faces(CaricatureParams(), norms, fitted, neutral[:59], detail)
    with pytest.raises(ValueError, match=r"fitted must have shape \(60, 3\)"):
        departure_faces(CaricatureParams(identity_only=False), norms, fitted[:, :2], neutral, detail)
