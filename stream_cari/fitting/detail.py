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

Part of a frame's residual depends on the view, not on the person: the
network's points and the orthographic camera err differently as the head
turns (on the shared clips the sideways detail of the nose and mouth follows
the yaw, 0.3-0.6 mm per 10°), and a face held turned would be exaggerated
into a lopsided one. :class:`PoseDrift`, the people's detail per degree of
yaw, is taken off each frame's detail before it counts. Pitch is left alone:
under an orthographic camera a face's pitch and its vertical proportions
trade against each other, so a person's pitch is partly their face, and on
the shared clips taking off a drift with the pitch as well brought the
caricature no closer to the person's deviation (judged cos 0.29 against 0.31).

Over a video the detail is a running mean over the track, so that talking and
blinking, which the blendshapes fit but not to the last millimetre, and the
landmarks' jitter average out: what stays is the person's.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

from dataclasses import dataclass

from stream_cari.types import FLIP_Y, Pose

#: Width (cm, model space) of the Gaussian that spreads a landmark's residual onto the sparse points
#: near it: each sparse point takes the landmarks within a centimetre or two, so that one landmark's
#: error does not make a trait. On the shared clips 1 cm exaggerated along the person's own deviation
#: more closely than 0.6 or 0.3 (``benchmarks/caricature_direction.py``, measured before the yaw's
#: drift was taken off: judged cos 0.36, 0.32, 0.25).
SPREAD_SIGMA_CM = 1.0
#: Landmark weight a sparse point needs near it for its detail to count in full: with less, its detail
#: shrinks towards 0 (a sparse point no landmark reaches has no detail).
FULL_SUPPORT = 1.0
#: The running mean follows about this many of the track's latest frames: long enough for talking to
#: average out, short enough that a new stretch of the video (other light, another distance) is followed.
DETAIL_AVERAGING_FRAMES = 150


@dataclass(frozen=True)
class PoseDrift:
    """How the landmark detail of every person moves as the head turns: a fit's error, not a trait.

    Attributes
    ----------
    per_yaw_deg : ndarray, shape (60, 3), float64
        The detail's change per degree of yaw (:meth:`Pose.euler_degrees`),
        model cm, estimated within people over the shared clips
        (``benchmarks/fit_population_mean.py``).
    """

    per_yaw_deg: np.ndarray

    def at(self, pose: Pose) -> np.ndarray:
        """The drift at ``pose``; (60, 3) cm."""
        return pose.euler_degrees()[0] * self.per_yaw_deg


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
    drift : PoseDrift, optional
        Taken off each frame's detail; None keeps the detail as the residual gives it.
    """

    def __init__(self, landmark_positions: np.ndarray, sparse_positions: np.ndarray, same_points: bool,
                 drift: PoseDrift | None = None) -> None:
        self.drift = drift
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
            The displacement of each sparse point, model space, cm, less the
            pose's drift.
        """
        count = weights.size
        plane = np.stack([residual[:count], residual[count:]], axis=1)
        # s Π R has orthonormal rows (over s): its transpose takes a camera-plane displacement back into
        # model space, the least displacement that projects onto it.
        displacement = plane @ (FLIP_Y @ pose.rotation)
        spread = self._spread * weights[None, :]
        support = spread.sum(axis=1, keepdims=True)
        detail = (spread @ displacement) / np.maximum(support, FULL_SUPPORT)
        return detail if self.drift is None else detail - self.drift.at(pose)


class DetailMean:
    """A track's running mean of frame details (:class:`LandmarkDetail`); :meth:`reset` for a new person."""

    def __init__(self, point_count: int) -> None:
        self._mean = np.zeros((point_count, 3))
        self.frames = 0
        #: The last frame's own detail, (60, 3) cm.
        self.last = np.zeros((point_count, 3))

    def reset(self) -> None:
        self._mean[:] = 0.0
        self.last = np.zeros_like(self._mean)
        self.frames = 0

    def add(self, detail: np.ndarray) -> None:
        """Take one frame's detail, (60, 3) cm, into the mean."""
        self.last = detail
        self.frames += 1
        self._mean += (detail - self._mean) / min(self.frames, DETAIL_AVERAGING_FRAMES)

    @property
    def mean(self) -> np.ndarray:
        """The track's detail so far, (60, 3) cm (a copy)."""
        return self._mean.copy()
