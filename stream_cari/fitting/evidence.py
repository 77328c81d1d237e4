"""A video's identity evidence, gathered by view.

Each frame's landmarks give normal equations for the identity (AᵀWA/σ²,
AᵀWr/σ²). Adding every frame's as if it were independent lets a long video
pile up hundreds of frames' worth: the prior stops counting and whatever the
landmarks get wrong the same way in every frame of a view (the network's
reading of this face, the camera model) is fitted as identity, at full
strength; on the shared clips the identity grew from 5 standard deviations
after one frame to 19 after 180. Frames of one view tell little that the
first did not. What does tell more is a new view: a turned head shows depth
that a frontal one cannot.

So the evidence is kept per view, a bin of yaw and pitch: each bin holds the
running mean of its frames' normal equations, and counts for at most
``frames_per_view`` frames. A still stretch refines its own view's mean and
never outweighs the others; turning the head adds views.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

#: A view's mean follows about this many of its latest frames (an expression
#: held for a while must not stay in it for good).
VIEW_AVERAGING_FRAMES = 30


class ViewEvidence:
    """Identity normal equations summed over views, each view capped.

    Parameters
    ----------
    size : int
        Identity coefficients.
    bin_deg : float
        Width of a view's yaw and pitch bin, degrees.
    frames_per_view : float
        The most frames' worth of evidence one view counts for.
    """

    def __init__(self, size: int, bin_deg: float, frames_per_view: float) -> None:
        self.size = size
        self.bin_deg = bin_deg
        self.frames_per_view = frames_per_view
        self.normal = np.zeros((size, size))
        self.rhs = np.zeros(size)
        self._views: dict[tuple[int, int], list] = {}
        self.frames = 0

    def reset(self) -> None:
        """Forget every view (a new person)."""
        self.normal[:] = 0.0
        self.rhs[:] = 0.0
        self._views.clear()
        self.frames = 0

    @property
    def views(self) -> int:
        """How many views have evidence."""
        return len(self._views)

    def add(self, normal: np.ndarray, rhs: np.ndarray, yaw_deg: float, pitch_deg: float, frames: int = 1) -> None:
        """Add one frame's normal equations, standing for ``frames`` frames of the same view.

        Parameters
        ----------
        normal : ndarray, shape (K, K)
        rhs : ndarray, shape (K,)
        yaw_deg, pitch_deg : float
            The head's pose in that frame (:meth:`Pose.euler_degrees`).
        frames : int
            Frames this evidence stands for (the frames since the last evidence).
        """
        key = (int(np.floor(yaw_deg / self.bin_deg + 0.5)), int(np.floor(pitch_deg / self.bin_deg + 0.5)))
        view = self._views.get(key)
        if view is None:
            view = self._views[key] = [np.zeros((self.size, self.size)), np.zeros(self.size), 0]
        mean_normal, mean_rhs, count = view
        # The totals lose this view's old share and gain its new one.
        old_weight = min(count, self.frames_per_view)
        self.normal -= old_weight * mean_normal
        self.rhs -= old_weight * mean_rhs
        count += frames
        rate = min(frames / min(count, VIEW_AVERAGING_FRAMES), 1.0)
        mean_normal += rate * (normal - mean_normal)
        mean_rhs += rate * (rhs - mean_rhs)
        new_weight = min(count, self.frames_per_view)
        self.normal += new_weight * mean_normal
        self.rhs += new_weight * mean_rhs
        view[2] = count
        self.frames += frames
