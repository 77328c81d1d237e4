"""The face renderer: GL buffers made once per topology, per frame only positions, normals and textures.

Two jobs per frame (see ``shaders/README.md`` for the conventions):

* :meth:`FaceRenderer.bake` — the fitted mesh's depth from the camera, then
  the mesh unrolled into the atlas, each texel sampling the frame where it is
  visible; read back as colour + frontality for :class:`~stream_cari.warp.
  texture.FaceTexture` (:mod:`stream_cari.render.atlas_passes`).
* :meth:`FaceRenderer.render` — the caricature, textured and lit, blended
  over the frame (overlay) or a background (avatar) in its fragment shader,
  inside its bounding box. In overlay mode every surface the frame shows is
  coloured from the frame where the fitted face is (projective texturing,
  eq. 8, unlit), and the frame around the face is moved with it by a grid
  whose border stays put (:mod:`stream_cari.render.surround_pass`): with no
  exaggeration the output is the frame itself.

Here: the shading's programs and vertex arrays, the fitted face's depth for
its test of what the frame hides, and the order of a render's passes. The
mesh's buffers are :mod:`stream_cari.render.mesh_buffers`', the frame-sized
resources :mod:`stream_cari.render.frame_targets`', the camera matrix and
pixel boxes :mod:`stream_cari.render.projection`'s (numpy).
"""

from __future__ import annotations

import time

import moderngl
import numpy as np

from stream_cari.config import RenderConfig
from stream_cari.model.atlas import Atlas
from stream_cari.model.drawn_mesh import DrawnMesh, full_mesh
from stream_cari.model.face_model import FaceModel
from stream_cari.model.geometry import triangle_normals
from stream_cari.render.atlas_passes import AtlasPasses
from stream_cari.render.context import create_context
from stream_cari.render.frame_targets import FrameTargets
from stream_cari.render.mesh_buffers import MeshBuffers
from stream_cari.render.projection import (DEPTH_HALF_RANGE_CM, drawn_box, grown_box, matrix_bytes, model_to_clip,
                                           union_box)
from stream_cari.render.shaders import load_program
from stream_cari.render.surround_pass import SurroundPass
from stream_cari.render.unlocked import UnlockedGL
from stream_cari.timings import FrameTimings
from stream_cari.types import Pose

#: Light from the camera (camera space, towards the light): a surface facing the camera keeps its
#: texture's colour exactly — the texture already holds the frame's shading — and surfaces the
#: caricature turns away darken, which is what shows its new shape.
LIGHT_DIRECTION = (0.0, 0.0, 1.0)
#: Overlay: how far (cm) behind the fitted face's surface in the frame a point of it still counts as
#: shown there; what lies deeper, hidden (a cheek behind the nose lies 2–3 cm deeper), takes the kept
#: texture. The depth is the bake's, at half the frame's size, where a cheek seen at a grazing angle
#: falls by more than 0.4 cm within one texel.
OCCLUSION_TOLERANCE_CM = 1.0
#: Overlay: where the fitted face's depth in the frame, filtered, is past this, the frame shows no face
#: (the depth target is cleared to 1, the far end of its range; a face lies within about 0.33–0.67). What
#: the frame hides and the caricature draws there is left out, so the frame moved round the face shows:
#: on a turned head the exaggeration brings into view some of the side of the head past the face's
#: silhouette in the frame, which the kept texture saw edge-on too, and drawn from it a sliver of skin
#: stood off the far cheek with background between (obama, turned 27°, from strength 1). Skin a nose
#: made smaller uncovers, where the frame shows the face, keeps the kept texture.
NO_FACE_DEPTH = 0.75
#: Texels uploaded beyond the box a pass draws in: a linear filter at its edge reads one beyond.
SAMPLED_MARGIN_PX = 2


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
        ctx = self.ctx
        mesh = self._mesh = MeshBuffers(ctx, model.vertex_count, atlas, drawn, mesh_rows)
        vertex_ids, faces = drawn.vertex_ids, drawn.faces
        #: The drawn triangles in mesh rows, shape (K, 3): what ``facing`` masks refer to.
        self.triangles = mesh.triangles
        count = vertex_ids.size
        overlay_seam_buffer = ctx.buffer(np.asarray(overlay_seam, "f4")[vertex_ids].tobytes())
        seam_everywhere = ctx.buffer(np.ones(count, "f4").tobytes())
        live_buffer = ctx.buffer(np.asarray(live, "f4")[vertex_ids].tobytes())
        occludable = np.ones(model.vertex_count, np.float32) if occludable is None else occludable
        occludable_buffer = ctx.buffer(np.asarray(occludable, "f4")[vertex_ids].tobytes())
        self._frame_uv = ctx.buffer(reserve=count * 8, dynamic=True)
        # Overlay's occlusion test: the fitted mesh for its depth in the frame's camera, and each vertex's.
        self._fitted_position = ctx.buffer(reserve=count * 12, dynamic=True)
        self._fitted_depth_values = ctx.buffer(reserve=count * 4, dynamic=True)
        self._overlay_triangles = np.asarray(overlay_triangles, bool)[drawn.source]
        # Rows of the vertices each mode can draw: the read-back box is theirs. Overlay mode leaves out
        # the back of the head and the neck, which more than double a frontal face's box.
        self._mode_rows = {"overlay": np.unique(self.triangles[self._overlay_triangles]),
                           "avatar": np.unique(self.triangles)}
        # Rows of the triangles that can take colour from the frame: all a render uploads of it (in
        # overlay mode every drawn one, projectively).
        self._live_rows = {"overlay": self._mode_rows["overlay"], "avatar": np.unique(
            self.triangles[(np.asarray(live)[vertex_ids][faces] > 0.0).any(axis=1)])}
        # The fitted depth pass's own triangles: rewriting the shading's index buffer while a draw from it
        # is queued would wait for that draw.
        self._fitted_drawn = ctx.buffer(reserve=mesh.faces.nbytes, dynamic=True)

        self._nearest = ctx.sampler(filter=(moderngl.NEAREST, moderngl.NEAREST), repeat_x=False, repeat_y=False)
        self._linear = ctx.sampler(filter=(moderngl.LINEAR, moderngl.LINEAR), repeat_x=False, repeat_y=False)
        self._depth_program = load_program(ctx, "depth.vert", "depth.frag")
        self._atlas = AtlasPasses(ctx, self._unlocked, mesh, atlas.size, self._depth_program, self._nearest,
                                  self._linear)
        # The atlas passes' framebuffer outlives the frame-sized ones.
        self._targets = FrameTargets(ctx, self._unlocked, self._atlas.target)
        self._surround = SurroundPass(ctx, self._unlocked, self.triangles[self._overlay_triangles],
                                      model.neutral[mesh.rows], self._linear)
        # The shading program in four builds, keyed (build, style): blending over the picture under
        # it, or without the picture ("opaque") for the triangles whose corners all have seam weight 1
        # (four fifths of overlay mode's face, all of avatar mode's); each textured or cartoon.
        # llvmpipe runs both sides of a branch, so a build without the fetch, or without the cartoon's
        # lines, is what skips that work (README, "Speed").
        self._shade_programs = {
            (build, style): load_program(ctx, "shade.vert", "shade.frag", defines)
            for build, build_defines in (("blended", ()), ("opaque", ("OPAQUE",)))
            for style, defines in (("textured", build_defines), ("cartoon", (*build_defines, "CARTOON")))}
        self._fitted_depth_vao = ctx.vertex_array(self._depth_program, [(self._fitted_position, "3f", "position")],
                                                  self._fitted_drawn)
        shade_inputs = [(mesh.position, "3f", "position"), (mesh.normal, "3f", "normal"), (mesh.uv, "2f", "atlas_uv"),
                        (self._frame_uv, "2f", "frame_uv"), (live_buffer, "f", "live"),
                        (self._fitted_depth_values, "f", "fitted_depth"), (occludable_buffer, "f", "occludable")]
        overlay_seam_input = (overlay_seam_buffer, "f", "seam")
        self._shade_vaos = {
            ("overlay", build, style): ctx.vertex_array(program, [*shade_inputs, overlay_seam_input], mesh.indices)
            for (build, style), program in self._shade_programs.items()}
        self._shade_vaos.update({
            ("avatar", build, style): ctx.vertex_array(program, [*shade_inputs, (seam_everywhere, "f", "seam")],
                                                       mesh.indices)
            for (build, style), program in self._shade_programs.items() if build == "opaque"})
        #: Per drawn triangle, whether overlay mode draws it opaque (every corner's seam weight 1).
        self._overlay_opaque = (np.asarray(overlay_seam, np.float32)[vertex_ids][faces] >= 1.0).all(axis=1)
        start, stop = model.part_ranges["face"]
        #: Per drawn triangle, whether it is the face's skin: only skin the frame sees from behind can come
        #: into view past the face's silhouette (the eyeballs' and the mouth socket's backs stay behind it).
        self._skin = ((vertex_ids[faces] >= start) & (vertex_ids[faces] < stop)).all(axis=1)

        width, height = atlas.size
        self._atlas_texture = ctx.texture((width, height), 3, alignment=1)
        self._atlas_texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self._atlas_texture.repeat_x = self._atlas_texture.repeat_y = False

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
        return self._atlas.bake(self._targets, frame_bgr, vertices, normals, pose, facing)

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
        targets = self._targets
        height, width = base_bgr.shape[:2]
        targets.ensure((width, height))
        box = drawn_box(pose, vertices[self._mode_rows[settings.mode]], settings.outline_cm, (width, height))
        x0, y0, x1, y1 = box
        if x1 <= x0 or y1 <= y0:
            return base_bgr.copy()
        self._mesh.upload(vertices, normals)
        overlay = settings.mode == "overlay"
        live = frame_bgr is not None and fitted is not None and fit_pose is not None
        # Overlay over the frame it was fitted to: coloured from that frame, and its surroundings moved.
        projective = overlay and live
        # Where the fitted face can take colour from the frame (in overlay mode, all it draws).
        fitted_box = drawn_box(fit_pose, fitted[self._live_rows[settings.mode]], 0.0, (width, height)) if live else None
        surround = (self._surround.place(vertices, pose, fitted, fit_pose, fitted_box, (width, height))
                    if projective else None)
        surround_box_ = surround[0] if surround is not None else None
        box = union_box(box, surround_box_)
        if live:
            # The render samples the frame only there, and around the face (with the texels beside the
            # surround's edge that its linear filter reaches).
            targets.upload_frame(frame_bgr, union_box(fitted_box, grown_box(surround_box_, SAMPLED_MARGIN_PX,
                                                                            (width, height))))
            frame_width, frame_height = frame_bgr.shape[1], frame_bgr.shape[0]
            frame_uv = fit_pose.project(fitted[self._mesh.vertex_rows]) / np.array([frame_width, frame_height])
            self._frame_uv.write(frame_uv.astype("f4"))
        # Only the box is blended and read back: image rows are GL rows here (see model_to_clip).
        base_bgr = np.ascontiguousarray(base_bgr, np.uint8)
        # The surround's grid covers its box whole: when that is all the box, nothing under it is the base's.
        if surround is None or box != surround[0]:
            self._unlocked.write_box(targets.base_texture, base_bgr, box)
        if surround is not None:
            self._surround.draw(*surround, (width, height), targets)
        # The copy first, while no drawing is pending on the output (a copy waits for that), then a
        # clear of the depth alone.
        self._unlocked.copy_box(targets.base_texture, targets.output_colour, box)
        targets.output.color_mask = (False, False, False, False)
        targets.output.clear(depth=1.0)
        targets.output.color_mask = (True, True, True, True)
        targets.output.use()
        outline = settings.style == "cartoon" and settings.outline_cm > 0.0
        triangles = self._overlay_triangles if overlay else np.ones(len(self._mesh.faces), bool)
        if facing is not None and not outline:
            triangles = triangles & facing
        if projective:
            self._draw_fitted_depth(fitted, fit_pose, triangles)
            targets.output.use()
        if overlay:
            builds = ("opaque", "blended")
            opaque = self._overlay_opaque
            if projective:
                # What the frame sees from behind may come into view where the frame shows no face, and only
                # the blended build leaves such fragments out (a turned face's far side; its discard makes
                # llvmpipe shade every fragment that build draws, hidden ones too, so only these go there).
                opaque = opaque & ~(self._skin & self._facing_away(fitted, fit_pose))
            ranges = self._mesh.select(triangles & opaque, triangles & ~opaque)
        else:
            builds = ("opaque",)
            ranges = self._mesh.select(triangles)
        transform = matrix_bytes(model_to_clip(pose, targets.size))
        for build in builds:
            program = self._shade_programs[build, settings.style]
            program["model_to_clip"].write(transform)
            program["rotation"].write(matrix_bytes(pose.rotation))
            program["use_frame"].value = live
            program["projective"].value = projective
            program["depth_tolerance"].value = OCCLUSION_TOLERANCE_CM / (2.0 * DEPTH_HALF_RANGE_CM)
            program["fitted_depth_map"].value = 3
            program["fit_rotation"].write(matrix_bytes(fit_pose.rotation if live else pose.rotation))
            program["light_direction"].value = LIGHT_DIRECTION
            program["ambient"].value = settings.ambient
            program["atlas"].value = 0
            program["frame"].value = 1
            if build == "blended":
                program["picture"].value = 2
                program["no_face_depth"].value = NO_FACE_DEPTH
        self._atlas_texture.use(0)
        targets.frame_texture.use(1)
        self._linear.use(1)
        targets.base_texture.use(2)
        self._nearest.use(2)
        # The fitted face's depth, drawn for this render (a bake before it has read its own), filtered:
        # the test fades across a texel rather than stepping.
        targets.camera_depth.use(3)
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
        targets.forget_frame()
        # GL runs asynchronously: finish() separates drawing time from the read-back's copy.
        self._unlocked.finish()
        drawn = time.perf_counter()
        image = base_bgr.copy()
        self._unlocked.read_box(targets.output, image, box)
        if timings is not None:
            timings.add("render", (drawn - started) * 1e3)
            timings.add("readback", (time.perf_counter() - drawn) * 1e3)
        return image

    def _facing_away(self, mesh: np.ndarray, pose: Pose) -> np.ndarray:
        """Which drawn triangles (:attr:`triangles`) of ``mesh`` face away from ``pose``'s camera; (K,) bool."""
        return triangle_normals(mesh, self.triangles) @ pose.rotation[2] < 0.0

    def _draw_fitted_depth(self, fitted: np.ndarray, fit_pose: Pose, triangles: np.ndarray) -> None:
        """The fitted face's depth in the frame's camera, and each fitted vertex's own, for the shading's
        test of what the frame shows (the same triangles as the drawing). At the bake's reduced size,
        a quarter of the pixels: a point drawn where the frame shows it passes the test anyway."""
        rows = fitted[self._mesh.vertex_rows]
        transform = model_to_clip(fit_pose, self._targets.size)
        clip_depth = rows @ transform[2, :3].astype(np.float64)
        self._fitted_position.write(np.ascontiguousarray(rows, "f4"))
        self._fitted_depth_values.write((clip_depth * 0.5 + 0.5).astype("f4"))
        selected = np.ascontiguousarray(self._mesh.faces[triangles])
        self._fitted_drawn.write(selected)
        program = self._depth_program
        program["model_to_clip"].write(matrix_bytes(transform))
        self._targets.depth_target.use()
        self._targets.depth_target.clear(depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self._unlocked.draw_triangles(self._fitted_depth_vao, program, int(selected.size))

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
        return self._atlas.mask(vertex_flags)

    def release(self) -> None:
        """Free the GL context and everything in it (a context passed in stays the caller's)."""
        if self._owns_context:
            self.ctx.release()
