"""Drawing landmarks on frames (for `--draw` and `process` until the caricature lands)."""

from __future__ import annotations

import cv2
import numpy as np

from stream_cari.types import TrackedFace

#: iBUG-68 contours as (first, last, closed) index ranges: jaw, brows, nose
#: bridge, nostrils, eyes, outer and inner lips.
IBUG_CONTOURS = ((0, 16, False), (17, 21, False), (22, 26, False), (27, 30, False),
                 (31, 35, False), (36, 41, True), (42, 47, True), (48, 59, True), (60, 67, True))
MESH_COLOUR = (160, 160, 160)
CONTOUR_COLOUR = (0, 220, 255)
BOX_COLOUR = (80, 200, 80)


def draw_landmarks(image_bgr: np.ndarray, face: TrackedFace | None) -> np.ndarray:
    """A copy of the frame with the mesh points, iBUG contours and box drawn (BGR uint8)."""
    canvas = image_bgr.copy()
    if face is None:
        return canvas
    scale = max(1, round(max(face.box.width, face.box.height) / 200))
    for x, y in face.mesh468[:, :2]:
        cv2.circle(canvas, (int(round(x)), int(round(y))), scale, MESH_COLOUR, -1, cv2.LINE_AA)
    for first, last, closed in IBUG_CONTOURS:
        points = np.round(face.ibug68[first:last + 1]).astype(np.int32)
        cv2.polylines(canvas, [points], closed, CONTOUR_COLOUR, scale, cv2.LINE_AA)
    x, y, w, h = (int(round(v)) for v in face.box.as_list())
    cv2.rectangle(canvas, (x, y), (x + w, y + h), BOX_COLOUR, scale)
    return canvas
