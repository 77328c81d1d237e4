"""The benchmarks' independent judge: its picture measures, and the round trip it judges (dlib, an extra)."""

import numpy as np
import pytest

from benchmarks.judge import face_hull_mask, psnr, scaled_box


def test_psnr_and_boxes():
    picture = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    assert psnr(picture, picture) == float("inf")
    noisy = np.clip(picture.astype(int) + 2, 0, 255).astype(np.uint8)
    assert 40 < psnr(picture, noisy) < 43
    assert scaled_box((10, 10, 20, 30), 2.0, (25, 100)) == (5, 0, 25, 40)


def test_the_face_hull_holds_the_forehead_and_not_the_background():
    # A face-sized ring of 17 jaw points and a row of brows above it.
    angles = np.linspace(np.pi, 2 * np.pi, 17)
    jaw = np.column_stack([50 + 30 * np.cos(angles), 50 - 30 * np.sin(angles)])
    brows = np.column_stack([np.linspace(25, 75, 10), np.full(10, 40.0)])
    points = np.vstack([jaw, brows, np.tile([50.0, 60.0], (41, 1))])
    mask = face_hull_mask(points, (100, 100))
    assert mask[60, 50] and mask[25, 50], "the face and the forehead above the brows"
    assert not mask[5, 5] and not mask[95, 50]


@pytest.mark.parametrize("strength", [0.0, 2.0])
def test_the_round_trip_judges_the_overlay(astronaut_clip, face_model_available, strength):
    pytest.importorskip("dlib", reason="the bench extra is not installed (pip install -e '.[bench]')")
    from benchmarks.round_trip import round_trip
    from stream_cari.pipeline import PipelineConfig
    from stream_cari.warp.caricature import CaricatureParams

    result = round_trip(astronaut_clip, PipelineConfig(caricature=CaricatureParams(strength=strength)), samples=6,
                        max_frames=36)
    assert result["frames_compared"] >= 4
    if strength == 0.0:
        assert result["psnr_face_db"] >= 45 and result["landmark_shift_pct"] <= 0.5
        assert result["descriptor_distance"] <= 0.1 and result["changed_outside_face_pct"] == 0.0
    else:
        # The judge sees the caricature: the face and its points changed.
        assert result["psnr_face_db"] < 35 and result["landmark_shift_pct"] > 1.0
        assert result["descriptor_distance"] > 0.1


def test_the_direction_measures_of_a_brennan_warp():
    from benchmarks.caricature_direction import direction

    rng = np.random.default_rng(1)
    mean = rng.normal(0.0, 1.0, (51, 2))
    deviation = rng.normal(0.0, 0.05, (51, 2))

    def in_pixels(shape, scale, angle, shift):  # a face placed in a frame by a similarity of its own
        turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        return scale * shape @ turn.T + shift

    before = in_pixels(mean + deviation, 90.0, 0.0, [320.0, 240.0])
    away = direction(before, in_pixels(mean + 1.5 * deviation, 120.0, 0.3, [300.0, 260.0]), mean)
    assert away["ratio"] == pytest.approx(1.5, abs=0.05) and away["cos"] > 0.95
    towards = direction(before, in_pixels(mean + 0.5 * deviation, 70.0, -0.2, [350.0, 200.0]), mean)
    assert towards["ratio"] == pytest.approx(0.5, abs=0.05) and towards["cos"] < -0.95


def test_the_organ_ratios_see_an_organ_grown_in_the_face_and_reshaped_alone():
    from benchmarks.caricature_direction import organ_ratios
    from stream_cari.model.sparse import ORGANS

    rng = np.random.default_rng(3)
    # Organs small against the face, as in a face: each 0.15 about its own place.
    places = rng.normal(0.0, 1.0, (len(ORGANS), 2))
    mean = np.concatenate([place + rng.normal(0.0, 0.15, (len(points), 2))
                           for place, points in zip(places, ORGANS.values())] + [rng.normal(0.0, 1.0, (8, 2))])
    person = mean + rng.normal(0.0, 0.02, (68, 2))  # a deviation of every organ's shape, kept by the change

    def changed(eye_scale, nose_stretch):  # the right eye grown about its centre, the nose stretched down
        shape = person.copy()
        eye, nose = ORGANS["eye_right"], ORGANS["nose"]
        shape[eye] = person[eye].mean(axis=0) + eye_scale * (person[eye] - person[eye].mean(axis=0))
        shape[nose, 1] = person[nose, 1].mean() + nose_stretch * (person[nose, 1] - person[nose, 1].mean())
        turn = np.array([[np.cos(0.2), -np.sin(0.2)], [np.sin(0.2), np.cos(0.2)]])
        return 80.0 * shape @ turn.T + [320.0, 240.0]  # placed in a frame by a similarity of its own

    figures = organ_ratios(changed(1.2, 1.2), changed(1.4, 1.4), mean)
    # Grown in the face, the eye moves away from the mean eye; alone, its size does not count.
    assert figures["in_face"]["eye_right"] > 1.5 and figures["alone"]["eye_right"] == pytest.approx(1.0, abs=0.05)
    assert figures["alone"]["nose"] > 1.4 and figures["in_face"]["nose"] > 1.4
    for organ in ("mouth", "jaw", "brow_left"):
        assert figures["in_face"][organ] == pytest.approx(1.0, abs=0.05)
        assert figures["alone"][organ] == pytest.approx(1.0, abs=0.05)


def test_the_deviation_parts_add_up_to_the_judges_deviation():
    from benchmarks.caricature_direction import deviation_parts

    rng = np.random.default_rng(4)
    poses, people = rng.normal(0.0, 1.0, (2, 6, 60, 2))
    shared = rng.normal(0.0, 5.0, (60, 2))  # what every input shares is left out
    inputs = [{"mean_parts": {"judge": shared + pose + person, "norm_posed": shared + pose,
                              "person_posed": shared + pose + person, "expressive_posed": shared + pose + person}}
              for pose, person in zip(poses, people)]
    for points in (np.arange(17, 60), np.arange(60)):
        parts = deviation_parts(inputs, points)
        assert sum(part["share"] for part in parts.values()) == pytest.approx(1.0)
        assert parts["expression"] == {"share": 0.0, "cos": 0.0}
        assert parts["unexplained"]["share"] == pytest.approx(0.0, abs=1e-12)
        # Pose and person independent and alike in size: each explains about half, at a cosine of about 0.7.
        for name in ("pose", "person"):
            assert 0.3 < parts[name]["share"] < 0.7 and 0.55 < parts[name]["cos"] < 0.85
    # The pose alone on the contour, the person alone on the inner points: each part is read where it is.
    contour, inner = np.arange(17), np.arange(17, 60)
    for entry, pose, person in zip(inputs, poses, people):
        entry["mean_parts"]["norm_posed"] = shared.copy()
        entry["mean_parts"]["norm_posed"][contour] += pose[contour]
        entry["mean_parts"]["person_posed"] = entry["mean_parts"]["norm_posed"].copy()
        entry["mean_parts"]["person_posed"][inner] += person[inner]
        entry["mean_parts"]["expressive_posed"] = entry["mean_parts"]["person_posed"]
        entry["mean_parts"]["judge"] = entry["mean_parts"]["person_posed"]
    assert deviation_parts(inputs)["person"]["share"] == pytest.approx(1.0)
    assert deviation_parts(inputs)["pose"]["share"] == pytest.approx(0.0, abs=1e-12)
    # One picture under two or three names: nothing differs between the inputs, and there is nothing to split.
    assert deviation_parts([inputs[0], inputs[0]]) is None
    assert deviation_parts([inputs[1]] * 3) is None


def test_the_largest_box_is_the_one_that_holds_the_tracked_face():
    from benchmarks.judge import largest_box

    boxes = [(0, 0, 100, 100), (200, 50, 260, 110), (190, 40, 280, 140)]
    assert largest_box(boxes) == (0, 0, 100, 100)
    assert largest_box(boxes, covering=(230.0, 80.0)) == (190, 40, 280, 140)
    assert largest_box(boxes, covering=(195.0, 45.0)) == (190, 40, 280, 140)
    assert largest_box(boxes, covering=(100.0, 100.0)) == (0, 0, 100, 100)  # the edges count
    assert largest_box(boxes, covering=(150.0, 20.0)) is None
    assert largest_box([]) is None


def test_the_half_pixel_resample_moves_a_ramp_by_half_a_pixel():
    from benchmarks.caricature_direction import half_pixel_resample

    ramp = np.tile((np.arange(64) * 2).astype(np.uint8)[None, :, None], (48, 1, 3))
    resampled = half_pixel_resample(ramp)
    assert resampled.shape == ramp.shape and resampled.dtype == np.uint8
    np.testing.assert_array_equal(resampled[:, :-1].astype(int), ramp[:, :-1].astype(int) + 1)
    np.testing.assert_array_equal(half_pixel_resample(np.full((8, 8, 3), 7, np.uint8)), 7)


def test_the_picture_flow_follows_what_the_picture_moved():
    import cv2

    from benchmarks.caricature_direction import picture_flow

    rng = np.random.default_rng(2)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8), (0, 0), 2.0)
    moved = np.roll(texture, (3, 6), axis=(0, 1))  # 3 px down, 6 px right
    points = rng.uniform(60.0, 180.0, (20, 2))
    np.testing.assert_allclose(picture_flow(texture, moved, points) - points, np.tile([6.0, 3.0], (20, 1)), atol=0.5)
    np.testing.assert_allclose(picture_flow(texture, texture, points), points, atol=0.05)


def test_the_caricature_direction_judges_the_overlay(astronaut_clip, face_model_available, shared):
    pytest.importorskip("dlib", reason="the bench extra is not installed (pip install -e '.[bench]')")
    from benchmarks.caricature_direction import Judge, measure, population_mean_shape
    from stream_cari.model.sparse import ORGANS
    from stream_cari.pipeline import PipelineConfig
    from stream_cari.warp.caricature import CaricatureParams

    judge, mean = Judge(), population_mean_shape()
    figures = {strength: measure(astronaut_clip, PipelineConfig(caricature=CaricatureParams(strength=strength)),
                                 mean, judge, samples=4, max_frames=24)
               for strength in (0.0, 1.0, 2.0)}
    assert figures[0.0]["frames_compared"] >= 3
    assert figures[0.0]["ratio"] == pytest.approx(1.0, abs=0.02) and figures[0.0]["identity"] < 0.1
    assert figures[0.0]["stages"]["moved"]["ratio"] == pytest.approx(1.0, abs=0.01)
    # The picture carries the mesh's change: what lay under the judge's points moved as the mesh did.
    assert figures[1.0]["stages"]["moved"]["ratio"] > 1.1 and figures[1.0]["stages"]["moved"]["cos"] > 0.3
    # Exaggerated, the face the judge sees moves away from the mean along its own deviation, more
    # with more strength, and stays the same person.
    assert 1.1 < figures[1.0]["ratio"] < figures[2.0]["ratio"]
    assert figures[1.0]["cos"] > 0.3 and figures[2.0]["cos"] > 0.3
    assert figures[1.0]["identity"] < 0.6
    assert set(figures[1.0]["organ_ratio"]) == set(ORGANS) == set(figures[1.0]["organ_ratio_in_face"])
    assert set(figures[1.0]["stages"]["sparse"]["organ_ratio_in_face"]) == set(ORGANS)
    assert 0 <= figures[1.0]["frontal"]["frames"] <= figures[1.0]["frames_compared"]
    # The input resampled by half a pixel is read as nearly the same face: the judge's floor on this clip.
    floor = figures[1.0]["judge_floor"]
    assert abs(floor["ratio"] - 1.0) < 0.05 and floor["identity"] < 0.1 and floor["step_share"] < 0.5
    assert figures[1.0]["frames_sampled"] == (figures[1.0]["frames_compared"]
                                              + sum(figures[1.0]["frames_left_out"].values()))
