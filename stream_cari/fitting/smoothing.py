"""Causal smoothing of landmark tracks: the One Euro filter (Casiez et al., CHI 2012).

An exponential low-pass whose cut-off rises with speed: steady when still,
little lag when moving. Per sample, with sampling interval Δt,

    α(f) = 1 / (1 + 1 / (2π f Δt))
    ẋ̂_i = α(f_d) (x_i − x̂_{i−1}) / Δt + (1 − α(f_d)) ẋ̂_{i−1}
    f_c = f_min + β |ẋ̂_i|
    x̂_i = α(f_c) x_i + (1 − α(f_c)) x̂_{i−1}

Here x is a whole point set and |ẋ̂| its mean point speed divided by the face
scale (outer-eye-corner distance): one cut-off for the whole face keeps its
shape coherent while it moves, and β is in face sizes per second whatever the
face's size in the frame. Only past samples are used: no look-ahead.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from stream_cari.config import SmoothingConfig
from stream_cari.fitting.qp import clip


def smoothing_factor(cutoff_hz: np.ndarray | float, dt_s: float) -> np.ndarray | float:
    """α for an exponential low-pass with the given cut-off and sampling interval."""
    tau = 1.0 / (2.0 * np.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt_s)


class OneEuroFilter:
    """One Euro filter over a fixed-shape array of points.

    Parameters
    ----------
    config : SmoothingConfig
    """

    def __init__(self, config: SmoothingConfig = SmoothingConfig()) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget the history; the next sample passes through unchanged."""
        self._value: np.ndarray | None = None
        self._speed = 0.0
        self._time: float | None = None

    def __call__(self, points: np.ndarray, timestamp_s: float, scale: float) -> np.ndarray:
        """Filter one sample.

        Parameters
        ----------
        points : ndarray, shape (N, D)
            Positions (any units, e.g. image pixels).
        timestamp_s : float
            Sample time; must not decrease. Equal times reuse a 1 ms interval.
        scale : float
            Face size in the units of ``points``, to express speed in face
            sizes per second.

        Returns
        -------
        ndarray, shape (N, D), float64
        """
        points = np.asarray(points, np.float64)
        if self._value is None or self._value.shape != points.shape:
            self._value, self._speed, self._time = points.copy(), 0.0, timestamp_s
            return self._value.copy()
        if timestamp_s < self._time:
            raise ValueError(f"timestamp_s must not decrease: {timestamp_s} after {self._time}")
        dt = max(timestamp_s - self._time, 1e-3)
        self._time = timestamp_s
        config = self.config
        # Row lengths and their mean by hand: np.linalg.norm's axis handling and np.mean's cost more than
        # the arithmetic on 12–53 rows.
        offset = points - self._value
        mean_offset = float(np.sqrt((offset * offset).sum(axis=1)).sum()) / offset.shape[0]
        raw_speed = mean_offset / (dt * max(scale, 1e-9))
        alpha_d = smoothing_factor(config.derivative_cutoff_hz, dt)
        self._speed = alpha_d * raw_speed + (1.0 - alpha_d) * self._speed
        cutoff = config.min_cutoff_hz + config.beta * self._speed
        alpha = smoothing_factor(cutoff, dt)
        # x̂_{i−1} + α (x_i − x̂_{i−1}): the same low-pass with one product fewer.
        self._value = self._value + alpha * offset
        return self._value.copy()


#: Translation is filtered in face sizes: pixels over (the track's first scale × this many cm).
#: A fixed divisor per track: dividing by each frame's own scale would mix the scale's jitter in.
FACE_SIZE_CM = 15.0
#: The pose vector's speed is a mean over 12 components of which a turn moves only a few, so its β
#: is the landmarks' times this, so that it follows a turn with little lag while a still head's
#: pose stays still.
POSE_BETA_FACTOR = 3.0


class PoseExpressionSmoother:
    """One Euro filters on a fit's pose and expression, frame after frame.

    The pose from 2D landmarks is ill-conditioned in depth: landmarks that
    move a fifth of a pixel turn the head by a third of a degree, which the
    caricature shows as a wobble on a still head. The rotation's nine entries
    (re-orthonormalised afterwards), the translation in face sizes and the
    log-scale go through one filter, the blendshape weights through another;
    both are causal and reset with the track.

    Parameters
    ----------
    config : SmoothingConfig
    """

    def __init__(self, config: SmoothingConfig = SmoothingConfig()) -> None:
        self.pose_filter = OneEuroFilter(replace(config, beta=config.beta * POSE_BETA_FACTOR))
        self.expression_filter = OneEuroFilter(config)
        self._face_px: float | None = None

    def reset(self) -> None:
        self.pose_filter.reset()
        self.expression_filter.reset()
        self._face_px = None

    def __call__(self, rotation: np.ndarray, translation: np.ndarray, scale: float, expression: np.ndarray,
                 timestamp_s: float) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """Smoothed ``(rotation (3, 3), translation (2,), scale, expression (E,))``; the rotation is not
        yet re-orthonormalised (the caller owns that step, see ``fitting.camera.nearest_rotation``)."""
        if self._face_px is None:
            self._face_px = scale * FACE_SIZE_CM
        face_px = self._face_px
        pose = np.concatenate([rotation.reshape(-1), np.asarray(translation) / face_px, [math.log(scale)]])
        smooth = self.pose_filter(pose[:, None], timestamp_s, 1.0)[:, 0]
        smooth_scale = math.exp(smooth[11])
        smooth_expression = self.expression_filter(np.asarray(expression)[:, None], timestamp_s, 1.0)[:, 0]
        return smooth[:9].reshape(3, 3), smooth[9:11] * face_px, smooth_scale, clip(smooth_expression, 0.0, 1.0)
