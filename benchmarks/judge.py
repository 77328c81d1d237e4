"""An independent judge of pictures: dlib's face detector, 68-point predictor and face descriptor.

None of it is part of the pipeline (which runs MediaPipe's networks), so a
measure it gives cannot be flattered by the project's own tracking. dlib comes
from the benchmark extra (``pip install -e '.[bench]'``: ``dlib-bin`` and
``face-recognition-models``), never from the package's dependencies.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from stream_cari.model.layouts import IBUG_LEFT_EYE_OUTER, IBUG_RIGHT_EYE_OUTER

INSTALL_HINT = "pip install -e '.[bench]' (dlib-bin and face-recognition-models)"
#: dlib's own threshold: descriptors of one person are closer than this.
SAME_PERSON_DISTANCE = 0.6
#: Upsampling of the detector: faces of 40 pixels and up at 640×480 are found at 1.
DETECTOR_UPSAMPLE = 1


@dataclass(frozen=True)
class JudgedFace:
    """What the judge sees of one face.

    Attributes
    ----------
    box : (int, int, int, int)
        x0, y0, x1, y1 of the detection, pixels.
    points : ndarray, shape (68, 2), float64
        iBUG-68 points, pixels.
    descriptor : ndarray, shape (128,), float64
        dlib's face descriptor (ResNet), for identity distances.
    """

    box: tuple[int, int, int, int]
    points: np.ndarray
    descriptor: np.ndarray

    @property
    def eye_distance(self) -> float:
        """Outer-eye-corner distance (points 36 and 45), pixels: the unit of landmark errors."""
        return float(np.linalg.norm(self.points[IBUG_RIGHT_EYE_OUTER] - self.points[IBUG_LEFT_EYE_OUTER]))


class Judge:
    """dlib's models, loaded once.

    Raises
    ------
    ImportError
        When the benchmark extra is not installed (the message says how).
    """

    def __init__(self) -> None:
        try:
            import dlib
            import face_recognition_models
        except ImportError as exc:
            raise ImportError(f"the independent judge needs dlib: {INSTALL_HINT}") from exc
        self._dlib = dlib
        self._detector = dlib.get_frontal_face_detector()
        self._predictor = dlib.shape_predictor(face_recognition_models.pose_predictor_model_location())
        self._encoder = dlib.face_recognition_model_v1(face_recognition_models.face_recognition_model_location())

    def boxes(self, image_bgr: np.ndarray) -> list[tuple[int, int, int, int]]:
        """Every face dlib's detector finds.

        Parameters
        ----------
        image_bgr : ndarray, shape (H, W, 3), uint8
            A BGR picture.

        Returns
        -------
        list of (x0, y0, x1, y1)
            The faces' boxes, pixels; empty when it finds none.
        """
        rgb = np.ascontiguousarray(image_bgr[..., ::-1])
        return [(b.left(), b.top(), b.right(), b.bottom()) for b in self._detector(rgb, DETECTOR_UPSAMPLE)]

    def detect(self, image_bgr: np.ndarray, covering: tuple[float, float] | None = None
               ) -> tuple[int, int, int, int] | None:
        """The largest face's box.

        Parameters
        ----------
        image_bgr : ndarray, shape (H, W, 3), uint8
            A BGR picture.
        covering : (x, y), optional
            Pixels: only the faces whose box holds this point count (:func:`largest_box`).

        Returns
        -------
        (x0, y0, x1, y1) or None
            None when no face counts.
        """
        return largest_box(self.boxes(image_bgr), covering)

    def face(self, image_bgr: np.ndarray, box: tuple[int, int, int, int] | None = None) -> JudgedFace | None:
        """The judge's points and descriptor of the face in ``box`` (detected when None), or None."""
        box = box if box is not None else self.detect(image_bgr)
        if box is None:
            return None
        rgb = np.ascontiguousarray(image_bgr[..., ::-1])
        rectangle = self._dlib.rectangle(*box)
        shape = self._predictor(rgb, rectangle)
        points = np.array([[shape.part(i).x, shape.part(i).y] for i in range(68)], np.float64)
        descriptor = np.array(self._encoder.compute_face_descriptor(rgb, shape), np.float64)
        return JudgedFace(box, points, descriptor)

    @cached_property
    def version(self) -> str:
        return str(self._dlib.__version__)


def largest_box(boxes: list[tuple[int, int, int, int]], covering: tuple[float, float] | None = None
                ) -> tuple[int, int, int, int] | None:
    """The largest of ``boxes``, or of those that hold the point ``covering``.

    Parameters
    ----------
    boxes : list of (x0, y0, x1, y1)
        Face boxes, pixels.
    covering : (x, y), optional
        Pixels: only boxes with x0 ≤ x ≤ x1 and y0 ≤ y ≤ y1 count, so that in a picture of several
        people the face judged is the one meant.

    Returns
    -------
    (x0, y0, x1, y1) or None
        None when no box counts.
    """
    if covering is not None:
        x, y = covering
        boxes = [box for box in boxes if box[0] <= x <= box[2] and box[1] <= y <= box[3]]
    return max(boxes, key=lambda box: (box[2] - box[0]) * (box[3] - box[1]), default=None)


def descriptor_distance(a: JudgedFace, b: JudgedFace) -> float:
    """Euclidean distance of two face descriptors (dlib: below 0.6 is the same person)."""
    return float(np.linalg.norm(a.descriptor - b.descriptor))


def scaled_box(box: tuple[int, int, int, int], factor: float, size: tuple[int, int]) -> tuple[int, int, int, int]:
    """``box`` (x0, y0, x1, y1) scaled about its centre by ``factor``, clipped to ``size`` = (width, height)."""
    x0, y0, x1, y1 = box
    cx, cy, half_w, half_h = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * factor / 2, (y1 - y0) * factor / 2
    width, height = size
    return (max(int(cx - half_w), 0), max(int(cy - half_h), 0), min(int(np.ceil(cx + half_w)), width),
            min(int(np.ceil(cy + half_h)), height))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio of two uint8 pictures, dB (inf when equal)."""
    error = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if error == 0 else float(10.0 * np.log10(255.0 ** 2 / error))


def face_hull_mask(points: np.ndarray, size: tuple[int, int], forehead: float = 0.6) -> np.ndarray:
    """The person's face as a mask of ``size`` = (width, height): the hull of the 68 points with the
    forehead added (the brows raised by ``forehead`` × the brow-to-chin height, up to the hairline)."""
    brows = points[17:27]
    lift = forehead * (points[8, 1] - brows[:, 1].mean())
    outline = np.vstack([points[:17], brows - [0.0, lift]])
    mask = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(outline.astype(np.int32)), 1)
    return mask.astype(bool)
