"""The surround's warp on the GPU: the frame around the face, moved with the caricature's outline.

Overlay mode only. The grid and its displacements are
:mod:`stream_cari.warp.surround`'s (numpy); this pass places the grid for a
caricature over its frame and draws the frame through it into the picture
the caricature is then blended over, so that the frame's border stays put.
"""

from __future__ import annotations

import moderngl
import numpy as np

from stream_cari.model.geometry import outer_border_points
from stream_cari.render.frame_targets import FrameTargets
from stream_cari.render.shaders import load_program
from stream_cari.render.unlocked import UnlockedGL
from stream_cari.types import Pose
from stream_cari.warp.surround import (GRID_CELLS, VisibleOutline, grid_points, grid_triangles, surround_box,
                                       surround_positions)

#: Anchors of the surround's warp, spread evenly along the overlay's outline: one every 2.5 cm or so,
#: enough to follow it, few enough for a small solve (with the grid's border, 56 anchors).
SURROUND_ANCHORS = 32


class SurroundPass:
    """The surround's program, its grid's vertex buffers, and where its anchors are taken from.

    Parameters
    ----------
    ctx : moderngl.Context
    unlocked : UnlockedGL
    outline_triangles : ndarray of int, shape (K, 3)
        The triangles overlay mode draws, in mesh rows.
    rest_vertices : ndarray, shape (R, 3)
        The neutral mesh's rows, model cm: where the anchors are spread evenly along the outline.
    linear : moderngl.Sampler
        A linear, non-repeating sampler for the frame.
    """

    def __init__(self, ctx: moderngl.Context, unlocked: UnlockedGL, outline_triangles: np.ndarray,
                 rest_vertices: np.ndarray, linear: moderngl.Sampler) -> None:
        self._ctx = ctx
        self._unlocked = unlocked
        self._linear = linear
        # Points spread evenly along the overlay's outline, in mesh rows: where the surround's warp takes
        # the face's displacement from, where the frame shows them (the silhouette where it does not).
        self._outline = VisibleOutline(outline_triangles, rest_vertices,
                                       outer_border_points(outline_triangles, rest_vertices, SURROUND_ANCHORS))
        self._program = load_program(ctx, "surround.vert", "surround.frag")
        grid_vertices = (GRID_CELLS + 1) ** 2
        self._position = ctx.buffer(reserve=grid_vertices * 8, dynamic=True)
        self._uv = ctx.buffer(reserve=grid_vertices * 8, dynamic=True)
        self._vao = ctx.vertex_array(self._program, [(self._position, "2f", "position"), (self._uv, "2f", "frame_uv")],
                                     ctx.buffer(grid_triangles(GRID_CELLS).tobytes()))

    def place(self, vertices: np.ndarray, pose: Pose, fitted: np.ndarray, fit_pose: Pose,
              face_box: tuple[int, int, int, int],
              frame_size: tuple[int, int]) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        """The grid's pixel box and its moved vertices (pixels) for a caricature over its frame.

        Parameters
        ----------
        vertices : ndarray, shape (R, 3)
            The caricature mesh, model cm, drawn at ``pose``.
        fitted : ndarray, shape (R, 3)
            The fitted mesh, model cm, at ``fit_pose`` in the frame.
        face_box : tuple of int
            The fitted face's pixel box, which the grid's box grows.
        frame_size : tuple of int
            (width, height) of the frame.

        Returns
        -------
        tuple or None
            The box and the grid's vertices, or None when the caricature moves no point of its
            edge as the frame shows it (:class:`~stream_cari.warp.surround.VisibleOutline`; the
            frame around it stays as it is).
        """
        rows, weights = self._outline.points(fitted, fit_pose.rotation)
        # Both projections are affine: a weighted mean of vertices projects to the same mean of their pixels.
        anchors = weights @ fit_pose.project(fitted[rows])
        drawn = weights @ pose.project(vertices[rows])
        displacements = drawn - anchors
        grid_box = surround_box(face_box, frame_size)
        positions = surround_positions(grid_box, anchors, displacements)
        return None if positions is None else (grid_box, positions)

    def draw(self, grid_box: tuple[int, int, int, int], positions: np.ndarray, frame_size: tuple[int, int],
             targets: FrameTargets) -> None:
        """Draw the frame around the face, moved, into the picture the caricature is blended over
        (``targets.base_texture``), from ``targets.frame_texture``."""
        ctx = self._ctx
        program = self._program
        self._position.write(positions.astype("f4"))
        self._uv.write((grid_points(grid_box) / np.array(frame_size, np.float64)).astype("f4"))
        program["frame_size"].value = tuple(float(side) for side in frame_size)
        program["frame"].value = 0
        targets.frame_texture.use(0)
        self._linear.use(0)
        targets.surround_target.use()
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND | moderngl.CULL_FACE)
        self._unlocked.draw_triangles(self._vao, program, 6 * GRID_CELLS * GRID_CELLS)
        self._linear.clear(0)
