"""The 468-point face-mesh network (MediaPipe) through ``cv2.dnn``.

The network sees a 192×192 crop in which the face is upright (eyes level) and
fills about two thirds of the width. :class:`FaceRoi` describes that crop in
the image; the tracker derives the next frame's crop from this frame's points.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stream_cari import assets

MESH_INPUT_SIZE = 192
MESH_POINT_COUNT = 468
#: Subject's right and left outer eye corners in the mesh (iBUG 36 and 45);
#: they define the roll of the next crop, as in MediaPipe's face_landmarks_to_roi.
MESH_RIGHT_EYE_CORNER = 33
MESH_LEFT_EYE_CORNER = 263


def use_one_opencv_thread() -> None:
    """Run OpenCV's own work (the networks, colour conversions) on the calling thread only.

    OpenCV's thread pool splits a 192×192 network's layers over both cores and
    waits for them; when the software rasteriser and the encoder already keep
    the other core busy, that synchronisation costs more than it gives
    (README, "Speed"). Process-wide: for jobs that render.
    """
    cv2.setNumThreads(1)


@dataclass(frozen=True)
class FaceRoi:
    """A square, rotated crop of the image.

    Attributes
    ----------
    centre_x, centre_y : float
        Centre in image pixels.
    size : float
        Side length in image pixels.
    angle_rad : float
        Roll of the face: the angle of the subject's right-to-left eye vector
        measured from the image's +x axis towards +y (clockwise on screen).
        The crop is rotated by ``-angle_rad`` so the eyes are level in it.
    """

    centre_x: float
    centre_y: float
    size: float
    angle_rad: float

    def image_to_crop(self, crop_size: int) -> np.ndarray:
        """2×3 affine matrix from image pixels to crop pixels, float64."""
        cos, sin = np.cos(self.angle_rad), np.sin(self.angle_rad)
        scale = crop_size / self.size
        # Rotation by -angle: [[cos, sin], [-sin, cos]].
        linear = scale * np.array([[cos, sin], [-sin, cos]])
        offset = crop_size / 2.0 - linear @ np.array([self.centre_x, self.centre_y])
        return np.hstack([linear, offset[:, None]])

    @staticmethod
    def around(points_xy: np.ndarray, angle_rad: float, scale: float) -> "FaceRoi":
        """The crop ``scale`` times the size of the points' box in the upright frame.

        Parameters
        ----------
        points_xy : ndarray, shape (N, 2)
            Image pixels.
        angle_rad : float
            Face roll (see class docstring).
        scale : float
            Crop side over the longer side of the points' upright bounding box.
        """
        cos, sin = np.cos(angle_rad), np.sin(angle_rad)
        to_upright = np.array([[cos, sin], [-sin, cos]])
        upright = points_xy @ to_upright.T
        low, high = upright.min(axis=0), upright.max(axis=0)
        centre = to_upright.T @ ((low + high) / 2.0)
        side = float(np.max(high - low)) * scale
        return FaceRoi(float(centre[0]), float(centre[1]), side, float(angle_rad))


def eye_line_angle(right_eye_xy: np.ndarray, left_eye_xy: np.ndarray) -> float:
    """Roll angle (see :class:`FaceRoi`) of the subject's right-to-left eye vector."""
    delta = np.asarray(left_eye_xy, np.float64) - np.asarray(right_eye_xy, np.float64)
    return float(np.arctan2(delta[1], delta[0]))


class FaceMeshNetwork:
    """Runs the face-mesh network on one crop.

    Parameters
    ----------
    model_path : path, optional
        The ``face_landmark.tflite`` file; default from :mod:`stream_cari.assets`.
    """

    def __init__(self, model_path=None) -> None:
        path = model_path or assets.network_path(assets.LANDMARK_NETWORK)
        self._net = cv2.dnn.readNetFromTFLite(str(path))
        self._outputs = list(self._net.getUnconnectedOutLayersNames())
        # The first forward allocates the network's buffers, which makes it slower than the next: done
        # here, not on the first frame.
        self._net.setInput(np.zeros((1, 3, MESH_INPUT_SIZE, MESH_INPUT_SIZE), np.float32))
        self._net.forward(self._outputs)

    def run(self, image_bgr: np.ndarray, roi: FaceRoi) -> tuple[np.ndarray, float]:
        """Landmarks of the face inside ``roi``.

        Parameters
        ----------
        image_bgr : ndarray, shape (H, W, 3), uint8
        roi : FaceRoi

        Returns
        -------
        points : ndarray, shape (468, 3), float32
            x, y in image pixels; z relative depth in the same pixel scale.
        presence : float
            Probability in [0, 1] that the crop holds a face.
        """
        to_crop = roi.image_to_crop(MESH_INPUT_SIZE)
        crop = cv2.warpAffine(image_bgr, to_crop, (MESH_INPUT_SIZE, MESH_INPUT_SIZE),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        blob = cv2.dnn.blobFromImage(crop, scalefactor=1.0 / 255.0, swapRB=True)
        self._net.setInput(blob)
        outputs = self._net.forward(self._outputs)
        mesh_out = next(o for o in outputs if o.size == MESH_POINT_COUNT * 3)
        flag_out = next(o for o in outputs if o.size == 1)
        crop_points = mesh_out.reshape(MESH_POINT_COUNT, 3).astype(np.float64)
        linear, offset = to_crop[:, :2], to_crop[:, 2]
        xy = (crop_points[:, :2] - offset) @ np.linalg.inv(linear).T
        z = crop_points[:, 2] * (roi.size / MESH_INPUT_SIZE)
        presence = float(1.0 / (1.0 + np.exp(-np.clip(float(flag_out.ravel()[0]), -50.0, 50.0))))
        return np.column_stack([xy, z]).astype(np.float32), presence
