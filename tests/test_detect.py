import numpy as np
import pytest

from stream_cari.types import FaceBox
from stream_cari.vision.detect import (
    blazeface_anchors,
    choose_face,
    decode_blazeface,
    weighted_nms,
)


def test_anchor_grid_of_the_short_range_model():
    anchors = blazeface_anchors()
    assert anchors.shape == (896, 2)
    np.testing.assert_allclose(anchors[0], [0.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(anchors[1], anchors[0])  # two anchors per 16×16 cell
    np.testing.assert_allclose(anchors[512], [0.5 / 8, 0.5 / 8])
    np.testing.assert_allclose(anchors[-1], [7.5 / 8, 7.5 / 8])


def test_anchor_grid_of_the_full_range_model():
    from stream_cari.vision.detect import FULL_RANGE

    anchors = blazeface_anchors(FULL_RANGE)
    assert anchors.shape == (2304, 2)  # 48 × 48 cells, one anchor each
    np.testing.assert_allclose(anchors[1], [1.5 / 48, 0.5 / 48])
    np.testing.assert_allclose(anchors[48], [0.5 / 48, 1.5 / 48])


def test_decode_places_a_box_relative_to_its_anchor():
    anchors = blazeface_anchors()
    regressors = np.zeros((896, 16), np.float32)
    logits = np.full(896, -10.0, np.float32)
    regressors[600] = [12.8, -6.4, 32.0, 64.0] + [0.0] * 12  # input pixels (128 per unit)
    logits[600] = 3.0
    boxes, keypoints, scores = decode_blazeface(regressors, logits, anchors, 0.5)
    assert boxes.shape == (1, 4) and keypoints.shape == (1, 6, 2)
    centre = anchors[600] + [0.1, -0.05]
    np.testing.assert_allclose(boxes[0], [centre[0] - 0.125, centre[1] - 0.25, centre[0] + 0.125, centre[1] + 0.25],
                               atol=1e-6)
    np.testing.assert_allclose(keypoints[0], np.repeat(anchors[600][None], 6, axis=0), atol=1e-6)
    assert scores[0] == np.float32(1 / (1 + np.exp(-3.0)))


def test_weighted_nms_merges_overlaps_and_keeps_separate_faces():
    boxes = np.array([[0.1, 0.1, 0.3, 0.3], [0.12, 0.1, 0.32, 0.3], [0.6, 0.6, 0.8, 0.8]], np.float32)
    keypoints = np.zeros((3, 6, 2), np.float32)
    scores = np.array([0.9, 0.9, 0.7], np.float32)
    merged = weighted_nms(boxes, keypoints, scores, 0.3)
    assert len(merged) == 2
    np.testing.assert_allclose(merged[0][0], [0.11, 0.1, 0.31, 0.3], atol=1e-6)
    assert merged[1][2] == np.float32(0.7)


def test_choose_face_largest_or_by_position():
    left = FaceBox(10, 10, 50, 50, 0.9)
    right = FaceBox(300, 10, 80, 80, 0.9)
    assert choose_face([left, right], None) is right
    assert choose_face([right, left], 0) is left
    assert choose_face([left], 3) is None
    assert choose_face([], None) is None


def test_a_face_box_knows_its_centre_and_corners():
    box = FaceBox(10.0, 20.0, 30.0, 50.0, 0.9)
    assert box.centre == (25.0, 45.0)
    np.testing.assert_array_equal(box.corners, [10.0, 20.0, 40.0, 70.0])


def test_a_blank_frame_has_no_face_and_raises_nothing(tracker):
    for value in (0, 128, 255):
        result = tracker.find(np.full((480, 640, 3), value, np.uint8))
        assert not result
        assert result.face is None and result.reason == "no face detected"


def test_real_face_is_found_and_tracked(tracker, astronaut_clip):
    from stream_cari.io.sources import open_source

    with open_source(astronaut_clip) as source:
        frames = [frame for _, frame in zip(range(5), source)]
    tracker.reset()
    results = [tracker.track(frame.image) for frame in frames]
    assert all(results)
    assert [r.detected for r in results] == [True, False, False, False, False]
    assert len({r.face.track_id for r in results}) == 1
    face = results[0].face
    assert face.mesh468.shape == (468, 3) and face.ibug68.shape == (68, 2) and face.sparse60.shape == (60, 2)
    assert face.presence > 0.9


def _first_frame(clip):
    from stream_cari.io.sources import open_source

    with open_source(clip) as source:
        return next(iter(source)).image


def _covers(face: FaceBox, x: float, y: float) -> bool:
    return face.x <= x <= face.x + face.width and face.y <= y <= face.y + face.height


def test_a_small_face_in_a_large_frame_is_found_by_the_full_range_model(astronaut_clip):
    from stream_cari.vision.detect import SHORT_RANGE, BlazeFaceDetector, FaceDetector

    portrait = _first_frame(astronaut_clip)[100:320, 170:390]  # face box about 131 of these 220 px
    canvas = np.full((1280, 1280, 3), 90, np.uint8)
    canvas[900:1120, 1000:1220] = portrait  # a face of about 10 % of the frame's side
    assert BlazeFaceDetector(model=SHORT_RANGE).detect(canvas) == []  # too small for short range
    found = FaceDetector().detect(canvas)
    assert len(found) == 1 and _covers(found[0], 1110, 1010)
    # Refined by the short-range model in a crop: a face-sized box with both eyes inside it.
    assert 100 < found[0].width < 180 and found[0].keypoints.shape == (6, 2)
    assert all(_covers(found[0], *point) for point in found[0].keypoints[:2])


def test_video_runs_the_slow_haar_fallback_once_a_second_while_no_face_is_found(astronaut_clip, monkeypatch):
    from stream_cari.vision.detect import FULL_RANGE_INTERVAL, HAAR_FALLBACK_INTERVAL, FaceDetector, HaarDetector

    haar_runs, far_runs = [], []
    real_haar = HaarDetector.detect

    def counted(self, image):
        haar_runs.append(image.shape)
        return real_haar(self, image)

    monkeypatch.setattr(HaarDetector, "detect", counted)
    detector = FaceDetector()
    real_far = detector._far.detect
    detector._far.detect = lambda image: far_runs.append(1) or real_far(image)
    empty = np.full((240, 320, 3), 128, np.uint8)
    misses = 2 * HAAR_FALLBACK_INTERVAL + 1
    for _ in range(misses):
        assert detector.detect(empty) == []
        if detector._haar_pending is not None:
            detector._haar_pending.result()  # counted before the next frame: the count is the test's
    assert len(haar_runs) == 3, "the first frame of each run of misses, then every interval"
    assert len(far_runs) == -(-misses // FULL_RANGE_INTERVAL), "full range on one miss in FULL_RANGE_INTERVAL"
    assert detector.detect(_first_frame(astronaut_clip)), "BlazeFace finds the face and ends the run"
    detector.detect(empty)
    detector._haar_pending.result()
    assert len(haar_runs) == 4, "a new run of misses starts with the fallback"
    for _ in range(3):
        detector.detect(empty, thorough=True)
    assert len(haar_runs) == 7, "a still image always gets it, in the call"


def test_the_video_fallback_runs_beside_the_video_and_its_faces_come_with_a_later_frame(monkeypatch):
    import threading

    from stream_cari.types import FaceBox
    from stream_cari.vision.detect import FaceDetector, HaarDetector

    release = threading.Event()
    box = FaceBox(10.0, 20.0, 30.0, 30.0, 0.5)

    def slow(self, image):
        release.wait(5.0)
        return [box]

    monkeypatch.setattr(HaarDetector, "detect", slow)
    detector = FaceDetector()
    empty = np.full((240, 320, 3), 128, np.uint8)
    assert detector.detect(empty) == [], "the call does not wait for the cascade"
    assert detector.detect(empty) == []
    release.set()
    detector._haar_pending.result()
    assert detector.detect(empty) == [box], "the finished run's faces come with the next frame"
    assert detector.detect(empty) == [], "once"


def test_thorough_detection_finds_every_manually_annotated_face(shared):
    from benchmarks.common import annotated_faces, detection_for
    from stream_cari.vision.detect import FaceDetector

    faces = annotated_faces()
    if not faces:
        pytest.skip(f"no annotated faces under {shared / 'faces'}")
    detector = FaceDetector()
    plain = sum(detection_for(face, detector.detect(face.image)) is not None for face in faces)
    thorough = [detection_for(face, detector.detect(face.image, thorough=True)) is not None for face in faces]
    assert all(found for found, face in zip(thorough, faces) if face.manual)
    # Group photos: the small faces beside the largest one are found too.
    assert sum(thorough) >= plain + 10


def test_a_rejected_full_range_face_is_passed_over_for_a_while(astronaut_clip, monkeypatch):
    from stream_cari.vision.detect import FULL_RANGE_INTERVAL, REJECTED_FOR_FRAMES, FaceDetector, HaarDetector

    # The background cascade's own schedule is tested above; here it finds nothing.
    monkeypatch.setattr(HaarDetector, "detect", lambda self, image: [])
    portrait = _first_frame(astronaut_clip)[100:320, 170:390]
    canvas = np.full((1280, 1280, 3), 90, np.uint8)
    canvas[900:1120, 1000:1220] = portrait  # found by the full-range model only
    detector = FaceDetector()
    refinements = []
    real_refine = detector._refine
    detector._refine = lambda image, face: refinements.append(face) or real_refine(image, face)
    [face] = detector.detect(canvas)
    detector.reject(face)
    results = [detector.detect(canvas) for _ in range(REJECTED_FOR_FRAMES - 1)]
    assert results == [[]] * (REJECTED_FOR_FRAMES - 1) and len(refinements) == 1, "passed over, not refined"
    found_again = [detector.detect(canvas) for _ in range(FULL_RANGE_INTERVAL)]
    assert any(found_again), "tried again once the rejection is old"
    detector.reject(face)
    assert detector.detect(canvas, thorough=True), "a still image's thorough search ignores rejections"
    detector.reset()
    assert detector.detect(canvas), "a new video forgets them"


def test_the_tracker_rejects_a_detection_the_landmark_network_finds_no_face_in():
    from stream_cari.vision.detect import FaceDetector
    from stream_cari.vision.tracking import FaceTracker

    false_positive = FaceBox(200.0, 150.0, 120.0, 120.0, 0.9)

    class SeesAFaceInGrey(FaceDetector):
        """A real detector that also reports a face on a blank frame, as a false detection would."""

        def detect(self, image_bgr, thorough=False):
            found = super().detect(image_bgr, thorough)
            return found or [false_positive]

    detector = SeesAFaceInGrey()
    tracker = FaceTracker(detector=detector)
    result = tracker.track(np.full((480, 640, 3), 128, np.uint8))
    assert result.face is None and result.reason.startswith("face lost")
    assert detector._was_rejected(false_positive)
