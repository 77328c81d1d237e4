"""Identity evidence gathered by view."""

import numpy as np
import pytest

from stream_cari.fitting.evidence import VIEW_AVERAGING_FRAMES, VIEW_HYSTERESIS_DEG, ViewEvidence


def random_evidence(rng, size=4):
    design = rng.normal(size=(10, size))
    return design.T @ design, rng.normal(size=size)


def test_one_view_counts_for_at_most_frames_per_view_however_long_it_is_held():
    rng = np.random.default_rng(0)
    normal, rhs = random_evidence(rng)
    evidence = ViewEvidence(4, bin_deg=10.0, frames_per_view=2.0, max_frames=100.0)
    for _ in range(500):
        evidence.add(normal, rhs, yaw_deg=1.0, pitch_deg=-2.0)
    np.testing.assert_allclose(evidence.normal, 2.0 * normal, rtol=1e-9)
    np.testing.assert_allclose(evidence.rhs, 2.0 * rhs, rtol=1e-9)
    assert evidence.views == 1 and evidence.frames == 500


def test_new_views_add_and_the_totals_are_the_capped_means():
    rng = np.random.default_rng(1)
    evidence = ViewEvidence(4, bin_deg=10.0, frames_per_view=3.0, max_frames=100.0)
    added = {}
    for frame in range(200):
        yaw = [-30.0, -12.0, 0.0, 11.0, 31.0][frame % 5]
        normal, rhs = random_evidence(rng)
        evidence.add(normal, rhs, yaw, 0.0, frames=1 + frame % 2)
        added.setdefault(round(yaw / 10.0), []).append((normal, rhs, 1 + frame % 2))
    assert evidence.views == 5
    # Each view: the running mean over about its last VIEW_AVERAGING_FRAMES frames, weighted by the
    # frames each evidence stood for, counted min(frames, 3) times.
    expected_normal, expected_rhs = np.zeros((4, 4)), np.zeros(4)
    for entries in added.values():
        mean_normal, mean_rhs, count = np.zeros((4, 4)), np.zeros(4), 0
        for normal, rhs, frames in entries:
            count += frames
            rate = min(frames / min(count, VIEW_AVERAGING_FRAMES), 1.0)
            mean_normal += rate * (normal - mean_normal)
            mean_rhs += rate * (rhs - mean_rhs)
        expected_normal += min(count, 3.0) * mean_normal
        expected_rhs += min(count, 3.0) * mean_rhs
    np.testing.assert_allclose(evidence.normal, expected_normal, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(evidence.rhs, expected_rhs, rtol=1e-9, atol=1e-9)


def test_a_held_view_follows_what_it_shows_now():
    rng = np.random.default_rng(2)
    evidence = ViewEvidence(4, bin_deg=10.0, frames_per_view=1.0, max_frames=100.0)
    first, later = random_evidence(rng), random_evidence(rng)
    for _ in range(100):
        evidence.add(*first, 0.0, 0.0)
    for _ in range(10 * VIEW_AVERAGING_FRAMES):
        evidence.add(*later, 0.0, 0.0)
    # (1 − 1/30)^300 ≈ 5e-5 of the first is left.
    np.testing.assert_allclose(evidence.rhs, later[1], atol=1e-3 * np.abs(first[1] - later[1]).max())


def test_reset_forgets_every_view():
    rng = np.random.default_rng(3)
    evidence = ViewEvidence(4, bin_deg=10.0, frames_per_view=2.0, max_frames=100.0)
    evidence.add(*random_evidence(rng), 20.0, 5.0)
    evidence.reset()
    assert evidence.views == 0 and evidence.frames == 0
    assert not evidence.normal.any() and not evidence.rhs.any()


@pytest.mark.parametrize("bin_deg", [10.0, 6.0])
def test_views_are_bins_of_yaw_and_pitch(bin_deg):
    rng = np.random.default_rng(4)
    evidence = ViewEvidence(4, bin_deg=bin_deg, frames_per_view=1.0, max_frames=100.0)
    for yaw, pitch in [(0.0, 0.0), (0.4 * bin_deg, 0.0), (0.0, 0.4 * bin_deg), (2 * bin_deg, 0.0), (0.0, -2 * bin_deg)]:
        evidence.add(*random_evidence(rng), yaw, pitch)
    assert evidence.views == 3


def test_a_pose_wavering_on_a_bins_edge_stays_one_view():
    rng = np.random.default_rng(5)
    evidence = ViewEvidence(4, bin_deg=10.0, frames_per_view=1.0, max_frames=100.0)
    # The bins' edge between yaw 0 and 10 is at 5: a head held there, its fitted yaw wavering across it.
    evidence.add(*random_evidence(rng), 4.9, 0.0)
    for yaw in np.clip(rng.normal(5.0, 0.5, 200), 5.0 - VIEW_HYSTERESIS_DEG, 5.0 + VIEW_HYSTERESIS_DEG):
        evidence.add(*random_evidence(rng), float(yaw), 0.0)
    assert evidence.views == 1 and evidence.weight == 1.0
    # Past the edge by more than the hysteresis it is a new view.
    evidence.add(*random_evidence(rng), 5.0 + VIEW_HYSTERESIS_DEG + 0.1, 0.0)
    assert evidence.views == 2


def test_all_views_together_count_for_at_most_max_frames():
    rng = np.random.default_rng(6)
    capped = ViewEvidence(4, bin_deg=10.0, frames_per_view=1.0, max_frames=3.0)
    free = ViewEvidence(4, bin_deg=10.0, frames_per_view=1.0, max_frames=1e9)
    for yaw in range(-40, 41, 10):
        normal, rhs = random_evidence(rng)
        capped.add(normal, rhs, float(yaw), 0.0)
        free.add(normal, rhs, float(yaw), 0.0)
    assert free.views == capped.views == 9 and capped.weight == 3.0
    np.testing.assert_allclose(capped.normal, free.normal * 3.0 / 9.0, rtol=1e-12)
    np.testing.assert_allclose(capped.rhs, free.rhs * 3.0 / 9.0, rtol=1e-12)
