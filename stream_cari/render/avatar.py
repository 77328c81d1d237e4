"""Where the avatar is drawn: the camera that follows the person, or a frontal head centred in the frame.

Pure numpy: the pose of :meth:`~stream_cari.render.renderer.FaceRenderer.render`
for avatar mode, with the turntable's swing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stream_cari.config import RenderConfig
from stream_cari.types import Pose, rotation_from_euler

#: Avatar with a fixed camera: the head fills this share of the frame's height.
AVATAR_HEAD_FRACTION = 0.8
#: The turntable swings at this rate.
TURNTABLE_HZ = 0.25


@dataclass(frozen=True)
class HeadFraming:
    """The neutral head's vertical extent, by which a fixed camera centres and sizes it.

    Attributes
    ----------
    centre_y, height : float
        The middle and the height of the head's y range, model cm.
    """

    centre_y: float
    height: float

    @classmethod
    def of(cls, head: np.ndarray) -> HeadFraming:
        """The framing of a head's vertices, shape (V, 3), model cm."""
        return cls(float(head[:, 1].min() + head[:, 1].max()) / 2.0, float(head[:, 1].max() - head[:, 1].min()))


def centred_pose(rotation: np.ndarray, frame_size: tuple[int, int], framing: HeadFraming) -> Pose:
    """The head turned by ``rotation`` (3, 3) in the middle of a frame of ``frame_size`` (width, height),
    AVATAR_HEAD_FRACTION of its height."""
    width, height = frame_size
    scale = AVATAR_HEAD_FRACTION * height / framing.height
    return Pose(rotation, np.array([width / 2.0, height / 2.0 + scale * framing.centre_y]), scale)


def draw_pose(fit_pose: Pose, timestamp_s: float, frame_size: tuple[int, int], settings: RenderConfig,
              framing: HeadFraming) -> Pose:
    """The camera a frame is drawn with: the person's pose (overlay); in avatar mode the person's pose
    (``camera="follow"``) or a frontal head centred in the frame (``"fixed"``), either swung by the
    turntable as it stands at ``timestamp_s``."""
    if settings.mode == "overlay":
        return fit_pose
    turn = rotation_from_euler(settings.turntable_deg * np.sin(2 * np.pi * TURNTABLE_HZ * timestamp_s), 0.0, 0.0)
    if settings.camera == "follow":
        return Pose(fit_pose.rotation @ turn, fit_pose.translation, fit_pose.scale)
    return centred_pose(turn, frame_size, framing)
