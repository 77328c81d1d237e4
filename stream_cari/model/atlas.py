"""One texture atlas for the whole kept head.

ICT's UVs use UDIM tiles: the face in tile 0 (u ∈ [0, 1]), the head, neck
and mouth socket in tile 1 (u ∈ [1, 2]), and each eyeball in its own [0, 1]²
square, overlapping the face. We pack them into one texture with the face at
the resolution it needs and the rest smaller:

    +-----------------+--------+
    |                 | head   |   face: 512 × 512 texels
    |      face       | tile 1 |   head, neck, mouth: 256 × 256
    |     tile 0      +---+----+   eyes: 128 × 128 each
    |                 | L | R  |
    |                 +---+----+
    |                 |        |
    +-----------------+--------+

Atlas coordinates are GL's: (0, 0) at the bottom-left, and texture arrays
are stored bottom row first (as GL reads and writes them). The coordinates
are normalised, so the same layout serves any texture size: video uses half
of it (the inner face comes from the live frame there, the kept texture only
covers the sides), a photo's mesh the full size.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stream_cari.model.face_model import FaceModel

ATLAS_WIDTH, ATLAS_HEIGHT = 768, 512
#: (x0, y0, width, height) in atlas texels, y from the bottom.
FACE_TILE = (0, 0, 512, 512)
HEAD_TILE = (512, 256, 256, 256)
EYE_LEFT_TILE = (512, 128, 128, 128)
EYE_RIGHT_TILE = (640, 128, 128, 128)


@dataclass(frozen=True)
class Atlas:
    """Texture coordinates of every triangle corner in the packed atlas.

    Attributes
    ----------
    uvs : ndarray, shape (T, 2), float32
        Atlas coordinates in [0, 1]², GL convention.
    triangle_uvs : ndarray, shape (F, 3), int32
        Ids into ``uvs``, parallel to ``FaceModel.triangles``.
    size : (int, int)
        Width and height in texels.
    """

    uvs: np.ndarray
    triangle_uvs: np.ndarray
    size: tuple[int, int] = (ATLAS_WIDTH, ATLAS_HEIGHT)


def split_seams(triangles: np.ndarray, triangle_uvs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One vertex per distinct (position, texture coordinate) pair, as glTF needs.

    Parameters
    ----------
    triangles, triangle_uvs : ndarray, shape (F, 3), int
        Position ids and texture-coordinate ids of each corner.

    Returns
    -------
    vertex_ids : ndarray, shape (N,), int64
        Position id of each new vertex.
    uv_ids : ndarray, shape (N,), int64
        Texture-coordinate id of each new vertex.
    faces : ndarray, shape (F, 3), int64
        Triangles over the new vertices.
    """
    corners = np.stack([triangles.reshape(-1), triangle_uvs.reshape(-1)], axis=1).astype(np.int64)
    pairs, inverse = np.unique(corners, axis=0, return_inverse=True)
    return pairs[:, 0], pairs[:, 1], inverse.reshape(-1, 3)


def _into_tile(uv: np.ndarray, tile: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, width, height = tile
    return np.column_stack([(x0 + uv[:, 0] * width) / ATLAS_WIDTH, (y0 + uv[:, 1] * height) / ATLAS_HEIGHT])


def build_atlas(model: FaceModel, scale: float = 1.0) -> Atlas:
    """Pack the model's UVs into the atlas (see module docstring).

    Parameters
    ----------
    model : FaceModel
    scale : float
        Texture size relative to the 768 × 512 layout.
    """
    if not 0.0 < scale <= 4.0:
        raise ValueError(f"scale must be in (0, 4], got {scale}")
    corners_uv = model.uvs[model.triangle_uvs.reshape(-1)].astype(np.float64)
    # Each triangle goes by its first corner's part; a part never shares a triangle with another.
    triangle_vertex = np.repeat(model.triangles[:, 0], 3)
    left = slice(*model.part_ranges["eyeball_left"])
    right = slice(*model.part_ranges["eyeball_right"])
    in_left = (triangle_vertex >= left.start) & (triangle_vertex < left.stop)
    in_right = (triangle_vertex >= right.start) & (triangle_vertex < right.stop)
    # Tile of each skin triangle: by its corners' mean u, so a triangle on a tile edge stays whole.
    triangle_u = corners_uv[:, 0].reshape(-1, 3).mean(axis=1)
    in_head_tile = np.repeat(triangle_u >= 1.0, 3) & ~in_left & ~in_right
    packed = np.empty_like(corners_uv)
    face = ~(in_left | in_right | in_head_tile)
    packed[face] = _into_tile(np.clip(corners_uv[face], 0.0, 1.0), FACE_TILE)
    packed[in_head_tile] = _into_tile(np.clip(corners_uv[in_head_tile] - [1.0, 0.0], 0.0, 1.0), HEAD_TILE)
    packed[in_left] = _into_tile(corners_uv[in_left], EYE_LEFT_TILE)
    packed[in_right] = _into_tile(corners_uv[in_right], EYE_RIGHT_TILE)
    # Corners at the same place (to 1e-7) share an atlas coordinate. Keyed by one integer a corner,
    # in the order np.unique gives rows: sorting integers is several times faster than np.unique over
    # rows, and the atlas is built at each start-up. (packed.round(7) is steps / 1e7.)
    steps = np.rint(packed * 1e7).astype(np.int64)
    v_steps = steps[:, 1] - steps[:, 1].min()
    _, first, inverse = np.unique(steps[:, 0] * (v_steps.max() + 1) + v_steps, return_index=True, return_inverse=True)
    size = (round(ATLAS_WIDTH * scale), round(ATLAS_HEIGHT * scale))
    return Atlas(uvs=(steps[first] / 1e7).astype(np.float32), triangle_uvs=inverse.reshape(-1, 3).astype(np.int32),
                 size=size)
