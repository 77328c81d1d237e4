"""The camera the passes draw with and the pixel boxes they work in: pure numpy, no GL.

:func:`model_to_clip` is the fit's scaled-orthographic pose as a clip-space
matrix in image order (``shaders/README.md``); :func:`drawn_box` bounds what
a mesh can cover at a pose. Boxes are ``(x0, y0, x1, y1)`` in whole pixels,
x0/y0 inclusive and x1/y1 exclusive, top row first; empty when x1 <= x0 or
y1 <= y0.
"""

from __future__ import annotations

import numpy as np

from stream_cari.types import Pose

#: Depth range of the orthographic camera: ±this many cm around the model origin.
DEPTH_HALF_RANGE_CM = 30.0


def model_to_clip(pose: Pose, frame_size: tuple[int, int]) -> np.ndarray:
    """The 4 × 4 matrix from model cm to clip space for a pose, in image order; float32.

    x_ndc = 2x/W − 1, y_ndc = 2·row/H − 1 (so read-back rows come top first),
    z_ndc = −(R X)_z / DEPTH_HALF_RANGE_CM (nearer is smaller).
    """
    width, height = frame_size
    rotation, scale = pose.rotation, pose.scale
    tx, ty = pose.translation
    matrix = np.zeros((4, 4))
    matrix[0, :3] = 2.0 * scale / width * rotation[0]
    matrix[0, 3] = 2.0 * tx / width - 1.0
    matrix[1, :3] = -2.0 * scale / height * rotation[1]
    matrix[1, 3] = 2.0 * ty / height - 1.0
    matrix[2, :3] = -rotation[2] / DEPTH_HALF_RANGE_CM
    matrix[3, 3] = 1.0
    return matrix.astype(np.float32)


def matrix_bytes(matrix: np.ndarray) -> bytes:
    """A matrix's float32 bytes for a GLSL uniform, which is column-major."""
    return np.ascontiguousarray(matrix.T, dtype=np.float32).tobytes()


def drawn_box(pose: Pose, vertices: np.ndarray, margin_cm: float,
              frame_size: tuple[int, int]) -> tuple[int, int, int, int]:
    """Pixel box ``(x0, y0, x1, y1)`` holding every pixel the mesh can cover, clipped to the frame."""
    # The extent in camera x and y, then the pose's scale and flip: one float32 dot product per vertex
    # and axis, each reduced over a contiguous vector (min/max down the columns of (V, 2) is slow).
    vertices = np.asarray(vertices, np.float32)
    axes = pose.rotation[:2].astype(np.float32)
    extents = [vertices @ axis for axis in axes]
    low = np.array([extent.min() for extent in extents])
    high = np.array([extent.max() for extent in extents])
    margin = pose.scale * margin_cm + 2.0
    tx, ty = pose.translation
    x0, x1 = tx + pose.scale * low[0] - margin, tx + pose.scale * high[0] + margin
    y0, y1 = ty - pose.scale * high[1] - margin, ty - pose.scale * low[1] + margin
    x0, y0, x1, y1 = int(np.floor(x0)), int(np.floor(y0)), int(np.ceil(x1)), int(np.ceil(y1))
    width, height = frame_size
    return max(x0, 0), max(y0, 0), min(max(x1, 0), width), min(max(y1, 0), height)


def union_box(first: tuple[int, int, int, int],
              second: tuple[int, int, int, int] | None) -> tuple[int, int, int, int]:
    """The smallest pixel box holding both (the first alone when the second is None or empty)."""
    if second is None or second[2] <= second[0] or second[3] <= second[1]:
        return first
    if first[2] <= first[0] or first[3] <= first[1]:
        return second
    return min(first[0], second[0]), min(first[1], second[1]), max(first[2], second[2]), max(first[3], second[3])


def grown_box(box: tuple[int, int, int, int] | None, margin: int,
              frame_size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """``box`` grown by ``margin`` pixels on each side, clipped to the frame (None stays None)."""
    if box is None:
        return None
    width, height = frame_size
    return (max(box[0] - margin, 0), max(box[1] - margin, 0), min(box[2] + margin, width),
            min(box[3] + margin, height))


def box_inside(box: tuple[int, int, int, int], outer: tuple[int, int, int, int] | None) -> bool:
    """Whether pixel box ``box`` lies within ``outer`` (False for no outer box)."""
    return outer is not None and outer[0] <= box[0] and outer[1] <= box[1] and box[2] <= outer[2] and box[3] <= outer[3]
