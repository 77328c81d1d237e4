"""The skin model: colour conversion pinned against OpenCV, known skin and non-skin colours."""

import cv2
import numpy as np
import pytest

from stream_cari.texture.skin import SkinTable, rgb_to_ycbcr601, skin_mask, transformed_chroma


def test_ycbcr_pins_known_values():
    # BT.601 studio range: white (235, 128, 128), black (16, 128, 128), pure red (81.5, 90.3, 240).
    values = rgb_to_ycbcr601(np.array([[255, 255, 255], [0, 0, 0], [255, 0, 0]], np.uint8))
    np.testing.assert_allclose(values, [[235, 128, 128], [16, 128, 128], [81.481, 90.203, 240.0]], atol=0.05)


def test_ycbcr_matches_opencv_after_range_and_order():
    # OpenCV's YCrCb is full range (0–255) and orders the channels Y, Cr, Cb.
    rgb = np.random.default_rng(0).integers(0, 256, (500, 1, 3), dtype=np.uint8)
    opencv = cv2.cvtColor(np.ascontiguousarray(rgb[..., ::-1]), cv2.COLOR_BGR2YCrCb).astype(np.float32)[:, 0]
    luma, cr, cb = opencv.T
    studio = np.stack([16 + luma * 219 / 255, 128 + (cb - 128) * 224 / 255, 128 + (cr - 128) * 224 / 255], axis=1)
    np.testing.assert_allclose(rgb_to_ycbcr601(rgb[:, 0]), studio, atol=1.2)


SKIN = [(224, 172, 105), (198, 134, 66), (241, 194, 125), (141, 85, 36), (255, 219, 172), (232, 190, 172),
        (180, 120, 90), (120, 70, 50), (90, 56, 37), (255, 224, 196)]
NOT_SKIN = [(0, 255, 0), (135, 206, 235), (255, 255, 255), (0, 0, 0), (128, 128, 128), (30, 30, 200),
            (20, 90, 30), (250, 250, 0), (200, 0, 200), (40, 40, 60)]


def test_known_skin_and_non_skin_colours():
    assert skin_mask(np.array(SKIN)).all()
    assert not skin_mask(np.array(NOT_SKIN)).any()


def test_chroma_is_untouched_inside_the_luma_band():
    ycbcr = np.array([[150.0, 110.0, 150.0], [60.0, 110.0, 150.0]], np.float32)
    cb, cr = transformed_chroma(ycbcr)
    assert (cb[0], cr[0]) == (110.0, 150.0)
    assert (cb[1], cr[1]) != (110.0, 150.0)


def test_lookup_table_agrees_with_the_model():
    rgb = np.random.default_rng(1).integers(0, 256, (20000, 3))
    table = SkinTable()
    assert (table(rgb) == skin_mask(rgb)).mean() > 0.99
    assert table(np.array(SKIN)).all() and not table(np.array(NOT_SKIN)).any()


@pytest.mark.parametrize("shape", [(3,), (4, 5, 3)])
def test_shapes_are_kept(shape):
    assert skin_mask(np.zeros(shape)).shape == shape[:-1]
