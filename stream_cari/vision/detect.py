"""Face detectors: MediaPipe BlazeFace (short range) through ``cv2.dnn``, and Haar.

BlazeFace predicts, for each of 896 fixed anchors, a score and a box with six
key points relative to the anchor, on a 128×128 input. We letterbox the frame
into that square (keeping the aspect ratio), decode the anchors, and merge
overlapping boxes by score-weighted averaging as MediaPipe does ("weighted
non-maximum suppression"), which is steadier than keeping only the best box.
"""

from __future__ import annotations

import cv2
import numpy as np

from stream_cari import assets
from stream_cari.config import DetectorConfig
from stream_cari.types import FaceBox

BLAZEFACE_INPUT_SIZE = 128
#: Anchor grid of the short-range model (MediaPipe's SsdAnchorsCalculator with
#: strides 8, 16, 16, 16 on a 128 input): feature-map size and anchors per cell.
BLAZEFACE_ANCHOR_LAYERS = ((16, 2), (8, 6))
#: Raw scores are clipped before the sigmoid, as MediaPipe does.
BLAZEFACE_SCORE_CLIP = 100.0
BLAZEFACE_KEYPOINTS = 6

#: Haar cascade settings: scale step and neighbours are OpenCV's usual values;
#: the minimum size ignores specks far below the landmark network's resolution.
HAAR_CASCADE = "haarcascade_frontalface_default.xml"
HAAR_SCALE_FACTOR = 1.1
HAAR_MIN_NEIGHBOURS = 5
HAAR_MIN_SIZE_FRACTION = 0.05
#: The Haar cascade has no probability; its boxes are reported with this score.
HAAR_SCORE = 0.5


def blazeface_anchors() -> np.ndarray:
    """Anchor centres of the short-range model, shape (896, 2), float32, in [0, 1]."""
    centres = []
    for size, per_cell in BLAZEFACE_ANCHOR_LAYERS:
        ys, xs = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
        grid = np.stack([(xs + 0.5) / size, (ys + 0.5) / size], axis=-1).reshape(-1, 2)
        centres.append(np.repeat(grid, per_cell, axis=0))
    return np.concatenate(centres).astype(np.float32)


def decode_blazeface(regressors: np.ndarray, logits: np.ndarray, anchors: np.ndarray,
                     min_score: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode raw BlazeFace outputs into boxes in the network's unit square.

    Parameters
    ----------
    regressors : ndarray, shape (896, 16), float32
        Per anchor: centre offset x, y, width, height, then 6 key points (x, y),
        in input pixels (128 per unit).
    logits : ndarray, shape (896,), float32
    anchors : ndarray, shape (896, 2), float32
    min_score : float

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
    raw = regressors[keep] / BLAZEFACE_INPUT_SIZE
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
    """MediaPipe's short-range BlazeFace run by ``cv2.dnn``.

    Parameters
    ----------
    config : DetectorConfig
    model_path : path, optional
        The ``.tflite`` file; default from :mod:`stream_cari.assets`.
    """

    def __init__(self, config: DetectorConfig = DetectorConfig(), model_path=None) -> None:
        self.config = config
        path = model_path or assets.network_path(assets.DETECTOR_NETWORK)
        self._net = cv2.dnn.readNetFromTFLite(str(path))
        self._outputs = ["regressors", "classificators"]
        self._anchors = blazeface_anchors()

    def detect(self, image_bgr: np.ndarray) -> list[FaceBox]:
        """All faces in a BGR uint8 image, best score first, in image pixels."""
        height, width = image_bgr.shape[:2]
        side = max(height, width)
        # Letterbox: pad to a square so the network sees undistorted faces.
        pad_x, pad_y = (side - width) / 2.0, (side - height) / 2.0
        square = cv2.copyMakeBorder(image_bgr, int(pad_y), side - height - int(pad_y),
                                    int(pad_x), side - width - int(pad_x),
                                    cv2.BORDER_CONSTANT, value=(0, 0, 0))
        blob = cv2.dnn.blobFromImage(square, scalefactor=2.0 / 255.0,
                                     size=(BLAZEFACE_INPUT_SIZE, BLAZEFACE_INPUT_SIZE),
                                     mean=(127.5, 127.5, 127.5), swapRB=True)
        self._net.setInput(blob)
        regressors, logits = self._net.forward(self._outputs)
        boxes, keypoints, scores = decode_blazeface(
            regressors.reshape(-1, 16), logits.reshape(-1), self._anchors, self.config.min_score)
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


class FaceDetector:
    """The configured detector, with Haar as the fallback when BlazeFace finds nothing."""

    def __init__(self, config: DetectorConfig = DetectorConfig()) -> None:
        self.config = config
        self._haar = HaarDetector(config)
        self._blazeface = BlazeFaceDetector(config) if config.kind == "blazeface" else None

    def detect(self, image_bgr: np.ndarray) -> list[FaceBox]:
        """All faces found, ordered for :func:`choose_face`."""
        if self._blazeface is not None:
            faces = self._blazeface.detect(image_bgr)
            if faces:
                return faces
        return self._haar.detect(image_bgr)


def choose_face(faces: list[FaceBox], face_index: int | None) -> FaceBox | None:
    """The face to track: the largest, or the ``face_index``-th from the left."""
    if not faces:
        return None
    if face_index is None:
        return max(faces, key=lambda face: face.area)
    by_position = sorted(faces, key=lambda face: face.x)
    return by_position[face_index] if face_index < len(by_position) else None
