"""Face detectors: MediaPipe BlazeFace through ``cv2.dnn``, and Haar.

BlazeFace predicts, for each of a fixed set of anchors, a score and a box with
six key points relative to the anchor, on a square input. We letterbox the
frame into that square (keeping the aspect ratio), decode the anchors, and
merge overlapping boxes by score-weighted averaging as MediaPipe does
("weighted non-maximum suppression"), which is steadier than keeping only the
best box.

Two BlazeFace models ship with the networks: the short-range one (128×128,
faces filling a fair part of the frame: webcams, selfies) runs first; the
full-range one (192×192, faces down to a few percent of the frame: group
photos, a person across a room) runs in video only when it finds nothing,
because it costs about three times as much, and on still images always. Haar
is the last resort.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from stream_cari import assets
from stream_cari.config import DetectorConfig
from stream_cari.threads import lower_current_thread_priority
from stream_cari.types import FaceBox


@dataclass(frozen=True)
class BlazeFaceModel:
    """One BlazeFace variant: its file, input side and anchor grid.

    Attributes
    ----------
    file_name : str
        The ``.tflite`` file among the networks.
    input_size : int
        Side of the square input in pixels; regressors are in these pixels.
    anchor_layers : tuple of (int, int)
        Per feature map: its side in cells and the anchors per cell
        (MediaPipe's SsdAnchorsCalculator with unit anchor sizes).
    """

    file_name: str
    input_size: int
    anchor_layers: tuple[tuple[int, int], ...]


#: Strides 8, 16, 16, 16 on a 128 input.
SHORT_RANGE = BlazeFaceModel(assets.DETECTOR_NETWORK, 128, ((16, 2), (8, 6)))
#: One stride-4 layer on a 192 input.
FULL_RANGE = BlazeFaceModel(assets.FAR_DETECTOR_NETWORK, 192, ((48, 1),))
#: Raw scores are clipped before the sigmoid, as MediaPipe does.
BLAZEFACE_SCORE_CLIP = 100.0
BLAZEFACE_KEYPOINTS = 6
BLAZEFACE_REGRESSORS = 4 + 2 * BLAZEFACE_KEYPOINTS

#: Haar cascade settings: scale step and neighbours are OpenCV's usual values;
#: the minimum size ignores specks far below the landmark network's resolution.
HAAR_CASCADE = "haarcascade_frontalface_default.xml"
HAAR_SCALE_FACTOR = 1.1
HAAR_MIN_NEIGHBOURS = 5
HAAR_MIN_SIZE_FRACTION = 0.05
#: The Haar cascade has no probability; its boxes are reported with this score.
HAAR_SCORE = 0.5


def blazeface_anchors(model: BlazeFaceModel = SHORT_RANGE) -> np.ndarray:
    """Anchor centres, shape (A, 2), float32, in [0, 1]: 896 short-range, 2304 full-range."""
    centres = []
    for size, per_cell in model.anchor_layers:
        ys, xs = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
        grid = np.stack([(xs + 0.5) / size, (ys + 0.5) / size], axis=-1).reshape(-1, 2)
        centres.append(np.repeat(grid, per_cell, axis=0))
    return np.concatenate(centres).astype(np.float32)


def decode_blazeface(regressors: np.ndarray, logits: np.ndarray, anchors: np.ndarray,
                     min_score: float, input_size: int = SHORT_RANGE.input_size,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode raw BlazeFace outputs into boxes in the network's unit square.

    Parameters
    ----------
    regressors : ndarray, shape (A, 16), float32
        Per anchor: centre offset x, y, width, height, then 6 key points (x, y),
        in input pixels (``input_size`` per unit).
    logits : ndarray, shape (A,), float32
    anchors : ndarray, shape (A, 2), float32
    min_score : float
    input_size : int

    Returns
    -------
    boxes : ndarray, shape (N, 4), float32
        ``x0, y0, x1, y1`` in [0, 1] of the network input.
    keypoints : ndarray, shape (N, 6, 2), float32
    scores : ndarray, shape (N,), float32
    """
    clipped = np.clip(logits.astype(np.float64), -BLAZEFACE_SCORE_CLIP, BLAZEFACE_SCORE_CLIP)
    scores = 1.0 / (1.0 + np.exp(-clipped))
    keep = scores >= min_score
    raw = regressors[keep] / input_size
    centre = raw[:, :2] + anchors[keep]
    half = raw[:, 2:4] / 2.0
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    keypoints = raw[:, 4:].reshape(-1, BLAZEFACE_KEYPOINTS, 2) + anchors[keep][:, None, :]
    return boxes.astype(np.float32), keypoints.astype(np.float32), scores[keep].astype(np.float32)


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Intersection over union of one ``x0, y0, x1, y1`` box with each of (N, 4) boxes."""
    top_left = np.maximum(box[:2], boxes[:, :2])
    bottom_right = np.minimum(box[2:], boxes[:, 2:])
    intersection = np.prod(np.clip(bottom_right - top_left, 0.0, None), axis=1)
    area = np.prod(box[2:] - box[:2])
    areas = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    return intersection / np.maximum(area + areas - intersection, 1e-12)


def weighted_nms(boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray,
                 iou_threshold: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Merge overlapping detections by score-weighted averaging.

    Returns
    -------
    list of (box (4,), keypoints (6, 2), score)
        Best first; the score of a merged group is its best member's.
    """
    order = np.argsort(-scores)
    remaining = order
    merged = []
    while remaining.size:
        best = remaining[0]
        overlap = box_iou(boxes[best], boxes[remaining]) > iou_threshold
        group = remaining[overlap]
        weights = scores[group] / scores[group].sum()
        merged.append((
            (boxes[group] * weights[:, None]).sum(axis=0),
            (keypoints[group] * weights[:, None, None]).sum(axis=0),
            float(scores[best]),
        ))
        remaining = remaining[~overlap]
    return merged


class BlazeFaceDetector:
    """One BlazeFace model run by ``cv2.dnn``.

    Parameters
    ----------
    config : DetectorConfig
    model : BlazeFaceModel
        :data:`SHORT_RANGE` (default) or :data:`FULL_RANGE`.
    model_path : path, optional
        The ``.tflite`` file; default from :mod:`stream_cari.assets`.
    """

    def __init__(self, config: DetectorConfig = DetectorConfig(),
                 model: BlazeFaceModel = SHORT_RANGE, model_path=None) -> None:
        self.config = config
        self.model = model
        path = model_path or assets.network_path(model.file_name)
        self._net = cv2.dnn.readNetFromTFLite(str(path))
        self._anchors = blazeface_anchors(model)
        # The two files name their outputs differently; the box regressors are
        # the output with 16 values per anchor, the scores the one with 1.
        self._net.setInput(np.zeros((1, 3, model.input_size, model.input_size), np.float32))
        names = list(self._net.getUnconnectedOutLayersNames())
        widths = [output.shape[-1] for output in self._net.forward(names)]
        self._outputs = [names[widths.index(BLAZEFACE_REGRESSORS)], names[widths.index(1)]]

    def detect(self, image_bgr: np.ndarray) -> list[FaceBox]:
        """All faces in a BGR uint8 image, best score first, in image pixels."""
        height, width = image_bgr.shape[:2]
        side = max(height, width)
        # Letterbox: pad to a square so the network sees undistorted faces.
        pad_x, pad_y = (side - width) / 2.0, (side - height) / 2.0
        square = cv2.copyMakeBorder(image_bgr, int(pad_y), side - height - int(pad_y),
                                    int(pad_x), side - width - int(pad_x),
                                    cv2.BORDER_CONSTANT, value=(0, 0, 0))
        size = self.model.input_size
        blob = cv2.dnn.blobFromImage(square, scalefactor=2.0 / 255.0, size=(size, size),
                                     mean=(127.5, 127.5, 127.5), swapRB=True)
        self._net.setInput(blob)
        regressors, logits = self._net.forward(self._outputs)
        boxes, keypoints, scores = decode_blazeface(
            regressors.reshape(-1, BLAZEFACE_REGRESSORS), logits.reshape(-1), self._anchors,
            self.config.min_score, size)
        offset = np.array([int(pad_x), int(pad_y)], np.float32)
        faces = []
        for box, points, score in weighted_nms(boxes, keypoints, scores, self.config.nms_iou):
            x0, y0 = box[:2] * side - offset
            x1, y1 = box[2:] * side - offset
            faces.append(FaceBox(float(x0), float(y0), float(x1 - x0), float(y1 - y0), score,
                                 (points * side - offset).astype(np.float32)))
        return faces


class HaarDetector:
    """OpenCV's frontal-face Haar cascade (Viola–Jones, the paper's detector)."""

    def __init__(self, config: DetectorConfig = DetectorConfig()) -> None:
        self.config = config
        self._cascade = cv2.CascadeClassifier(cv2.data.haarcascades + HAAR_CASCADE)
        if self._cascade.empty():
            raise FileNotFoundError(f"OpenCV's {HAAR_CASCADE} could not be loaded")

    def detect(self, image_bgr: np.ndarray) -> list[FaceBox]:
        """All faces in a BGR uint8 image, largest first, in image pixels."""
        gray = cv2.equalizeHist(cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY))
        min_side = max(24, int(HAAR_MIN_SIZE_FRACTION * min(gray.shape)))
        found = self._cascade.detectMultiScale(gray, scaleFactor=HAAR_SCALE_FACTOR,
                                               minNeighbors=HAAR_MIN_NEIGHBOURS,
                                               minSize=(min_side, min_side))
        faces = [FaceBox(float(x), float(y), float(w), float(h), HAAR_SCORE) for x, y, w, h in found]
        return sorted(faces, key=lambda face: -face.area)


#: A full-range box is re-detected by the short-range model in a square crop
#: this many times its side, where the face is as large as that model expects.
REFINE_CROP_SCALE = 2.0
#: In video the Haar fallback (a fraction of a second on a 640 × 480 frame, on one core) runs on the
#: first of every this many frames in a row where BlazeFace finds nothing: a face only Haar finds is
#: rare, and finding it a second late beats a few frames a second while nobody is in view.
HAAR_FALLBACK_INTERVAL = 30
#: In video the full-range model (three times the short-range one's cost) runs on one
#: in this many frames in a row where neither model finds a face: a small face that comes into view
#: is found a frame later, and frames with nobody in view cost a third less.
FULL_RANGE_INTERVAL = 2
#: In video a full-range face the landmark network then found no face in (:meth:`FaceDetector.reject`)
#: is passed over on the next this many frames the detector runs on, while the full-range model keeps
#: finding it there (its box's centre inside the rejected box): a false detection (a pattern, a
#: poster) or a face too small to track would cost a refinement and a landmark pass each time it is
#: found, frame after frame while nobody is tracked. A second later it is tried again.
REJECTED_FOR_FRAMES = 30


class FaceDetector:
    """The configured detector: BlazeFace short range, then full range, then Haar.

    In video each stage runs only when the ones before it found nothing: the
    full-range model on one in ``FULL_RANGE_INTERVAL`` of the frames in a row
    without a face, and Haar on one in ``HAAR_FALLBACK_INTERVAL``, on a
    thread of its own, so a video never stalls for it: its faces are returned
    by the first call after it finishes (they are where the face was a few
    frames before, near enough for the landmark network to take over). A
    still image (``thorough=True``) gets both BlazeFace models and Haar, in
    the call, so a small face beside a large one is found too. A full-range
    box on a face of a few dozen pixels is too loose for the landmark network
    (its crop then scores as "no face"), so each one is re-detected by the
    short-range model in a crop around it, which gives a tight box and key
    points. In video, a full-range face the landmark network then found no
    face in (:meth:`reject`) is passed over for the next
    ``REJECTED_FOR_FRAMES`` frames the detector runs on.
    """

    def __init__(self, config: DetectorConfig = DetectorConfig()) -> None:
        self.config = config
        self._near = self._far = None
        if config.kind == "blazeface":
            self._near = BlazeFaceDetector(config, SHORT_RANGE)
            self._far = BlazeFaceDetector(config, FULL_RANGE)
        self._haar = HaarDetector(config)
        # Video's fallback runs on a worker with a cascade of its own (a still image's call may run the
        # other one meanwhile); both are made when first needed.
        self._haar_worker: ThreadPoolExecutor | None = None
        self._background_cascade: HaarDetector | None = None
        self.reset()

    def reset(self) -> None:
        """A new video: its first frame without a BlazeFace face gets the Haar fallback."""
        self._frames_missed = 0
        self._frames_seen = 0
        #: Corners (x0, y0, x1, y1) of rejected full-range faces, with the frame each was rejected on.
        self._rejected: list[tuple[np.ndarray, int]] = []
        # A fallback still running on the last video's frame is left to finish and forgotten.
        self._haar_pending: Future | None = None

    def _background_haar(self, image_bgr: np.ndarray) -> list[FaceBox]:
        """Faces of a finished fallback run (started on an earlier frame), or []; starts one when due."""
        pending = self._haar_pending
        if pending is not None and pending.done():
            self._haar_pending = None
            faces = pending.result()
            if faces:
                self._frames_missed = 0
                return faces
        if self._haar_pending is None and (self._frames_missed - 1) % HAAR_FALLBACK_INTERVAL == 0:
            if self._haar_worker is None:
                # Below the frame's threads: its faces are taken whenever it finishes.
                self._haar_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="stream-cari-haar",
                                                       initializer=lower_current_thread_priority)
                self._background_cascade = HaarDetector(self.config)
            # A copy: the caller may reuse the frame's buffer while the cascade reads it.
            self._haar_pending = self._haar_worker.submit(self._background_cascade.detect, image_bgr.copy())
        return []

    def detect(self, image_bgr: np.ndarray, thorough: bool = False) -> list[FaceBox]:
        """All faces found, ordered for :func:`choose_face`.

        Parameters
        ----------
        image_bgr : ndarray, shape (H, W, 3), uint8
        thorough : bool
            Run the full-range model even when the short-range one found a
            face, and keep its faces that no short-range box already covers.
        """
        self._frames_seen += 1
        if self._near is not None:
            faces = self._near.detect(image_bgr)
            if faces and not thorough:
                self._frames_missed = 0
                return faces
            far_range = thorough or self._frames_missed % FULL_RANGE_INTERVAL == 0
            for far in self._far.detect(image_bgr) if far_range else []:
                if not thorough and self._was_rejected(far):
                    continue
                refined = self._refine(image_bgr, far)
                known = np.array([f.corners for f in faces]).reshape(-1, 4)
                if not faces or box_iou(refined.corners, known).max() <= self.config.nms_iou:
                    faces.append(refined)
            if faces:
                self._frames_missed = 0
                return faces
            self._frames_missed += 1
            if not thorough:
                return self._background_haar(image_bgr)
        return self._haar.detect(image_bgr)

    def reject(self, face: FaceBox) -> None:
        """The landmark network found no face in ``face``, from the last :meth:`detect`.

        On the next ``REJECTED_FOR_FRAMES`` calls a full-range face centred
        inside it is passed over (short-range faces are always returned: a
        face that comes close is found at once).
        """
        self._forget_old_rejections()
        self._rejected.append((face.corners, self._frames_seen))

    def _forget_old_rejections(self) -> None:
        """Keep the rejections of the last REJECTED_FOR_FRAMES frames only (at most one a frame)."""
        self._rejected = [(corners, at) for corners, at in self._rejected
                          if self._frames_seen - at < REJECTED_FOR_FRAMES]

    def _was_rejected(self, face: FaceBox) -> bool:
        """Whether a full-range face is centred inside a face rejected in the last REJECTED_FOR_FRAMES."""
        self._forget_old_rejections()
        centre_x, centre_y = face.centre
        return any(x0 <= centre_x <= x1 and y0 <= centre_y <= y1 for (x0, y0, x1, y1), _ in self._rejected)

    def _refine(self, image_bgr: np.ndarray, face: FaceBox) -> FaceBox:
        """The short-range detection inside a crop around a full-range box, else the box."""
        side = int(round(max(face.width, face.height) * REFINE_CROP_SCALE))
        centre_x, centre_y = face.centre
        left, top = int(round(centre_x - side / 2.0)), int(round(centre_y - side / 2.0))
        shift = np.float32([[1, 0, -left], [0, 1, -top]])
        crop = cv2.warpAffine(image_bgr, shift, (side, side), borderMode=cv2.BORDER_CONSTANT)
        found = self._near.detect(crop)
        if not found:
            return face
        best = found[0]
        return FaceBox(best.x + left, best.y + top, best.width, best.height, best.score,
                       best.keypoints + np.float32([left, top]))


def choose_face(faces: list[FaceBox], face_index: int | None) -> FaceBox | None:
    """The face to track: the largest, or the ``face_index``-th from the left."""
    if not faces:
        return None
    if face_index is None:
        return max(faces, key=lambda face: face.area)
    by_position = sorted(faces, key=lambda face: face.x)
    return by_position[face_index] if face_index < len(by_position) else None
