"""The face renderer: GL buffers made once per topology, per frame only positions, normals and textures.

Two jobs per frame (see ``shaders/README.md`` for the conventions):

* :meth:`FaceRenderer.bake` — the fitted mesh's depth from the camera, then
  the mesh unrolled into the atlas, each texel sampling the frame where it is
  visible; read back as colour + frontality for :class:`~stream_cari.warp.
  texture.FaceTexture`.
* :meth:`FaceRenderer.render` — the caricature, textured and lit, blended
  over the frame (overlay) or a background (avatar) in its fragment shader,
  inside its bounding box. In overlay mode every surface the frame shows is
  coloured from the frame where the fitted face is (projective texturing,
  eq. 8, unlit), and the frame around the face is moved with it by a grid
  whose border stays put (:mod:`stream_cari.warp.surround`): with no
  exaggeration the output is the frame itself.
"""

from __future__ import annotations

import time

import moderngl
import numpy as np

from stream_cari.config import RenderConfig
from stream_cari.model.atlas import Atlas
from stream_cari.model.drawn_mesh import DrawnMesh, full_mesh
from stream_cari.model.face_model import FaceModel
from stream_cari.model.geometry import outer_border_points
from stream_cari.render.context import create_context
from stream_cari.render.shaders import load_program
from stream_cari.render.unlocked import UnlockedGL
from stream_cari.timings import FrameTimings
from stream_cari.types import Pose
from stream_cari.warp.surround import GRID_CELLS, grid_points, grid_triangles, surround_box, surround_positions

#: Depth range of the orthographic camera: ±this many cm around the model origin.
DEPTH_HALF_RANGE_CM = 30.0
#: How far behind the visible surface (cm) a texel still counts as seen (depth precision, TPS smoothing).
BAKE_DEPTH_TOLERANCE_CM = 0.4
#: The bake's visibility pass runs at this fraction of the frame's size: it only tells seen from
#: hidden, a quarter of the pixels about halves its time, and the kept texture differs only at
#: silhouettes (by more than 10 levels in 4 % of its texels).
BAKE_DEPTH_SCALE = 0.5
#: Light from the camera (camera space, towards the light): a surface facing the camera keeps its
#: texture's colour exactly — the texture already holds the frame's shading — and surfaces the
#: caricature turns away darken, which is what shows its new shape.
LIGHT_DIRECTION = (0.0, 0.0, 1.0)
#: Overlay: how far (cm) behind the fitted face's surface in the frame a point of it still counts as
#: shown there; what lies deeper, hidden (a cheek behind the nose lies 2–3 cm deeper), takes the kept
#: texture. The depth is the bake's, at half the frame's size, where a cheek seen at a grazing angle
#: falls by more than 0.4 cm within one texel.
OCCLUSION_TOLERANCE_CM = 1.0
#: Anchors of the surround's warp, spread evenly along the overlay's outline: one every 2.5 cm or so,
#: enough to follow it, few enough for a small solve (with the grid's border, 56 anchors).
SURROUND_ANCHORS = 32
#: Texels uploaded beyond the box a pass draws in: a linear filter at its edge reads one beyond.
SAMPLED_MARGIN_PX = 2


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


def _union(first: tuple[int, int, int, int], second: tuple[int, int, int, int] | None) -> tuple[int, int, int, int]:
    """The smallest pixel box holding both (the first alone when the second is None or empty)."""
    if second is None or second[2] <= second[0] or second[3] <= second[1]:
        return first
    if first[2] <= first[0] or first[3] <= first[1]:
        return second
    return min(first[0], second[0]), min(first[1], second[1]), max(first[2], second[2]), max(first[3], second[3])


def _grown(box: tuple[int, int, int, int] | None, margin: int,
           frame_size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """``box`` grown by ``margin`` pixels on each side, clipped to the frame (None stays None)."""
    if box is None:
        return None
    width, height = frame_size
    return (max(box[0] - margin, 0), max(box[1] - margin, 0), min(box[2] + margin, width),
            min(box[3] + margin, height))


def _inside(box: tuple[int, int, int, int], outer: tuple[int, int, int, int] | None) -> bool:
    """Whether pixel box ``box`` (x0, y0, x1, y1) lies within ``outer`` (False for no outer box)."""
    return outer is not None and outer[0] <= box[0] and outer[1] <= box[1] and box[2] <= outer[2] and box[3] <= outer[3]


def _matrix_bytes(matrix: np.ndarray) -> bytes:
    """GLSL matrices are column-major."""
    return np.ascontiguousarray(matrix.T, dtype=np.float32).tobytes()


class FaceRenderer:
    """GL resources for one face topology and atlas.

    Parameters
    ----------
    model : FaceModel
    atlas : Atlas
    overlay_seam : ndarray, shape (V,), float32
        Overlay opacity per vertex in [0, 1]: 0 on the drawn face's border,
        1 a feather's width inside (see ``stream_cari.model.geometry.border_distance``).
    overlay_triangles : ndarray of bool, shape (F,)
        Which model triangles overlay mode draws (face, eyes, mouth; not the back of the head).
    live : ndarray, shape (V,), float32
        Per vertex, how much the current frame (rather than the kept texture)
        colours it where the frame sees it well: 1 over the inner face, eyes
        and mouth, fading to 0 towards the sides.
    ctx : moderngl.Context, optional
        Default: :func:`stream_cari.render.context.create_context`.
    drawn : DrawnMesh, optional
        The triangles to draw (default: all of the model's). The ``facing``
        arguments of :meth:`bake` and :meth:`render` are per drawn triangle,
        in ``drawn.faces`` order (:attr:`triangles`).
    mesh_rows : ndarray of int, shape (R,), optional
        The model vertex of each row of the meshes :meth:`bake` and
        :meth:`render` are given: sorted, including every drawn vertex.
        Default: every model vertex, in order.
    occludable : ndarray, shape (V,), float32, optional
        Overlay: per vertex, how much the test of what the frame hides
        applies (``stream_cari.model.geometry.occlusion_region``). Default:
        everywhere.
    """

    def __init__(self, model: FaceModel, atlas: Atlas, overlay_seam: np.ndarray, overlay_triangles: np.ndarray,
                 live: np.ndarray, ctx: moderngl.Context | None = None, drawn: DrawnMesh | None = None,
                 mesh_rows: np.ndarray | None = None, occludable: np.ndarray | None = None) -> None:
        self._owns_context = ctx is None
        self.ctx = ctx or create_context()
        # Image-order rendering mirrors y, so outward-facing (counter-clockwise) triangles arrive clockwise.
        self.ctx.front_face = "cw"
        self._unlocked = UnlockedGL()
        self.atlas_size = atlas.size
        drawn = drawn or full_mesh(model, atlas)
        vertex_ids, uv_ids, faces = drawn.vertex_ids, drawn.uv_ids, drawn.faces
        rows = np.arange(model.vertex_count) if mesh_rows is None else np.asarray(mesh_rows, np.int64)
        row_of_vertex = np.minimum(np.searchsorted(rows, vertex_ids), rows.size - 1)
        if not np.array_equal(rows[row_of_vertex], vertex_ids):
            raise ValueError("mesh_rows must be sorted and include every drawn vertex")
        self._model_vertex_ids = vertex_ids
        #: Row, in the meshes given to bake and render, of each drawn vertex.
        self._vertex_ids = row_of_vertex
        #: The drawn triangles in mesh rows, shape (K, 3): what ``facing`` masks refer to.
        self.triangles = row_of_vertex[faces]
        count = vertex_ids.size
        ctx = self.ctx
        self._position = ctx.buffer(reserve=count * 12, dynamic=True)
        self._normal = ctx.buffer(reserve=count * 12, dynamic=True)
        uv = ctx.buffer(atlas.uvs[uv_ids].astype("f4").tobytes())
        overlay_seam_buffer = ctx.buffer(np.asarray(overlay_seam, "f4")[vertex_ids].tobytes())
        seam_everywhere = ctx.buffer(np.ones(count, "f4").tobytes())
        live_buffer = ctx.buffer(np.asarray(live, "f4")[vertex_ids].tobytes())
        occludable = np.ones(model.vertex_count, np.float32) if occludable is None else occludable
        occludable_buffer = ctx.buffer(np.asarray(occludable, "f4")[vertex_ids].tobytes())
        self._frame_uv = ctx.buffer(reserve=count * 8, dynamic=True)
        # Overlay's occlusion test: the fitted mesh for its depth in the frame's camera, and each vertex's.
        self._fitted_position = ctx.buffer(reserve=count * 12, dynamic=True)
        self._fitted_depth_values = ctx.buffer(reserve=count * 4, dynamic=True)
        # One index buffer rewritten per draw with the triangles that draw needs (the mode's part of
        # the head, facing the camera): llvmpipe's cost is per triangle, and half face away.
        self._faces = faces.astype("i4")
        self._overlay_triangles = np.asarray(overlay_triangles, bool)[drawn.source]
        # Rows of the vertices each mode can draw: the read-back box is theirs. Overlay mode leaves out
        # the back of the head and the neck, which more than double a frontal face's box.
        self._mode_rows = {"overlay": np.unique(self.triangles[self._overlay_triangles]),
                           "avatar": np.unique(self.triangles)}
        # Rows of the triangles that can take colour from the frame: all a render uploads of it (in
        # overlay mode every drawn one, projectively).
        self._live_rows = {"overlay": self._mode_rows["overlay"], "avatar": np.unique(
            self.triangles[(np.asarray(live)[vertex_ids][faces] > 0.0).any(axis=1)])}
        # Points spread evenly along the overlay's outline, in mesh rows: where the surround's warp takes
        # the face's displacement from.
        self._outline_rows = outer_border_points(self.triangles[self._overlay_triangles], model.neutral[rows],
                                                 SURROUND_ANCHORS)
        self._drawn = ctx.buffer(reserve=self._faces.nbytes, dynamic=True)
        # The fitted depth pass's own triangles: rewriting the shading's index buffer while a draw from it
        # is queued would wait for that draw.
        self._fitted_drawn = ctx.buffer(reserve=self._faces.nbytes, dynamic=True)

        self._depth_program = load_program(ctx, "depth.vert", "depth.frag")
        self._bake_program = load_program(ctx, "bake.vert", "bake.frag")
        # The shading program in four builds, keyed (build, style): blending over the picture under
        # it, or without the picture ("opaque") for the triangles whose corners all have seam weight 1
        # (four fifths of overlay mode's face, all of avatar mode's); each textured or cartoon.
        # llvmpipe runs both sides of a branch, so a build without the fetch, or without the cartoon's
        # lines, is what skips that work (README, "Speed").
        self._shade_programs = {
            (build, style): load_program(ctx, "shade.vert", "shade.frag", defines)
            for build, build_defines in (("blended", ()), ("opaque", ("OPAQUE",)))
            for style, defines in (("textured", build_defines), ("cartoon", (*build_defines, "CARTOON")))}
        self._mask_program = load_program(ctx, "mask.vert", "mask.frag")
        self._surround_program = load_program(ctx, "surround.vert", "surround.frag")
        grid_vertices = (GRID_CELLS + 1) ** 2
        self._surround_position = ctx.buffer(reserve=grid_vertices * 8, dynamic=True)
        self._surround_uv = ctx.buffer(reserve=grid_vertices * 8, dynamic=True)
        self._surround_vao = ctx.vertex_array(
            self._surround_program,
            [(self._surround_position, "2f", "position"), (self._surround_uv, "2f", "frame_uv")],
            ctx.buffer(grid_triangles(GRID_CELLS).tobytes()))
        drawn = self._drawn
        self._depth_vao = ctx.vertex_array(self._depth_program, [(self._position, "3f", "position")], drawn)
        self._fitted_depth_vao = ctx.vertex_array(self._depth_program, [(self._fitted_position, "3f", "position")],
                                                  self._fitted_drawn)
        self._bake_vao = ctx.vertex_array(self._bake_program, [
            (self._position, "3f", "position"), (self._normal, "3f", "normal"), (uv, "2f", "atlas_uv")], drawn)
        shade_inputs = [(self._position, "3f", "position"), (self._normal, "3f", "normal"), (uv, "2f", "atlas_uv"),
                        (self._frame_uv, "2f", "frame_uv"), (live_buffer, "f", "live"),
                        (self._fitted_depth_values, "f", "fitted_depth"), (occludable_buffer, "f", "occludable")]
        overlay_seam_input = (overlay_seam_buffer, "f", "seam")
        self._shade_vaos = {
            ("overlay", build, style): ctx.vertex_array(program, [*shade_inputs, overlay_seam_input], drawn)
            for (build, style), program in self._shade_programs.items()}
        self._shade_vaos.update({
            ("avatar", build, style): ctx.vertex_array(program, [*shade_inputs, (seam_everywhere, "f", "seam")], drawn)
            for (build, style), program in self._shade_programs.items() if build == "opaque"})
        #: Per drawn triangle, whether overlay mode draws it opaque (every corner's seam weight 1).
        self._overlay_opaque = (np.asarray(overlay_seam, np.float32)[vertex_ids][faces] >= 1.0).all(axis=1)
        self._mask_uv = uv

        width, height = atlas.size
        self._atlas_texture = ctx.texture((width, height), 3, alignment=1)
        self._atlas_texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self._atlas_texture.repeat_x = self._atlas_texture.repeat_y = False
        self._bake_target = ctx.framebuffer(color_attachments=[ctx.texture((width, height), 4)])
        self._nearest = ctx.sampler(filter=(moderngl.NEAREST, moderngl.NEAREST), repeat_x=False, repeat_y=False)
        self._linear = ctx.sampler(filter=(moderngl.LINEAR, moderngl.LINEAR), repeat_x=False, repeat_y=False)
        self._frame_size: tuple[int, int] | None = None
        self._uploaded_frame: np.ndarray | None = None
        self._uploaded_box: tuple[int, int, int, int] | None = None

    # -- per-frame resources -------------------------------------------------------------------------

    def _ensure_frame(self, size: tuple[int, int]) -> None:
        if size == self._frame_size:
            return
        if self._frame_size is not None:
            # Bind a framebuffer that stays: moderngl rebinds the current one after creating a new one,
            # and rebinding a released framebuffer is a GL error.
            self._bake_target.use()
            for resource in (self._frame_texture, self._camera_depth, self._depth_target, self._surround_target,
                             self._base_texture, self._output, self._output_colour, self._output_depth):
                resource.release()
        ctx = self.ctx
        self._uploaded_frame = None
        self._frame_texture = ctx.texture(size, 3, alignment=1)
        self._frame_texture.swizzle = "BGR1"  # frames arrive as OpenCV's B, G, R; shaders see R, G, B
        depth_size = (max(round(size[0] * BAKE_DEPTH_SCALE), 1), max(round(size[1] * BAKE_DEPTH_SCALE), 1))
        self._camera_depth = ctx.depth_texture(depth_size)
        self._camera_depth.compare_func = ""
        self._camera_depth.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._depth_target = ctx.framebuffer(depth_attachment=self._camera_depth)
        # The picture the caricature is drawn over, raw B, G, R: the shader blends over it, and it is
        # copied into the output first so the pixels the mesh leaves are the picture's, byte for byte.
        self._base_texture = ctx.texture(size, 3, alignment=1)
        # The surround's warp draws the frame around the face, moved, into that picture.
        self._surround_target = ctx.framebuffer(color_attachments=[self._base_texture])
        self._output_colour = ctx.renderbuffer(size, 3)
        self._output_depth = ctx.depth_renderbuffer(size)
        self._output = ctx.framebuffer(color_attachments=[self._output_colour], depth_attachment=self._output_depth)
        self._frame_size = size

    def _upload_mesh(self, vertices: np.ndarray, normals: np.ndarray) -> None:
        self._position.write(np.ascontiguousarray(vertices[self._vertex_ids], "f4"))
        self._normal.write(np.ascontiguousarray(normals[self._vertex_ids], "f4"))

    def _select(self, *parts: np.ndarray | None) -> list[tuple[int, int]]:
        """Write the chosen triangles (per part a mask over :attr:`triangles`, None for all) into the
        index buffer, one part after the other; each part's first index and count of indices."""
        chosen = [self._faces if part is None else self._faces[part] for part in parts]
        self._drawn.write(np.ascontiguousarray(np.concatenate(chosen)))
        ranges, first = [], 0
        for part in chosen:
            ranges.append((first, int(part.size)))
            first += part.size
        return ranges

    def _upload_frame(self, frame_bgr: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """Upload the part of the frame in pixel ``box`` (x0, y0, x1, y1): the only texels a pass samples."""
        height, width = frame_bgr.shape[:2]
        self._ensure_frame((width, height))
        # A bake and the render that follows it draw from the same frame and fit: upload it once.
        if frame_bgr is self._uploaded_frame and _inside(box, self._uploaded_box):
            return
        x0, y0, x1, y1 = box
        if x1 > x0 and y1 > y0:
            self._unlocked.write_box(self._frame_texture, np.ascontiguousarray(frame_bgr, np.uint8), box)
        self._uploaded_frame, self._uploaded_box = frame_bgr, box

    # -- the two passes ------------------------------------------------------------------------------

    def bake(self, frame_bgr: np.ndarray, vertices: np.ndarray, normals: np.ndarray, pose: Pose,
             facing: np.ndarray | None = None) -> np.ndarray:
        """What the frame shows of each atlas texel.

        Parameters
        ----------
        frame_bgr : ndarray, shape (H, W, 3), uint8
        vertices, normals : ndarray, shape (R, 3)
            The fitted (not exaggerated) dense mesh, model cm, and its unit normals.
        pose : Pose
        facing : ndarray of bool, shape (K,), optional
            Drawn triangles (:attr:`triangles`) that can face the camera; the others are neither seen
            nor can they hide anything in front of them, so they are skipped.

        Returns
        -------
        ndarray, shape (atlas H, atlas W, 4), uint8
            R, G, B of the frame and 255 × frontality (0: not seen), bottom row first.
        """
        ctx = self.ctx
        self._upload_frame(frame_bgr, drawn_box(pose, vertices, 0.0, (frame_bgr.shape[1], frame_bgr.shape[0])))
        self._upload_mesh(vertices, normals)
        transform = _matrix_bytes(model_to_clip(pose, self._frame_size))
        self._depth_program["model_to_clip"].write(transform)
        self._depth_target.use()
        self._depth_target.clear(depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        [(_, indices)] = self._select(facing)
        self._unlocked.draw_triangles(self._depth_vao, self._depth_program, indices)

        program = self._bake_program
        program["model_to_clip"].write(transform)
        program["rotation"].write(_matrix_bytes(pose.rotation))
        program["depth_tolerance"].value = BAKE_DEPTH_TOLERANCE_CM / (2.0 * DEPTH_HALF_RANGE_CM)
        program["frame"].value = 0
        program["camera_depth"].value = 1
        self._frame_texture.use(0)
        self._linear.use(0)
        self._camera_depth.use(1)
        self._nearest.use(1)
        self._bake_target.use()
        self._bake_target.clear(0.0, 0.0, 0.0, 0.0)
        ctx.disable(moderngl.DEPTH_TEST)
        self._unlocked.draw_triangles(self._bake_vao, program, indices)
        self._unlocked.finish()
        self._linear.clear(0)
        self._nearest.clear(1)
        width, height = self.atlas_size
        return np.frombuffer(self._bake_target.read(components=4), np.uint8).reshape(height, width, 4)

    def set_texture(self, texture_rgb: np.ndarray) -> None:
        """Upload the atlas texture (RGB, bottom row first). Uploads cost milliseconds: only on change."""
        self._atlas_texture.write(np.ascontiguousarray(texture_rgb, np.uint8))

    def render(self, vertices: np.ndarray, normals: np.ndarray, pose: Pose, settings: RenderConfig,
               base_bgr: np.ndarray, facing: np.ndarray | None = None, frame_bgr: np.ndarray | None = None,
               fitted: np.ndarray | None = None, fit_pose: Pose | None = None,
               timings: FrameTimings | None = None) -> np.ndarray:
        """Draw the caricature over a picture.

        The base's part under the mesh's bounding box is uploaded and copied
        into the output; the mesh is drawn over it, each fragment blended
        with the base by its seam weight, and the box is read back. Every
        pixel the mesh does not cover, inside the box or out, is the base's,
        byte for byte.

        Parameters
        ----------
        vertices, normals : ndarray, shape (R, 3)
            The caricature mesh (model cm) and its unit normals.
        pose : Pose
            Where to draw it (the person's pose in overlay mode).
        settings : RenderConfig
            Mode (which triangles, whether the border fades) and style.
        base_bgr : ndarray, shape (H, W, 3), uint8
            The frame (overlay) or the background (avatar).
        facing : ndarray of bool, shape (K,), optional
            Drawn triangles (:attr:`triangles`) that can face the camera at ``pose``; the others are
            skipped (not for the cartoon outline, which is drawn from back faces).
        frame_bgr, fitted, fit_pose : optional
            The current frame, the fitted (not exaggerated) mesh and its pose:
            with all three the inner face is coloured from the frame where it
            sees it well (eq. 8), without them from the kept texture alone.
        timings : FrameTimings, optional
            Gets the draw calls' milliseconds as ``render`` and the read-back's
            as ``readback`` (neither when nothing of the mesh is in the picture).

        Returns
        -------
        ndarray, shape (H, W, 3), uint8
            BGR, top row first; a new array.
        """
        started = time.perf_counter()
        ctx = self.ctx
        height, width = base_bgr.shape[:2]
        self._ensure_frame((width, height))
        box = drawn_box(pose, vertices[self._mode_rows[settings.mode]], settings.outline_cm, (width, height))
        x0, y0, x1, y1 = box
        if x1 <= x0 or y1 <= y0:
            return base_bgr.copy()
        self._upload_mesh(vertices, normals)
        overlay = settings.mode == "overlay"
        live = frame_bgr is not None and fitted is not None and fit_pose is not None
        # Overlay over the frame it was fitted to: coloured from that frame, and its surroundings moved.
        projective = overlay and live
        # Where the fitted face can take colour from the frame (in overlay mode, all it draws).
        fitted_box = drawn_box(fit_pose, fitted[self._live_rows[settings.mode]], 0.0, (width, height)) if live else None
        surround = self._surround(vertices, pose, fitted, fit_pose, fitted_box, (width, height)) if projective else None
        surround_box_ = surround[0] if surround is not None else None
        box = _union(box, surround_box_)
        if live:
            # The render samples the frame only there, and around the face (with the texels beside the
            # surround's edge that its linear filter reaches).
            self._upload_frame(frame_bgr, _union(fitted_box, _grown(surround_box_, SAMPLED_MARGIN_PX, (width, height))))
            frame_width, frame_height = frame_bgr.shape[1], frame_bgr.shape[0]
            frame_uv = fit_pose.project(fitted[self._vertex_ids]) / np.array([frame_width, frame_height])
            self._frame_uv.write(frame_uv.astype("f4"))
        # Only the box is blended and read back: image rows are GL rows here (see model_to_clip).
        base_bgr = np.ascontiguousarray(base_bgr, np.uint8)
        # The surround's grid covers its box whole: when that is all the box, nothing under it is the base's.
        if surround is None or box != surround[0]:
            self._unlocked.write_box(self._base_texture, base_bgr, box)
        if surround is not None:
            self._draw_surround(*surround, (width, height))
        # The copy first, while no drawing is pending on the output (a copy waits for that), then a
        # clear of the depth alone.
        self._unlocked.copy_box(self._base_texture, self._output_colour, box)
        self._output.color_mask = (False, False, False, False)
        self._output.clear(depth=1.0)
        self._output.color_mask = (True, True, True, True)
        self._output.use()
        outline = settings.style == "cartoon" and settings.outline_cm > 0.0
        triangles = self._overlay_triangles if overlay else np.ones(len(self._faces), bool)
        if facing is not None and not outline:
            triangles = triangles & facing
        if projective:
            self._draw_fitted_depth(fitted, fit_pose, triangles)
            self._output.use()
        if overlay:
            builds = ("opaque", "blended")
            ranges = self._select(triangles & self._overlay_opaque, triangles & ~self._overlay_opaque)
        else:
            builds = ("opaque",)
            ranges = self._select(triangles)
        transform = _matrix_bytes(model_to_clip(pose, self._frame_size))
        for build in builds:
            program = self._shade_programs[build, settings.style]
            program["model_to_clip"].write(transform)
            program["rotation"].write(_matrix_bytes(pose.rotation))
            program["use_frame"].value = live
            program["projective"].value = projective
            program["depth_tolerance"].value = OCCLUSION_TOLERANCE_CM / (2.0 * DEPTH_HALF_RANGE_CM)
            program["fitted_depth_map"].value = 3
            program["fit_rotation"].write(_matrix_bytes(fit_pose.rotation if live else pose.rotation))
            program["light_direction"].value = LIGHT_DIRECTION
            program["ambient"].value = settings.ambient
            program["atlas"].value = 0
            program["frame"].value = 1
            if build == "blended":
                program["picture"].value = 2
        self._atlas_texture.use(0)
        self._frame_texture.use(1)
        self._linear.use(1)
        self._base_texture.use(2)
        self._nearest.use(2)
        # The fitted face's depth, drawn for this render (a bake before it has read its own), filtered:
        # the test fades across a texel rather than stepping.
        self._camera_depth.use(3)
        self._linear.use(3)
        # The nearest surface wins by depth and blends over the base by its seam weight.
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        if outline:
            # Inverted hull: the mesh pushed out along its normals, only its back faces drawn, in black.
            ctx.enable(moderngl.CULL_FACE)
            ctx.cull_face = "front"
            self._draw_shaded(settings, builds, ranges, settings.outline_cm)
            ctx.cull_face = "back"
            ctx.disable(moderngl.CULL_FACE)
        self._draw_shaded(settings, builds, ranges, 0.0)
        self._linear.clear(1)
        self._nearest.clear(2)
        self._linear.clear(3)
        # The caller may reuse the array for the next frame: the next render uploads again.
        self._uploaded_frame = None
        # GL runs asynchronously: finish() separates drawing time from the read-back's copy.
        self._unlocked.finish()
        drawn = time.perf_counter()
        image = base_bgr.copy()
        self._unlocked.read_box(self._output, image, box)
        if timings is not None:
            timings.add("render", (drawn - started) * 1e3)
            timings.add("readback", (time.perf_counter() - drawn) * 1e3)
        return image

    def _surround(self, vertices: np.ndarray, pose: Pose, fitted: np.ndarray, fit_pose: Pose,
                  face_box: tuple[int, int, int, int],
                  frame_size: tuple[int, int]) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        """The surround grid's box and moved vertices (pixels) for this caricature over its frame, or
        None when the caricature moves no point of its outline (the frame around it stays as it is).
        ``face_box`` is the fitted face's pixel box, which the grid's box grows."""
        anchors = fit_pose.project(fitted[self._outline_rows])
        displacements = pose.project(vertices[self._outline_rows]) - anchors
        grid_box = surround_box(face_box, frame_size)
        positions = surround_positions(grid_box, anchors, displacements)
        return None if positions is None else (grid_box, positions)

    def _draw_fitted_depth(self, fitted: np.ndarray, fit_pose: Pose, triangles: np.ndarray) -> None:
        """The fitted face's depth in the frame's camera, and each fitted vertex's own, for the shading's
        test of what the frame shows (the same triangles as the drawing). At the bake's reduced size,
        a quarter of the pixels: a point drawn where the frame shows it passes the test anyway."""
        rows = fitted[self._vertex_ids]
        transform = model_to_clip(fit_pose, self._frame_size)
        clip_depth = rows @ transform[2, :3].astype(np.float64)
        self._fitted_position.write(np.ascontiguousarray(rows, "f4"))
        self._fitted_depth_values.write((clip_depth * 0.5 + 0.5).astype("f4"))
        selected = np.ascontiguousarray(self._faces[triangles])
        self._fitted_drawn.write(selected)
        program = self._depth_program
        program["model_to_clip"].write(_matrix_bytes(transform))
        self._depth_target.use()
        self._depth_target.clear(depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self._unlocked.draw_triangles(self._fitted_depth_vao, program, int(selected.size))

    def _draw_surround(self, grid_box: tuple[int, int, int, int], positions: np.ndarray,
                       frame_size: tuple[int, int]) -> None:
        """Draw the frame around the face, moved, into the picture the caricature is blended over."""
        ctx = self.ctx
        program = self._surround_program
        self._surround_position.write(positions.astype("f4"))
        self._surround_uv.write((grid_points(grid_box) / np.array(frame_size, np.float64)).astype("f4"))
        program["frame_size"].value = tuple(float(side) for side in frame_size)
        program["frame"].value = 0
        self._frame_texture.use(0)
        self._linear.use(0)
        self._surround_target.use()
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND | moderngl.CULL_FACE)
        self._unlocked.draw_triangles(self._surround_vao, program, 6 * GRID_CELLS * GRID_CELLS)
        self._linear.clear(0)

    def _draw_shaded(self, settings: RenderConfig, builds: tuple[str, ...], ranges: list[tuple[int, int]],
                     outline_cm: float) -> None:
        """Draw each build's index range in the settings' mode and style; ``outline_cm`` > 0 draws the
        outline's hull instead of the surface."""
        for build, (first, count) in zip(builds, ranges):
            if count == 0:
                continue
            program = self._shade_programs[build, settings.style]
            program["outline"].value = outline_cm > 0.0
            program["outline_width"].value = outline_cm
            self._unlocked.draw_triangles(self._shade_vaos[settings.mode, build, settings.style], program, count,
                                          first)

    def atlas_mask(self, vertex_flags: np.ndarray) -> np.ndarray:
        """Rasterise a per-vertex flag into the atlas; (V,) → (atlas H, atlas W) bool, bottom row first."""
        ctx = self.ctx
        flags = ctx.buffer(np.asarray(vertex_flags, "f4")[self._model_vertex_ids].tobytes())
        vao = ctx.vertex_array(self._mask_program, [(self._mask_uv, "2f", "atlas_uv"), (flags, "f", "seam")],
                               self._drawn)
        self._bake_target.use()
        self._bake_target.clear(0.0, 0.0, 0.0, 0.0)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND | moderngl.CULL_FACE)
        [(_, indices)] = self._select(None)
        vao.render(moderngl.TRIANGLES, vertices=indices)
        width, height = self.atlas_size
        red = np.frombuffer(self._bake_target.read(components=4), np.uint8).reshape(height, width, 4)[..., 0]
        vao.release()
        flags.release()
        return red >= 255

    def release(self) -> None:
        """Free the GL context and everything in it (a context passed in stays the caller's)."""
        if self._owns_context:
            self.ctx.release()
