"""Face tracking: detect once, then follow the landmarks from frame to frame.

As in MediaPipe's face-mesh graph, the detector runs only when there is no
track; afterwards each frame's crop comes from the previous frame's landmarks,
and the track is dropped when the network's face-presence score falls below
the threshold.

The network's points depend a little on where its crop lies, and the crop on
the last points: fed back frame after frame, a still face's points wander
with its crop (``benchmarks/tracking_jitter.py`` measures it). So the crop is
held while the face stays inside it, and dragged along at the hold's edge once
the points' crop is off it by more than ``ROI_HOLD_SHIFT`` or
``ROI_HOLD_SCALE`` of its size or ``ROI_HOLD_ANGLE_DEG`` of roll (snapped to
the points' crop instead, it would move in steps and the points jump with
each). A fresh track refines the detector's loose crop until it settles (at
most ``TrackerConfig.settle_passes`` passes), so that the first frame's points
are where the later ones will be rather than a crop's correction off them; a
still keeps the single refinement it had.
"""

from __future__ import annotations

import numpy as np

from stream_cari.config import DetectorConfig, TrackerConfig
from stream_cari.model.layouts import LandmarkLayout
from stream_cari.timings import FrameTimings
from stream_cari.types import FaceBox, FaceResult, TrackedFace
from stream_cari.vision.detect import FaceDetector, choose_face
from stream_cari.vision.landmarks import (
    MESH_LEFT_EYE_CORNER,
    MESH_RIGHT_EYE_CORNER,
    FaceMeshNetwork,
    FaceRoi,
    eye_line_angle,
)

#: The detector's box is tight around eyes, nose and mouth; MediaPipe enlarges
#: it by this factor for the landmark crop.
DETECTION_ROI_SCALE = 1.5
#: The crop is held until the points' own crop is off it by this share of its size (centre), this
#: relative size, or this roll. Half a percent holds a noisy still picture's points still (a third of
#: their wander without the hold) and puts moving points only a fraction of a pixel further from
#: the truth (``benchmarks/tracking_jitter.py``: jitter and tracking error).
ROI_HOLD_SHIFT = 0.005
ROI_HOLD_SCALE = 0.005
ROI_HOLD_ANGLE_DEG = 1.0
#: A still is refined once (``TrackerConfig.settle_passes``), not settled as a track is: the landmark
#: map was fitted on such crops, and the manually annotated stills come out closer so
#: (``benchmarks/landmark_accuracy.py``): the settled crop is the tracked frames' own, not the most
#: accurate one.
STILL_SETTLE_PASSES = 1


def roi_from_detection(face: FaceBox) -> FaceRoi:
    """The landmark network's crop for a fresh detection."""
    if len(face.keypoints) >= 2:
        angle = eye_line_angle(face.keypoints[0], face.keypoints[1])
    else:
        angle = 0.0
    return FaceRoi(*face.centre, max(face.width, face.height) * DETECTION_ROI_SCALE, angle)


def roi_from_mesh(mesh_xy: np.ndarray, scale: float) -> FaceRoi:
    """The next crop from this frame's mesh points (image pixels, shape (468, 2))."""
    angle = eye_line_angle(mesh_xy[MESH_RIGHT_EYE_CORNER], mesh_xy[MESH_LEFT_EYE_CORNER])
    return FaceRoi.around(mesh_xy, angle, scale)


def _roll_between(held: FaceRoi, proposed: FaceRoi) -> float:
    """``proposed``'s roll less ``held``'s, wrapped to [−π, π), radians."""
    return (proposed.angle_rad - held.angle_rad + np.pi) % (2.0 * np.pi) - np.pi


def roi_moved(held: FaceRoi, proposed: FaceRoi) -> bool:
    """Whether the points' crop ``proposed`` is off the ``held`` one by more than the hold allows."""
    shift = np.hypot(proposed.centre_x - held.centre_x, proposed.centre_y - held.centre_y) / held.size
    return bool(shift > ROI_HOLD_SHIFT or abs(proposed.size / held.size - 1.0) > ROI_HOLD_SCALE
                or abs(_roll_between(held, proposed)) > np.radians(ROI_HOLD_ANGLE_DEG))


def follow_roi(held: FaceRoi, proposed: FaceRoi) -> FaceRoi:
    """The held crop moved just enough towards ``proposed`` to bring it back to the hold's edge.

    A crop that snapped to each proposal once it was off by the hold would move in steps, and the
    points jump with it; one dragged along at the hold's edge moves as smoothly as the face.
    """
    centre = np.array([held.centre_x, held.centre_y])
    shift = np.array([proposed.centre_x, proposed.centre_y]) - centre
    distance = float(np.hypot(*shift))
    reach = ROI_HOLD_SHIFT * held.size
    if distance > reach:
        centre = centre + shift * (1.0 - reach / distance)
    ratio = np.clip(proposed.size / held.size, 1.0 - ROI_HOLD_SCALE, 1.0 + ROI_HOLD_SCALE)
    limit = np.radians(ROI_HOLD_ANGLE_DEG)
    angle = proposed.angle_rad - float(np.clip(_roll_between(held, proposed), -limit, limit))
    return FaceRoi(float(centre[0]), float(centre[1]), proposed.size / float(ratio), angle)


def box_around(points_xy: np.ndarray, score: float) -> FaceBox:
    """Axis-aligned box of points (image pixels)."""
    low, high = points_xy.min(axis=0), points_xy.max(axis=0)
    return FaceBox(float(low[0]), float(low[1]), float(high[0] - low[0]),
                   float(high[1] - low[1]), float(score))


class FaceTracker:
    """Follows one face through a video (or finds it in a still).

    Parameters
    ----------
    detector_config, tracker_config : configs
    detector, mesh_network, layout : optional prebuilt parts (shared between
        trackers to load each network once).
    """

    def __init__(self, detector_config: DetectorConfig = DetectorConfig(),
                 tracker_config: TrackerConfig = TrackerConfig(),
                 detector: FaceDetector | None = None,
                 mesh_network: FaceMeshNetwork | None = None,
                 layout: LandmarkLayout | None = None) -> None:
        self.detector_config = detector_config
        self.tracker_config = tracker_config
        self.detector = detector or FaceDetector(detector_config)
        self.mesh_network = mesh_network or FaceMeshNetwork()
        self.layout = layout or LandmarkLayout.load()
        self._roi: FaceRoi | None = None
        self._track_id = -1
        self.detections_run = 0

    def reset(self) -> None:
        """Forget the current track; the next frame runs the detector (with its Haar fallback)."""
        self._roi = None
        self.detector.reset()

    def track(self, image_bgr: np.ndarray, timings: FrameTimings | None = None) -> FaceResult:
        """Landmarks in the next video frame (BGR uint8, shape (H, W, 3)); the detector's and the
        landmark network's milliseconds into ``timings`` as ``detect`` and ``landmarks``, when they ran."""
        timings = FrameTimings() if timings is None else timings
        if self._roi is not None:
            return self._follow(image_bgr, timings, detected=False)
        return self._detect_and_start(image_bgr, timings, self.detector_config.thorough,
                                      self.tracker_config.settle_passes)

    def _detect_and_start(self, image_bgr: np.ndarray, timings: FrameTimings, thorough: bool,
                          settle_passes: int) -> FaceResult:
        with timings.stage("detect"):
            face = self._detect(image_bgr, thorough)
        if face is None:
            return FaceResult(None, True, "no face detected")
        result = self.start_from(image_bgr, face, settle_passes, timings)
        if result.face is None:
            # The landmark network saw no face there: the detector passes it over for a while.
            self.detector.reject(face)
        return result

    def _detect(self, image_bgr: np.ndarray, thorough: bool) -> FaceBox | None:
        self.detections_run += 1
        faces = self.detector.detect(image_bgr, thorough)
        return choose_face(faces, self.detector_config.face_index)

    def start_from(self, image_bgr: np.ndarray, face: FaceBox, settle_passes: int | None = None,
                   timings: FrameTimings | None = None) -> FaceResult:
        """Start a new track on a given detection, its crop refined for up to ``settle_passes`` passes
        (default ``TrackerConfig.settle_passes``; ``STILL_SETTLE_PASSES`` for a still)."""
        settle_passes = self.tracker_config.settle_passes if settle_passes is None else settle_passes
        self._track_id += 1
        self._roi = roi_from_detection(face)
        return self._follow(image_bgr, FrameTimings() if timings is None else timings, detected=True,
                            settle_passes=settle_passes)

    def _follow(self, image_bgr: np.ndarray, timings: FrameTimings, detected: bool,
                settle_passes: int = 0) -> FaceResult:
        with timings.stage("landmarks"):
            return self._landmarks(image_bgr, detected, settle_passes)

    def _landmarks(self, image_bgr: np.ndarray, detected: bool, settle_passes: int) -> FaceResult:
        mesh, presence = self.mesh_network.run(image_bgr, self._roi)
        if presence < self.tracker_config.presence_threshold:
            self._roi = None
            return FaceResult(None, detected, f"face lost (presence {presence:.2f})")
        proposed = roi_from_mesh(mesh[:, :2], self.tracker_config.roi_scale)
        if detected:
            # A detection crop is loose and only roughly upright: passes on the crop the landmarks give
            # until it settles, so a fresh track starts where it will stay.
            for _ in range(settle_passes):
                self._roi = proposed
                mesh, presence = self.mesh_network.run(image_bgr, self._roi)
                proposed = roi_from_mesh(mesh[:, :2], self.tracker_config.roi_scale)
                if not roi_moved(self._roi, proposed):
                    break
        if roi_moved(self._roi, proposed):
            self._roi = follow_roi(self._roi, proposed)
        ibug68 = self.layout.ibug68(mesh)
        face = TrackedFace(
            mesh468=mesh,
            ibug68=ibug68,
            sparse60=self.layout.sparse60(ibug68),
            box=box_around(ibug68, presence),
            presence=presence,
            track_id=self._track_id,
        )
        return FaceResult(face, detected)

    def find(self, image_bgr: np.ndarray, timings: FrameTimings | None = None) -> FaceResult:
        """Landmarks in a still image: a thorough detection, then refinement."""
        self.reset()
        return self._detect_and_start(image_bgr, FrameTimings() if timings is None else timings, thorough=True,
                                      settle_passes=STILL_SETTLE_PASSES)
