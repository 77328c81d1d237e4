"""A video's identity evidence, gathered by view.

Each frame's landmarks give normal equations for the identity (AᵀWA/σ²,
AᵀWr/σ²). Adding every frame's as if it were independent lets a long video
pile up hundreds of frames' worth: the prior stops counting and whatever the
landmarks get wrong the same way in every frame of a view (the network's
reading of this face, the camera model) is fitted as identity, at full
strength; on the shared clips the identity grew to several times its first
frame's size within seconds. Frames of one view tell little that the first
did not. What does tell more is a new view: a turned head shows depth
that a frontal one cannot.

So the evidence is kept per view, a bin of yaw and pitch: each bin holds the
running mean of its frames' normal equations, and counts for at most
``frames_per_view`` frames. A still stretch refines its own view's mean and
never outweighs the others; turning the head adds views. The views together
count for at most ``max_frames`` frames (each view's share scaled down when
there are more): the errors of neighbouring views lean the same way too, and
a long clip's many views would otherwise take the identity out of the prior's
range again. A pose that wavers on a bin's edge stays in its bin until it is
``VIEW_HYSTERESIS_DEG`` past it, so noise does not make one view count twice.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

#: A view's mean follows about this many of its latest frames (an expression
#: held for a while must not stay in it for good).
VIEW_AVERAGING_FRAMES = 30
#: How far (degrees) past its bin's edge the pose must go to leave the bin it is in.
VIEW_HYSTERESIS_DEG = 2.0


class ViewEvidence:
    """Identity normal equations summed over views, each view capped and all of them together.

    Parameters
    ----------
    size : int
        Identity coefficients.
    bin_deg : float
        Width of a view's yaw and pitch bin, degrees.
    frames_per_view : float
        The most frames' worth of evidence one view counts for.
    max_frames : float
        The most frames' worth all views count for together.
    """

    def __init__(self, size: int, bin_deg: float, frames_per_view: float, max_frames: float) -> None:
        self.size = size
        self.bin_deg = bin_deg
        self.frames_per_view = frames_per_view
        self.max_frames = max_frames
        self._weighted_normal = np.zeros((size, size))
        self._weighted_rhs = np.zeros(size)
        self._views: dict[tuple[int, int], list] = {}
        self.reset()

    def reset(self) -> None:
        """Forget every view (a new person)."""
        self._weighted_normal[:] = 0.0
        self._weighted_rhs[:] = 0.0
        self._weight = 0.0
        self._views.clear()
        self._last_key: tuple[int, int] | None = None
        self.frames = 0

    @property
    def views(self) -> int:
        """How many views have evidence."""
        return len(self._views)

    @property
    def weight(self) -> float:
        """How many frames' worth the evidence counts for (at most ``max_frames``)."""
        return min(self._weight, self.max_frames)

    @property
    def normal(self) -> np.ndarray:
        """The gathered AᵀWA/σ², shape (K, K)."""
        return self._share() * self._weighted_normal

    @property
    def rhs(self) -> np.ndarray:
        """The gathered AᵀWr/σ², shape (K,)."""
        return self._share() * self._weighted_rhs

    def _share(self) -> float:
        return 1.0 if self._weight <= self.max_frames else self.max_frames / self._weight

    def view_of(self, yaw_deg: float, pitch_deg: float) -> tuple[int, int]:
        """The bin a pose counts in: the nearest, unless it is still within the hysteresis of the last one."""
        if self._last_key is not None:
            reach = 0.5 * self.bin_deg + VIEW_HYSTERESIS_DEG
            last_yaw, last_pitch = (self.bin_deg * k for k in self._last_key)
            if abs(yaw_deg - last_yaw) <= reach and abs(pitch_deg - last_pitch) <= reach:
                return self._last_key
        return int(np.floor(yaw_deg / self.bin_deg + 0.5)), int(np.floor(pitch_deg / self.bin_deg + 0.5))

    def add(self, normal: np.ndarray, rhs: np.ndarray, yaw_deg: float, pitch_deg: float, frames: float = 1) -> None:
        """Add one frame's normal equations, standing for ``frames`` frames of the same view.

        Parameters
        ----------
        normal : ndarray, shape (K, K)
        rhs : ndarray, shape (K,)
        yaw_deg, pitch_deg : float
            The head's pose in that frame (:meth:`Pose.euler_degrees`).
        frames : float
            Frames this evidence stands for (the frames since the last evidence).
        """
        key = self._last_key = self.view_of(yaw_deg, pitch_deg)
        view = self._views.get(key)
        if view is None:
            view = self._views[key] = [np.zeros((self.size, self.size)), np.zeros(self.size), 0]
        mean_normal, mean_rhs, count = view
        # The sums lose this view's old share and gain its new one.
        old_weight = min(count, self.frames_per_view)
        self._weighted_normal -= old_weight * mean_normal
        self._weighted_rhs -= old_weight * mean_rhs
        count += frames
        rate = min(frames / min(count, VIEW_AVERAGING_FRAMES), 1.0)
        mean_normal += rate * (normal - mean_normal)
        mean_rhs += rate * (rhs - mean_rhs)
        new_weight = min(count, self.frames_per_view)
        self._weighted_normal += new_weight * mean_normal
        self._weighted_rhs += new_weight * mean_rhs
        self._weight += new_weight - old_weight
        view[2] = count
        self.frames += frames
