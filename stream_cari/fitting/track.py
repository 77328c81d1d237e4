"""What the SMM fit carries from one frame of a tracked person to the next.

The identity is the person's, gathered as evidence by view over the video;
the next frame starts from the last one's pose, contour and identity; the
last expression seeds the next expression solve. All of it is one person's:
a new track resets it.

Pure numpy/scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stream_cari.config import FitConfig
from stream_cari.fitting.design import IdentityEvidence
from stream_cari.fitting.detail import DetailMean
from stream_cari.fitting.evidence import ViewEvidence
from stream_cari.fitting.qp import add_to_diagonal, cholesky, cholesky_solve, clip
from stream_cari.model.sparse import SPARSE_POINT_COUNT
from stream_cari.types import Pose


@dataclass(frozen=True)
class LastFrame:
    """Where the next video frame's fit starts.

    Attributes
    ----------
    pose : Pose
    rows : ndarray, shape (U,), int64
        The SMM rows its landmarks were matched to (the contour on the silhouette).
    identity : ndarray, shape (K,), float64
    """

    pose: Pose
    rows: np.ndarray
    identity: np.ndarray


class TrackState:
    """One tracked person's fitting state; :meth:`reset` when the person changes.

    Parameters
    ----------
    identity_count, expression_count : int
        The model's K identity modes and E blendshapes.
    config : FitConfig
        The views' binning and caps, and the identity's limit.

    Attributes
    ----------
    evidence : ViewEvidence
        The identity's normal equations gathered by view.
    detail : DetailMean
        The running mean of the frames' landmark detail (:mod:`stream_cari.fitting.detail`).
    frames_accumulated : int
        Frames whose identity evidence was added.
    frames_since_evidence : int
        Video frames since the identity was last solved and its evidence added.
    last_expression : ndarray, shape (E,), float64
        The last fit's expression, a photo's included. It seeds the expression
        QP's active set only; the optimum does not depend on it.
    last_frame : LastFrame or None
        The last video frame's fit.
    """

    def __init__(self, identity_count: int, expression_count: int, config: FitConfig) -> None:
        self._expression_count = expression_count
        self._identity_limit = config.identity_limit
        self.evidence = ViewEvidence(identity_count, config.view_bin_deg, config.frames_per_view,
                                     config.max_evidence_frames)
        self.detail = DetailMean(SPARSE_POINT_COUNT)
        self.reset()

    def reset(self) -> None:
        """Forget the person: evidence, detail, counts and where the next frame starts."""
        self.evidence.reset()
        self.detail.reset()
        self.frames_accumulated = 0
        self.frames_since_evidence = 0
        self.last_expression = np.zeros(self._expression_count)
        self.last_frame: LastFrame | None = None

    @property
    def identity_estimate(self) -> np.ndarray:
        """The identity the gathered evidence and the N(0, 1) prior alone give; shape (K,)."""
        posterior = self.evidence.normal
        add_to_diagonal(posterior, 1.0)
        estimate = cholesky_solve(cholesky(posterior), self.evidence.rhs)
        return clip(estimate, -self._identity_limit, self._identity_limit)

    def evidence_due(self, interval: int) -> bool:
        """Whether this video frame's identity evidence is due, one frame in ``interval``."""
        return self.frames_since_evidence + 1 >= interval

    def add_evidence(self, evidence: IdentityEvidence, pose: Pose) -> None:
        """Add a frame's identity evidence in its view; it stands for the frames since the last (nearly
        the same views)."""
        yaw, pitch, _ = pose.euler_degrees()
        self.evidence.add(evidence.normal, evidence.rhs, yaw, pitch, frames=self.frames_since_evidence + 1)
        self.frames_accumulated += 1
        self.frames_since_evidence = 0

    def skip_evidence(self) -> None:
        """Count a video frame that added no evidence."""
        self.frames_since_evidence += 1
