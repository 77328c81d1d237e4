"""Skin colour: the Hsu–Abdel-Mottaleb–Jain (PAMI 2002) elliptical model (the paper's eq. 9–10).

Colours are taken to ITU-R BT.601 YCbCr in studio range (Y 16–235, Cb and
Cr 16–240), the range the model's constants are given in — not OpenCV's
``COLOR_BGR2YCrCb``, which is full range and orders the channels Y, Cr, Cb
(the tests pin the relation). Chroma is then made independent of luma by the
non-linear transform (eq. 9): outside the luma band [K_l, K_h] the chroma is
re-centred and re-scaled towards the cluster's centre and width inside the
band,

    C′ = (C − C̄(Y)) · W_C / W_C(Y) + C̄(K_h),

and a colour is skin when (C′_b, C′_r) falls inside the ellipse (eq. 10)

    (x − ec_x)²/a² + (y − ec_y)²/b² ≤ 1,
    [x, y] = R(θ) [C′_b − c_x, C′_r − c_y].

The cluster's centre tends to neutral at the extremes of luma: Cb from 108
towards 118 and Cr from 154 towards 144 (dark) and 132 (bright), the end
points Hsu et al. give.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

LUMA_LOW, LUMA_HIGH = 125.0, 188.0  # K_l, K_h
LUMA_MIN, LUMA_MAX = 16.0, 235.0
CB_WIDTH, CB_WIDTH_LOW, CB_WIDTH_HIGH = 46.97, 23.0, 14.0
CR_WIDTH, CR_WIDTH_LOW, CR_WIDTH_HIGH = 38.76, 20.0, 10.0
CB_CENTRE, CB_CENTRE_DARK, CB_CENTRE_BRIGHT = 108.0, 118.0, 118.0
CR_CENTRE, CR_CENTRE_DARK, CR_CENTRE_BRIGHT = 154.0, 144.0, 132.0
#: The ellipse (eq. 10): centre in (C′b, C′r), rotation, offset, semi-axes.
ELLIPSE_CX, ELLIPSE_CY = 109.38, 152.02
ELLIPSE_THETA = 2.53
ELLIPSE_ECX, ELLIPSE_ECY = 1.60, 2.41
ELLIPSE_A, ELLIPSE_B = 25.39, 14.03


def rgb_to_ycbcr601(rgb: np.ndarray) -> np.ndarray:
    """RGB → BT.601 studio-range YCbCr.

    Parameters
    ----------
    rgb : ndarray, shape (..., 3), uint8 or float in [0, 255]
        Channels in R, G, B order.

    Returns
    -------
    ndarray, shape (..., 3), float32
        Y in [16, 235], Cb and Cr in [16, 240], in that order.
    """
    unit = np.asarray(rgb, np.float32) / 255.0
    matrix = np.array([[65.481, 128.553, 24.966],
                       [-37.797, -74.203, 112.0],
                       [112.0, -93.786, -18.214]], np.float32)
    return unit @ matrix.T + np.array([16.0, 128.0, 128.0], np.float32)


def _piecewise(luma, low_value, middle_value, high_value):
    """Linear from ``low_value`` at Y_min to ``middle_value`` at K_l, flat to K_h, to ``high_value`` at Y_max."""
    below = middle_value + (LUMA_LOW - luma) * (low_value - middle_value) / (LUMA_LOW - LUMA_MIN)
    above = middle_value + (luma - LUMA_HIGH) * (high_value - middle_value) / (LUMA_MAX - LUMA_HIGH)
    return np.where(luma < LUMA_LOW, below, np.where(luma > LUMA_HIGH, above, middle_value))


def transformed_chroma(ycbcr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The luma-independent chroma (C′b, C′r) of eq. 9; each shape (...,), float32."""
    luma, cb, cr = ycbcr[..., 0], ycbcr[..., 1], ycbcr[..., 2]
    outside = (luma < LUMA_LOW) | (luma > LUMA_HIGH)
    transformed = []
    for chroma, centre, dark, bright, width, width_low, width_high in (
            (cb, CB_CENTRE, CB_CENTRE_DARK, CB_CENTRE_BRIGHT, CB_WIDTH, CB_WIDTH_LOW, CB_WIDTH_HIGH),
            (cr, CR_CENTRE, CR_CENTRE_DARK, CR_CENTRE_BRIGHT, CR_WIDTH, CR_WIDTH_LOW, CR_WIDTH_HIGH)):
        local_centre = _piecewise(luma, dark, centre, bright)
        local_width = _piecewise(luma, width_low, width, width_high)
        moved = (chroma - local_centre) * width / local_width + centre
        transformed.append(np.where(outside, moved, chroma).astype(np.float32))
    return transformed[0], transformed[1]


def skin_mask(rgb: np.ndarray) -> np.ndarray:
    """Which colours are skin by the elliptical model.

    Parameters
    ----------
    rgb : ndarray, shape (..., 3)
        R, G, B in [0, 255].

    Returns
    -------
    ndarray, shape (...,), bool
    """
    cb, cr = transformed_chroma(rgb_to_ycbcr601(rgb))
    cos, sin = np.cos(ELLIPSE_THETA), np.sin(ELLIPSE_THETA)
    x = cos * (cb - ELLIPSE_CX) + sin * (cr - ELLIPSE_CY)
    y = -sin * (cb - ELLIPSE_CX) + cos * (cr - ELLIPSE_CY)
    return (x - ELLIPSE_ECX) ** 2 / ELLIPSE_A ** 2 + (y - ELLIPSE_ECY) ** 2 / ELLIPSE_B ** 2 <= 1.0


#: Bits per channel of :class:`SkinTable`: 6 bits (steps of 4 levels) is finer than
#: the ellipse's edge is sure of, and the table (64³ entries) builds in milliseconds.
TABLE_BITS = 6


class SkinTable:
    """:func:`skin_mask` as a lookup table over quantised RGB, for whole textures per frame."""

    def __init__(self) -> None:
        step = 1 << (8 - TABLE_BITS)
        levels = np.arange(0, 256, step, dtype=np.float32) + (step - 1) / 2.0
        grid = np.stack(np.meshgrid(levels, levels, levels, indexing="ij"), axis=-1)
        self.table = skin_mask(grid)
        self._shift = 8 - TABLE_BITS

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """Skin or not for RGB values in [0, 255]; shape (..., 3) → (...,), bool."""
        index = np.clip(np.asarray(rgb), 0, 255).astype(np.uint8) >> self._shift
        return self.table[index[..., 0], index[..., 1], index[..., 2]]
