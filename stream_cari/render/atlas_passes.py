"""The passes that draw the mesh unrolled into its texture atlas, and read the atlas back.

* :meth:`AtlasPasses.bake` — the fitted mesh's depth from the frame's
  camera, then each atlas texel sampling the frame where it is visible: what
  :class:`~stream_cari.texture.face_texture.FaceTexture` keeps of the frame.
* :meth:`AtlasPasses.mask` — a per-vertex flag rasterised into the atlas.

Both draw into one atlas-sized framebuffer, which outlives the frame-sized ones.
"""

from __future__ import annotations

import moderngl
import numpy as np

from stream_cari.render.frame_targets import FrameTargets
from stream_cari.render.mesh_buffers import MeshBuffers
from stream_cari.render.projection import DEPTH_HALF_RANGE_CM, drawn_box, matrix_bytes, model_to_clip
from stream_cari.render.shaders import load_program
from stream_cari.render.unlocked import UnlockedGL
from stream_cari.types import Pose

#: How far behind the visible surface (cm) a texel still counts as seen (depth precision, TPS smoothing).
BAKE_DEPTH_TOLERANCE_CM = 0.4


class AtlasPasses:
    """The bake's and the mask's programs and vertex arrays, and the atlas-sized framebuffer they draw into.

    Parameters
    ----------
    ctx : moderngl.Context
    unlocked : UnlockedGL
    mesh : MeshBuffers
        The drawn mesh, whose buffers the passes draw.
    atlas_size : tuple of int
        (width, height) of the atlas in texels.
    depth_program : moderngl.Program
        ``depth.vert``/``depth.frag``: the bake's visibility pass.
    nearest, linear : moderngl.Sampler
        Samplers without repeat, of nearest and linear filtering.

    Attributes
    ----------
    target : moderngl.Framebuffer
        The atlas-sized framebuffer (one RGBA uint8 colour texture).
    """

    def __init__(self, ctx: moderngl.Context, unlocked: UnlockedGL, mesh: MeshBuffers, atlas_size: tuple[int, int],
                 depth_program: moderngl.Program, nearest: moderngl.Sampler, linear: moderngl.Sampler) -> None:
        self._ctx = ctx
        self._unlocked = unlocked
        self._mesh = mesh
        self._atlas_size = atlas_size
        self._depth_program = depth_program
        self._nearest, self._linear = nearest, linear
        self._bake_program = load_program(ctx, "bake.vert", "bake.frag")
        self._mask_program = load_program(ctx, "mask.vert", "mask.frag")
        self._depth_vao = ctx.vertex_array(depth_program, [(mesh.position, "3f", "position")], mesh.indices)
        self._bake_vao = ctx.vertex_array(self._bake_program, [
            (mesh.position, "3f", "position"), (mesh.normal, "3f", "normal"), (mesh.uv, "2f", "atlas_uv")],
            mesh.indices)
        self.target = ctx.framebuffer(color_attachments=[ctx.texture(atlas_size, 4)])

    def bake(self, targets: FrameTargets, frame_bgr: np.ndarray, vertices: np.ndarray, normals: np.ndarray,
             pose: Pose, facing: np.ndarray | None = None) -> np.ndarray:
        """What the frame shows of each atlas texel (:meth:`FaceRenderer.bake
        <stream_cari.render.renderer.FaceRenderer.bake>`), drawing the visibility pass in ``targets``."""
        ctx = self._ctx
        targets.upload_frame(frame_bgr, drawn_box(pose, vertices, 0.0, (frame_bgr.shape[1], frame_bgr.shape[0])))
        self._mesh.upload(vertices, normals)
        transform = matrix_bytes(model_to_clip(pose, targets.size))
        self._depth_program["model_to_clip"].write(transform)
        targets.depth_target.use()
        targets.depth_target.clear(depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        [(_, indices)] = self._mesh.select(facing)
        self._unlocked.draw_triangles(self._depth_vao, self._depth_program, indices)

        program = self._bake_program
        program["model_to_clip"].write(transform)
        program["rotation"].write(matrix_bytes(pose.rotation))
        program["depth_tolerance"].value = BAKE_DEPTH_TOLERANCE_CM / (2.0 * DEPTH_HALF_RANGE_CM)
        program["frame"].value = 0
        program["camera_depth"].value = 1
        targets.frame_texture.use(0)
        self._linear.use(0)
        targets.camera_depth.use(1)
        self._nearest.use(1)
        self.target.use()
        self.target.clear(0.0, 0.0, 0.0, 0.0)
        ctx.disable(moderngl.DEPTH_TEST)
        self._unlocked.draw_triangles(self._bake_vao, program, indices)
        self._unlocked.finish()
        self._linear.clear(0)
        self._nearest.clear(1)
        width, height = self._atlas_size
        return np.frombuffer(self.target.read(components=4), np.uint8).reshape(height, width, 4)

    def mask(self, vertex_flags: np.ndarray) -> np.ndarray:
        """Rasterise a per-vertex flag into the atlas; (V,) → (atlas H, atlas W) bool, bottom row first."""
        ctx = self._ctx
        flags = ctx.buffer(np.asarray(vertex_flags, "f4")[self._mesh.vertex_ids].tobytes())
        vao = ctx.vertex_array(self._mask_program, [(self._mesh.uv, "2f", "atlas_uv"), (flags, "f", "seam")],
                               self._mesh.indices)
        self.target.use()
        self.target.clear(0.0, 0.0, 0.0, 0.0)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND | moderngl.CULL_FACE)
        [(_, indices)] = self._mesh.select(None)
        vao.render(moderngl.TRIANGLES, vertices=indices)
        width, height = self._atlas_size
        red = np.frombuffer(self.target.read(components=4), np.uint8).reshape(height, width, 4)[..., 0]
        vao.release()
        flags.release()
        return red >= 255
