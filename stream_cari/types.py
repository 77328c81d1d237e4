"""Small frozen records that flow between the stages of one frame.

Coordinate frames used throughout:

* **image pixels** — x to the right, y down, origin at the top-left corner of
  the top-left pixel (OpenCV's convention); a pixel centre is at ``i + 0.5``.
* **mesh depth** — the face-mesh network's relative z, in the same pixel units
  as x and y, smaller towards the camera, zero near the face's centre plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One decoded picture.

    Attributes
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR pixels.
    index : int
        0-based position in the source, counting every decoded frame.
    timestamp_s : float
        Presentation time in seconds; from the container when it has one,
        otherwise from a monotonic clock (camera) or ``index / fps``. Never
        decreases within one source.
    """

    image: np.ndarray
    index: int
    timestamp_s: float

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass(frozen=True)
class FaceBox:
    """A detected face in image pixels.

    Attributes
    ----------
    x, y, width, height : float
        Axis-aligned box, top-left corner and size, image pixels.
    score : float
        Detector confidence in [0, 1].
    keypoints : ndarray, shape (K, 2), float32
        Detector key points in image pixels. BlazeFace gives K = 6 (right eye,
        left eye, nose tip, mouth, right ear, left ear — "right" is the
        subject's right, on the image's left); the Haar cascade gives K = 0.
    """

    x: float
    y: float
    width: float
    height: float
    score: float
    keypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))

    @property
    def area(self) -> float:
        return self.width * self.height

    @property
    def centre(self) -> tuple[float, float]:
        """The box's centre (x, y), image pixels."""
        return self.x + self.width / 2.0, self.y + self.height / 2.0

    @property
    def corners(self) -> np.ndarray:
        """``[x0, y0, x1, y1]``, shape (4,), float64, image pixels (what :func:`stream_cari.vision.detect.box_iou` takes)."""
        return np.array([self.x, self.y, self.x + self.width, self.y + self.height], np.float64)

    def as_list(self) -> list[float]:
        """``[x, y, w, h]`` as plain floats (for JSON)."""
        return [float(self.x), float(self.y), float(self.width), float(self.height)]


@dataclass(frozen=True)
class TrackedFace:
    """Landmarks of one face in one frame.

    Attributes
    ----------
    mesh468 : ndarray, shape (468, 3), float32
        Face-mesh points: x, y in image pixels, z relative depth (see module
        docstring).
    ibug68 : ndarray, shape (68, 2), float32
        iBUG/Multi-PIE 68-point layout in image pixels, derived from the mesh.
    sparse60 : ndarray, shape (60, 2), float32
        The paper's 60-point sparse layout: ``ibug68`` without points 60–67
        (the inner lip), in image pixels.
    box : FaceBox
        Tight box around the landmarks (or the detection that started the track).
    presence : float
        The landmark network's face-presence probability in [0, 1].
    track_id : int
        Changes whenever tracking was lost and a new face was acquired, so
        per-person state (smoothing, identity) knows when to reset.
    """

    mesh468: np.ndarray
    ibug68: np.ndarray
    sparse60: np.ndarray
    box: FaceBox
    presence: float
    track_id: int


@dataclass(frozen=True)
class FaceResult:
    """What the tracker found in one frame: a face, or the reason for none.

    A frame without a face is a normal value, not an exception: ``bool(result)``
    is False and ``reason`` says why ("no face detected", …).

    Attributes
    ----------
    face : TrackedFace or None
    detected : bool
        True when the detector ran on this frame (tracking had been lost).
    reason : str
        Empty when a face was found.
    """

    face: TrackedFace | None
    detected: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.face is not None


@dataclass(frozen=True)
class RenderedFrame:
    """One output frame and what it took.

    Attributes
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR pixels, the input's size.
    index : int
        The input frame's index.
    timestamp_s : float
        The input frame's timestamp.
    has_face : bool
        False when no face was found (the image is then the input, or the last avatar).
    stage_ms : dict of str to float
        Milliseconds per stage for this frame (names as in ``pipeline.STAGES``).
    reason : str
        Why there is no face; empty otherwise.
    detected : bool
        Whether the face detector ran on this frame (a new track, or a search for one).
    """

    image: np.ndarray
    index: int
    timestamp_s: float
    has_face: bool
    stage_ms: dict[str, float] = field(default_factory=dict)
    reason: str = ""
    detected: bool = False


#: Model y points up, image y down.
FLIP_Y = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Pose:
    """A scaled-orthographic camera.

    Attributes
    ----------
    rotation : ndarray, shape (3, 3), float64
        Model space to camera space (x right, y up, z towards the viewer);
        orthonormal, determinant +1.
    translation : ndarray, shape (2,), float64
        Image position (pixels, y down) of the model origin.
    scale : float
        Pixels per centimetre (the weak-perspective scale of the frame).

    Like the dataclass, its arrays are not to be changed in place: the
    projection matrix is computed from them once.
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    def project(self, points: np.ndarray) -> np.ndarray:
        """Image positions of model points; (N, 3) cm → (N, 2) pixels, y down."""
        return np.asarray(points, np.float64) @ self._linear.T + self.translation

    def projection_matrix(self) -> np.ndarray:
        """``s Π R``, shape (2, 3): the linear part of :meth:`project` (read-only)."""
        return self._linear

    @cached_property
    def _linear(self) -> np.ndarray:
        # A fit projects through one pose half a dozen times a frame: s Π R once, then one product each.
        linear = self.scale * FLIP_Y @ self.rotation
        linear.flags.writeable = False
        return linear

    def euler_degrees(self) -> tuple[float, float, float]:
        """Yaw (about y), pitch (about x) and roll (about z), degrees.

        Decomposes ``rotation = Ry(yaw) · Rx(pitch) · Rz(roll)``. A positive yaw
        turns the face towards the subject's left (image right).
        """
        r = self.rotation
        pitch = np.arcsin(np.clip(-r[1, 2], -1.0, 1.0))
        yaw = np.arctan2(r[0, 2], r[2, 2])
        roll = np.arctan2(r[1, 0], r[1, 1])
        return float(np.degrees(yaw)), float(np.degrees(pitch)), float(np.degrees(roll))

    def as_json(self) -> dict:
        yaw, pitch, roll = self.euler_degrees()
        return {"rotation": np.round(self.rotation, 6).tolist(),
                "translation": np.round(self.translation, 3).tolist(),
                "scale": round(float(self.scale), 6),
                "yaw_pitch_roll_deg": [round(yaw, 3), round(pitch, 3), round(roll, 3)]}


#: How far a pose's rotation may be from orthonormal (largest entry of RᵀR − I) and still count as one.
ROTATION_TOLERANCE = 1e-6


def check_pose(pose: object, name: str) -> None:
    """Raise ValueError, naming ``name``, unless ``pose`` is a :class:`Pose` with a finite rotation
    (orthonormal, determinant +1), a finite image position and a finite scale above 0."""
    if not isinstance(pose, Pose):
        raise ValueError(f"{name} must be a Pose, got {type(pose).__name__}")
    rotation, translation = np.asarray(pose.rotation, np.float64), np.asarray(pose.translation, np.float64)
    if rotation.shape != (3, 3) or not np.isfinite(rotation).all():
        raise ValueError(f"{name}.rotation must be a 3 × 3 matrix of finite numbers")
    if (np.abs(rotation.T @ rotation - np.eye(3)).max() > ROTATION_TOLERANCE
            or np.linalg.det(rotation) < 0.0):
        raise ValueError(f"{name}.rotation must be a rotation: orthonormal, determinant +1")
    if translation.shape != (2,) or not np.isfinite(translation).all():
        raise ValueError(f"{name}.translation must be two finite numbers")
    if not (isinstance(pose.scale, (int, float, np.floating, np.integer)) and math.isfinite(pose.scale)
            and pose.scale > 0.0):
        raise ValueError(f"{name}.scale must be a finite number above 0, got {pose.scale!r}")


def rotation_from_euler(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """``Ry(yaw) · Rx(pitch) · Rz(roll)``, shape (3, 3); the inverse of :meth:`Pose.euler_degrees`."""
    y, p, r = np.radians([yaw_deg, pitch_deg, roll_deg])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return ry @ rx @ rz
