"""The triangulation the renderer draws: split at texture seams, then decimated.

Every frame's dense mesh has all of the model's vertices; what is drawn is a
coarser triangulation of a subset of them (:mod:`stream_cari.model.decimate`),
so the per-frame geometry feeds it unchanged. Its texture seams, open borders
and the outline of what overlay mode draws stay exactly where they are.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stream_cari.model.atlas import Atlas, split_seams
from stream_cari.model.decimate import decimate, label_borders
from stream_cari.model.face_model import FaceModel

#: Share of the model's triangles that are drawn. ICT's face has about 20,000 in view, a few pixels
#: each at 640 × 480; a fifth as many look the same there (the dense mesh keeps every vertex for
#: the shape and the normals are smooth), even where the face fills the frame, and the software
#: rasteriser's cost is mostly per triangle.
DRAWN_SHARE = 0.2
#: Parts mostly hidden behind the lids and lips, coloured from the frame where they show.
HIDDEN_PARTS = ("mouth_socket", "eyeball_left", "eyeball_right")
#: Share of the hidden parts' triangles that are drawn. At the skin's share they would be a third of
#: the drawn triangles for a twentieth of the picture (each eye's front has as many triangles as a
#: cheek), and llvmpipe pays per triangle even where the depth test hides it.
HIDDEN_SHARE = 0.08


@dataclass(frozen=True)
class DrawnMesh:
    """Triangles over seam-split vertices, each descending from one model triangle.

    Attributes
    ----------
    vertex_ids : ndarray, shape (N,), int64
        Model vertex of each drawn vertex.
    uv_ids : ndarray, shape (N,), int64
        Atlas texture coordinate (``Atlas.uvs``) of each drawn vertex.
    faces : ndarray, shape (K, 3), int64
        Drawn triangles over the N drawn vertices, counter-clockwise from outside.
    source : ndarray, shape (K,), int64
        The model triangle each drawn triangle descends from (its flags carry over).
    """

    vertex_ids: np.ndarray
    uv_ids: np.ndarray
    faces: np.ndarray
    source: np.ndarray

    @property
    def triangles(self) -> np.ndarray:
        """The drawn triangles in model vertex ids; shape (K, 3), int64."""
        return self.vertex_ids[self.faces]

    def as_arrays(self) -> dict[str, np.ndarray]:
        return {"vertex_ids": self.vertex_ids, "uv_ids": self.uv_ids, "faces": self.faces, "source": self.source}


def full_mesh(model: FaceModel, atlas: Atlas) -> DrawnMesh:
    """Every model triangle, split at the atlas's seams."""
    vertex_ids, uv_ids, faces = split_seams(model.triangles, atlas.triangle_uvs)
    return DrawnMesh(vertex_ids, uv_ids, faces, np.arange(faces.shape[0]))


def decimated_mesh(model: FaceModel, atlas: Atlas, triangle_labels: np.ndarray,
                   share: float = DRAWN_SHARE, hidden_share: float = HIDDEN_SHARE) -> DrawnMesh:
    """The model's triangulation with ``share`` of its skin's triangles, for drawing.

    Parameters
    ----------
    model : FaceModel
    atlas : Atlas
    triangle_labels : ndarray of int, shape (F,)
        Per model triangle; the borders between labels are kept exactly
        (overlay mode's drawn part, for one).
    share : float
        In (0, 1]: of the face's and the head's triangles.
    hidden_share : float
        In (0, 1]: of the triangles of :data:`HIDDEN_PARTS`, as far as the
        decimation's limits on turning and thin triangles allow.

    Returns
    -------
    DrawnMesh
        Over the seam-split vertices of :func:`full_mesh` that its triangles use.
    """
    for name, value in (("share", share), ("hidden_share", hidden_share)):
        if not 0.0 < value <= 1.0:
            raise ValueError(f"{name} must be in (0, 1], got {value}")
    labels = np.asarray(triangle_labels)
    if labels.shape != (model.triangles.shape[0],):
        raise ValueError(f"triangle_labels must have shape ({model.triangles.shape[0]},), got {labels.shape}")
    full = full_mesh(model, atlas)
    if share == hidden_share == 1.0:
        return full
    locked = label_borders(full.faces, labels.astype(np.int64), full.vertex_ids.size)
    hidden_vertex = np.zeros(full.vertex_ids.size, bool)
    for part in HIDDEN_PARTS:
        start, stop = model.part_ranges[part]
        hidden_vertex |= (full.vertex_ids >= start) & (full.vertex_ids < stop)
    hidden_count = int(hidden_vertex[full.faces[:, 0]].sum())
    skin_count = full.faces.shape[0] - hidden_count
    positions, uvs = model.neutral[full.vertex_ids], atlas.uvs[full.uv_ids]
    # The parts are separate pieces of surface, so each pass decimates one while the other is locked.
    source, faces = decimate(positions, full.faces, round(share * skin_count) + hidden_count,
                             locked | hidden_vertex, uvs)
    kept, faces = decimate(positions, faces, faces.shape[0] - hidden_count + round(hidden_share * hidden_count),
                           locked | ~hidden_vertex, uvs)
    # Two thirds of the vertices are in no drawn triangle any more: leave them out of the GL buffers.
    used, faces = np.unique(faces, return_inverse=True)
    return DrawnMesh(full.vertex_ids[used], full.uv_ids[used], faces.reshape(-1, 3), source[kept])
