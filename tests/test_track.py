"""A track's fitting state: evidence counts, where the next frame starts, and the reset between people."""

import numpy as np

from stream_cari.config import FitConfig
from stream_cari.fitting.design import IdentityEvidence
from stream_cari.fitting.track import LastFrame, TrackState
from stream_cari.types import Pose


def evidence(size=4, seed=0):
    rng = np.random.default_rng(seed)
    design = rng.normal(size=(10, size))
    return IdentityEvidence(design.T @ design, design.T @ rng.normal(size=10))


def test_evidence_is_due_once_an_interval_and_stands_for_the_frames_since():
    track = TrackState(4, 3, FitConfig())
    pose = Pose(np.eye(3), np.zeros(2), 10.0)
    assert track.evidence_due(1) and not track.evidence_due(3)
    track.skip_evidence()
    track.skip_evidence()
    assert track.evidence_due(3)
    track.add_evidence(evidence(), pose)
    assert (track.frames_accumulated, track.frames_since_evidence) == (1, 0)
    assert track.evidence.frames == 3


def test_the_identity_estimate_is_the_evidence_solved_with_the_prior():
    track = TrackState(4, 3, FitConfig())
    assert not np.any(track.identity_estimate)
    gathered = evidence()
    track.add_evidence(gathered, Pose(np.eye(3), np.zeros(2), 10.0))
    expected = np.linalg.solve(gathered.normal + np.eye(4), gathered.rhs)
    np.testing.assert_allclose(track.identity_estimate, np.clip(expected, -FitConfig().identity_limit,
                                                                FitConfig().identity_limit), rtol=1e-10)


def test_reset_forgets_the_person():
    track = TrackState(4, 3, FitConfig())
    pose = Pose(np.eye(3), np.zeros(2), 10.0)
    track.add_evidence(evidence(), pose)
    track.skip_evidence()
    track.last_expression = np.ones(3)
    track.last_frame = LastFrame(pose, np.arange(5), np.ones(4))
    track.reset()
    assert (track.frames_accumulated, track.frames_since_evidence, track.last_frame) == (0, 0, None)
    assert not np.any(track.last_expression) and track.evidence.views == 0
    assert not np.any(track.identity_estimate)
