"""The kept face texture: best views win, non-skin and unseen texels are filled from skin."""

import numpy as np

from stream_cari.texture.face_texture import FILL_INTERVAL, REFRESH_INTERVAL, FaceTexture, push_pull_fill

SKIN_RGB = (224, 172, 105)
HAIR_RGB = (20, 90, 30)  # green: no skin model would call it skin


def observation(shape, rgb, frontality, region=np.s_[:, :]):
    observed = np.zeros((*shape, 4), np.uint8)
    observed[region + (slice(0, 3),)] = rgb
    observed[region + (3,)] = round(frontality * 255)
    return observed


def test_fill_keeps_known_texels_and_interpolates_between():
    colour = np.zeros((32, 64, 3), np.float32)
    known = np.zeros((32, 64), bool)
    colour[:, :10], known[:, :10] = (200, 100, 50), True
    colour[:, 54:], known[:, 54:] = (0, 100, 250), True
    filled = push_pull_fill(colour, known)
    np.testing.assert_array_equal(filled[known], colour[known])
    middle = filled[16, 32]
    assert 50 < middle[0] < 150 and 100 < middle[2] < 200
    assert np.all(np.diff(filled[16, 10:54, 0]) <= 1e-3), "red falls monotonically from left to right"


def test_better_view_replaces_and_worse_is_ignored():
    texture = FaceTexture(np.ones((8, 8), bool))
    texture.update(observation((8, 8), SKIN_RGB, 0.5))
    texture.update(observation((8, 8), (150, 100, 60), 0.3))
    np.testing.assert_array_equal(texture.texture()[0, 0], SKIN_RGB)
    texture.update(observation((8, 8), (150, 100, 60), 0.9))
    np.testing.assert_array_equal(texture.texture()[0, 0], (150, 100, 60))


def test_still_view_keeps_a_still_texture():
    texture = FaceTexture(np.ones((8, 8), bool))
    texture.update(observation((8, 8), SKIN_RGB, 0.8))
    first = texture.texture().copy()
    # Until the next slow refresh or fill is due, nothing moves.
    for _ in range(min(FILL_INTERVAL, REFRESH_INTERVAL) - 2):
        texture.update(observation((8, 8), (SKIN_RGB[0] - 3, SKIN_RGB[1], SKIN_RGB[2]), 0.8))
        np.testing.assert_array_equal(texture.texture(), first)


def test_non_skin_outside_the_inner_face_is_refilled_with_skin():
    inner = np.zeros((16, 16), bool)
    inner[:, :8] = True
    texture = FaceTexture(inner)
    observed = observation((16, 16), SKIN_RGB, 0.9, np.s_[:, :12])
    observed[:, 12:, :3] = HAIR_RGB  # hair seen at the side
    observed[:, 12:, 3] = 200
    observed[0, 0, :3] = HAIR_RGB    # a dark brow inside the inner face stays as seen
    texture.update(observed)
    result = texture.texture()
    np.testing.assert_array_equal(result[0, 0], HAIR_RGB)
    np.testing.assert_allclose(result[8, 14], SKIN_RGB, atol=2)


def test_never_seen_texels_are_filled_and_reset_forgets():
    texture = FaceTexture(np.zeros((16, 16), bool))
    texture.update(observation((16, 16), SKIN_RGB, 0.9, np.s_[:, :4]))
    np.testing.assert_allclose(texture.texture()[5, 15], SKIN_RGB, atol=2)
    texture.reset()
    assert not texture.texture().any()


def test_a_fill_taken_late_leaves_what_was_seen_meanwhile():
    inner = np.zeros((16, 16), bool)
    inner[:, :4] = True
    left = np.s_[:, :8]
    now, late = FaceTexture(inner), FaceTexture(inner)
    for texture in (now, late):
        texture.update(observation((16, 16), SKIN_RGB, 0.3, np.s_[:, :2]))
        texture.texture()  # the first fill
        texture.update(observation((16, 16), SKIN_RGB, 0.5, left))
        assert texture.fill_due(), "a sixth of the texels changed"
    inputs = late.fill_inputs()
    assert not late.fill_due(), "a started fill is not due again"
    np.testing.assert_array_equal(inputs[1][:, :8], True)
    # Texels 8-11 come into view before the fill started above is taken.
    seen_later = observation((16, 16), (200, 150, 90), 0.9, np.s_[:, 8:12])
    for texture in (now, late):
        texture.update(seen_later)
    late.apply_fill(push_pull_fill(*inputs))
    result = late.current()
    np.testing.assert_array_equal(result[:, 8:12], np.broadcast_to((200, 150, 90), (16, 4, 3)))
    np.testing.assert_array_equal(result[:, :8], np.broadcast_to(SKIN_RGB, (16, 8, 3)))
    # The unseen side is filled from skin, as a fill made now would be (near enough).
    np.testing.assert_allclose(result[:, 12:], now.texture()[:, 12:], atol=40)
    assert (result[:, 12:] > 0).all()


def test_apply_fill_replaces_exactly_the_untrusted_texels_clipped_to_bytes():
    rng = np.random.default_rng(3)
    inner = rng.random((12, 20)) < 0.3
    texture = FaceTexture(inner)
    texture.update(observation((12, 20), SKIN_RGB, 0.8, np.s_[:, :9]))
    before = texture.current().copy()
    trusted = before.any(axis=2)
    filled = rng.uniform(-40.0, 300.0, (12, 20, 3)).astype(np.float32)
    texture.apply_fill(filled)
    expected = before.copy()
    for row, column in zip(*np.nonzero(~trusted)):
        expected[row, column] = [min(max(int(value), 0), 255) for value in filled[row, column]]
    np.testing.assert_array_equal(texture.current(), expected)
