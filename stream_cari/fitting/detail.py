"""The person's landmark detail: what the landmarks show of a face that the identity modes do not reach.

The fit's identity is a MAP estimate under the N(0, 1) prior: it keeps the
large modes and shrinks the small ones, and the 100 modes of a head scan
model do not span every trait a real face shows. What the landmarks say and
the fitted face does not is left in the fit's residual. The paper's SMM has
no prior (eq. 5–6): its sparse face S_p goes through the landmarks, residual
and all, and its caricature exaggerates all of it. This module keeps that
part: each frame's residual, taken back into model space through the pose
(the camera plane's displacement; a single view says nothing of depth), and
spread from the landmarks onto the 60 sparse points, so that the caricature's
S_p is the fitted neutral face plus the person's detail.

Over a video the detail is a running mean over the track, so that talking and
blinking, which the blendshapes fit but not to the last millimetre, and the
landmarks' jitter average out: what stays is the person's.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

from stream_cari.types import FLIP_Y, Pose

#: Width (cm, model space) of the Gaussian that spreads a landmark's residual onto the sparse points
#: near it: each sparse point takes the landmarks within a centimetre or two, so that one landmark's
#: error does not make a trait. On the shared clips 1 cm exaggerates along the person's own deviation
#: more closely than 0.6 or 0.3 (``benchmarks/caricature_direction.py``: judged cos 0.36, 0.32, 0.25).
SPREAD_SIGMA_CM = 1.0
#: Landmark weight a sparse point needs near it for its detail to count in full: with less, its detail
#: shrinks towards 0 (a sparse point no landmark reaches has no detail).
FULL_SUPPORT = 1.0
#: The running mean follows about this many of the track's latest frames: long enough for talking to
#: average out, short enough that a new stretch of the video (other light, another distance) is followed.
DETAIL_AVERAGING_FRAMES = 150


class LandmarkDetail:
    """Spreads a frame's fit residual at the landmarks onto the 60 sparse points.

    Parameters
    ----------
    landmark_positions : ndarray, shape (U, 3)
        The mean face at the rows the landmarks are matched to, model cm.
    sparse_positions : ndarray, shape (60, 3)
        The mean face at the 60 sparse rows, model cm.
    same_points : bool
        The landmarks are the 60 sparse points themselves (the paper's
        layout): each takes its own residual.
    """

    def __init__(self, landmark_positions: np.ndarray, sparse_positions: np.ndarray, same_points: bool) -> None:
        landmark_positions = np.asarray(landmark_positions, np.float64)
        sparse_positions = np.asarray(sparse_positions, np.float64)
        if same_points:
            self._spread = np.eye(sparse_positions.shape[0])
        else:
            squared = ((sparse_positions[:, None, :] - landmark_positions[None, :, :]) ** 2).sum(axis=2)
            self._spread = np.exp(-0.5 * squared / SPREAD_SIGMA_CM ** 2)

    def frame_detail(self, pose: Pose, residual: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """One frame's detail at the sparse points.

        Parameters
        ----------
        pose : Pose
        residual : ndarray, shape (2U,)
            Targets minus the projected fit over the pose scale, model cm: the
            x of every landmark, then the y (:func:`~stream_cari.fitting.design.image_residual`).
        weights : ndarray, shape (U,)
            Each landmark's final weight relative to its own (1: in full; less:
            down-weighted as an outlier; 0: missing).

        Returns
        -------
        ndarray, shape (60, 3), float64
            The displacement of each sparse point, model space, cm.
        """
        count = weights.size
        plane = np.stack([residual[:count], residual[count:]], axis=1)
        # s Π R has orthonormal rows (over s): its transpose takes a camera-plane displacement back into
        # model space, the least displacement that projects onto it.
        displacement = plane @ (FLIP_Y @ pose.rotation)
        spread = self._spread * weights[None, :]
        support = spread.sum(axis=1, keepdims=True)
        return (spread @ displacement) / np.maximum(support, FULL_SUPPORT)


class DetailMean:
    """A track's running mean of frame details (:class:`LandmarkDetail`); :meth:`reset` for a new person."""

    def __init__(self, point_count: int) -> None:
        self._mean = np.zeros((point_count, 3))
        self.frames = 0

    def reset(self) -> None:
        self._mean[:] = 0.0
        self.frames = 0

    def add(self, detail: np.ndarray) -> None:
        """Take one frame's detail, (60, 3) cm, into the mean."""
        self.frames += 1
        self._mean += (detail - self._mean) / min(self.frames, DETAIL_AVERAGING_FRAMES)

    @property
    def mean(self) -> np.ndarray:
        """The track's detail so far, (60, 3) cm (a copy)."""
        return self._mean.copy()
