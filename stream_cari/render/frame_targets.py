"""The frame-sized GL resources: made for the first frame, made again when the frame's size changes.

The frame as a texture (uploaded a box at a time), the depth of a mesh in
the frame's camera, the picture the caricature is drawn over and the output
it is drawn into. Every pass that draws from or into the frame shares them.
"""

from __future__ import annotations

import moderngl
import numpy as np

from stream_cari.render.projection import box_inside
from stream_cari.render.unlocked import UnlockedGL

#: The bake's visibility pass runs at this fraction of the frame's size: it only tells seen from
#: hidden, a quarter of the pixels about halves its time, and the kept texture differs only at
#: silhouettes (by more than 10 levels in 4 % of its texels).
BAKE_DEPTH_SCALE = 0.5


class FrameTargets:
    """Textures and framebuffers of one frame size, and which part of which frame the frame texture holds.

    Parameters
    ----------
    ctx : moderngl.Context
    unlocked : UnlockedGL
        Uploads the frame's boxes.
    steady : moderngl.Framebuffer
        A framebuffer that outlives these (bound while they are released).

    Attributes
    ----------
    size : tuple of int or None
        (width, height) in pixels of the resources; None before the first :meth:`ensure`.
    frame_texture : moderngl.Texture
        The frame, 3 × uint8, image rows as GL rows; shaders see R, G, B.
    camera_depth : moderngl.Texture
        Depth at BAKE_DEPTH_SCALE of the frame's size, drawn through :attr:`depth_target`.
    base_texture : moderngl.Texture
        The picture the caricature is drawn over, raw B, G, R, drawn into through :attr:`surround_target`.
    output : moderngl.Framebuffer
        The caricature's target: :attr:`output_colour` (B, G, R) and a depth renderbuffer.
    """

    def __init__(self, ctx: moderngl.Context, unlocked: UnlockedGL, steady: moderngl.Framebuffer) -> None:
        self._ctx = ctx
        self._unlocked = unlocked
        self._steady = steady
        self.size: tuple[int, int] | None = None
        self._uploaded_frame: np.ndarray | None = None
        self._uploaded_box: tuple[int, int, int, int] | None = None

    def ensure(self, size: tuple[int, int]) -> None:
        """Make the resources for frames of ``size`` (width, height) unless they are of that size already."""
        if size == self.size:
            return
        if self.size is not None:
            # Bind a framebuffer that stays: moderngl rebinds the current one after creating a new one,
            # and rebinding a released framebuffer is a GL error.
            self._steady.use()
            for resource in (self.frame_texture, self.camera_depth, self.depth_target, self.surround_target,
                             self.base_texture, self.output, self.output_colour, self.output_depth):
                resource.release()
            # Until the new ones are made: a size the GL cannot make leaves none, not released ones in use.
            self.size = None
        ctx = self._ctx
        self._uploaded_frame = None
        self.frame_texture = ctx.texture(size, 3, alignment=1)
        self.frame_texture.swizzle = "BGR1"  # frames arrive as OpenCV's B, G, R; shaders see R, G, B
        depth_size = (max(round(size[0] * BAKE_DEPTH_SCALE), 1), max(round(size[1] * BAKE_DEPTH_SCALE), 1))
        self.camera_depth = ctx.depth_texture(depth_size)
        self.camera_depth.compare_func = ""
        self.camera_depth.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.depth_target = ctx.framebuffer(depth_attachment=self.camera_depth)
        # The picture the caricature is drawn over, raw B, G, R: the shader blends over it, and it is
        # copied into the output first so the pixels the mesh leaves are the picture's, byte for byte.
        self.base_texture = ctx.texture(size, 3, alignment=1)
        # The surround's warp draws the frame around the face, moved, into that picture.
        self.surround_target = ctx.framebuffer(color_attachments=[self.base_texture])
        self.output_colour = ctx.renderbuffer(size, 3)
        self.output_depth = ctx.depth_renderbuffer(size)
        self.output = ctx.framebuffer(color_attachments=[self.output_colour], depth_attachment=self.output_depth)
        self.size = size

    def upload_frame(self, frame_bgr: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """Upload the part of the frame (H, W, 3) uint8 BGR in pixel ``box``: the only texels a pass samples."""
        height, width = frame_bgr.shape[:2]
        self.ensure((width, height))
        # A bake and the render that follows it draw from the same frame and fit: upload it once.
        if frame_bgr is self._uploaded_frame and box_inside(box, self._uploaded_box):
            return
        x0, y0, x1, y1 = box
        if x1 > x0 and y1 > y0:
            self._unlocked.write_box(self.frame_texture, np.ascontiguousarray(frame_bgr, np.uint8), box)
        self._uploaded_frame, self._uploaded_box = frame_bgr, box

    def forget_frame(self) -> None:
        """Upload the next frame given, even the same array: its caller may have rewritten it."""
        self._uploaded_frame = None
