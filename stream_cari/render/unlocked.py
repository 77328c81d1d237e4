"""The GL calls that wait or copy, made without holding Python's GIL.

moderngl holds the GIL for the whole of every call. On a software
rasteriser two calls take most of a frame: a draw (llvmpipe shades the
vertices and bins the triangles in the calling thread) and the finish that
waits for its rasteriser threads; the frame box's upload and read-back take
another millisecond or so. Held, they stall the thread that tracks and fits
the next frame; made through ctypes, which releases the GIL for every
foreign call, they let it run. Everything else (resources, uniforms, state)
stays with moderngl; these act on the context current in the calling thread.
"""

from __future__ import annotations

import ctypes
import ctypes.util

import moderngl
import numpy as np

from stream_cari.errors import RenderError

GL_TRIANGLES = 0x0004
GL_UNSIGNED_INT = 0x1405
GL_TEXTURE_2D = 0x0DE1
GL_RENDERBUFFER = 0x8D41
GL_TEXTURE0 = 0x84C0
GL_RGB = 0x1907
GL_UNSIGNED_BYTE = 0x1401
GL_READ_FRAMEBUFFER = 0x8CA8
GL_READ_FRAMEBUFFER_BINDING = 0x8CAA
GL_READ_BUFFER = 0x0C02
GL_COLOR_ATTACHMENT0 = 0x8CE0
GL_UNPACK_ROW_LENGTH = 0x0CF2
GL_UNPACK_ALIGNMENT = 0x0CF5
GL_PACK_ROW_LENGTH = 0x0D02
GL_PACK_ALIGNMENT = 0x0D05


class UnlockedGL:
    """``glFinish``, indexed draws, and the copies of image boxes in, out and between, through EGL's entry points.

    The copies hold the GIL in moderngl for as long as they take (about half
    a millisecond for a face's box); here they read and write the image's
    box in place, with the row length set, so neither side is copied first.

    Raises
    ------
    RenderError
        When libEGL or one of the entry points cannot be found.
    """

    def __init__(self) -> None:
        name = ctypes.util.find_library("EGL") or "libEGL.so.1"
        try:
            egl = ctypes.CDLL(name)
        except OSError as exc:
            raise RenderError(f"cannot load {name} for GL entry points ({exc})") from exc
        lookup = egl.eglGetProcAddress
        lookup.restype = ctypes.c_void_p
        lookup.argtypes = [ctypes.c_char_p]

        def entry(symbol: str, *argtypes):
            address = lookup(symbol.encode())
            if not address:
                raise RenderError(f"EGL does not provide {symbol}")
            return ctypes.CFUNCTYPE(None, *argtypes)(address)

        self._finish = entry("glFinish")
        self._use_program = entry("glUseProgram", ctypes.c_uint)
        self._bind_vertex_array = entry("glBindVertexArray", ctypes.c_uint)
        self._draw_elements = entry("glDrawElements", ctypes.c_uint, ctypes.c_int, ctypes.c_uint, ctypes.c_void_p)
        uint, int_, pointer = ctypes.c_uint, ctypes.c_int, ctypes.c_void_p
        self._active_texture = entry("glActiveTexture", uint)
        self._bind_texture = entry("glBindTexture", uint, uint)
        self._pixel_store = entry("glPixelStorei", uint, int_)
        self._tex_sub_image = entry("glTexSubImage2D", uint, int_, int_, int_, int_, int_, uint, uint, pointer)
        self._bind_framebuffer = entry("glBindFramebuffer", uint, uint)
        self._read_buffer = entry("glReadBuffer", uint)
        self._get_integer = entry("glGetIntegerv", uint, ctypes.POINTER(int_))
        self._read_pixels = entry("glReadPixels", int_, int_, int_, int_, uint, uint, pointer)
        self._copy_image = entry("glCopyImageSubData", *[ctypes.c_uint, ctypes.c_uint] + [ctypes.c_int] * 4,
                                 *[ctypes.c_uint, ctypes.c_uint] + [ctypes.c_int] * 4, *[ctypes.c_int] * 3)

    def finish(self) -> None:
        """Wait for every GL command so far (``ctx.finish()``, with the GIL released)."""
        self._finish()

    def draw_triangles(self, vao: moderngl.VertexArray, program: moderngl.Program, index_count: int,
                       first_index: int = 0) -> None:
        """``vao.render(TRIANGLES, vertices=index_count, first=first_index)`` for a VAO with a 4-byte index buffer."""
        self._use_program(program.glo)
        self._bind_vertex_array(vao.glo)
        self._draw_elements(GL_TRIANGLES, index_count, GL_UNSIGNED_INT, ctypes.c_void_p(4 * first_index))

    def copy_box(self, source: moderngl.Texture, target: moderngl.Renderbuffer,
                 box: tuple[int, int, int, int]) -> None:
        """Copy the texels ``x0, y0, x1, y1`` of a texture into the same place of a renderbuffer.

        moderngl's ``copy_framebuffer`` copies whole framebuffers; this copies
        only the box (``glCopyImageSubData``, OpenGL 4.3), and the two must
        have the same format.
        """
        x0, y0, x1, y1 = box
        self._copy_image(source.glo, GL_TEXTURE_2D, 0, x0, y0, 0, target.glo, GL_RENDERBUFFER, 0, x0, y0, 0,
                         x1 - x0, y1 - y0, 1)

    def write_box(self, texture: moderngl.Texture, image: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """Upload ``image[y0:y1, x0:x1]`` into the same texels of a 3-channel uint8 texture of the image's size.

        Binds the texture on the context's ``default_texture_unit``, the unit
        moderngl itself uses for uploads.
        """
        pointer = _box_pointer(image, box)
        x0, y0, x1, y1 = box
        self._active_texture(GL_TEXTURE0 + texture.ctx.default_texture_unit)
        self._bind_texture(GL_TEXTURE_2D, texture.glo)
        self._pixel_store(GL_UNPACK_ALIGNMENT, 1)
        self._pixel_store(GL_UNPACK_ROW_LENGTH, image.shape[1])
        self._tex_sub_image(GL_TEXTURE_2D, 0, x0, y0, x1 - x0, y1 - y0, GL_RGB, GL_UNSIGNED_BYTE, pointer)
        self._pixel_store(GL_UNPACK_ROW_LENGTH, 0)

    def read_box(self, framebuffer: moderngl.Framebuffer, image: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """Read the first colour attachment's pixels in ``box`` into ``image[y0:y1, x0:x1]`` (3 channels, uint8)."""
        pointer = _box_pointer(image, box)
        x0, y0, x1, y1 = box
        # The read framebuffer and its read buffer are put back as they were: moderngl keeps its own
        # idea of what is bound.
        was_bound, was_reading = ctypes.c_int(), ctypes.c_int()
        self._get_integer(GL_READ_FRAMEBUFFER_BINDING, ctypes.byref(was_bound))
        self._bind_framebuffer(GL_READ_FRAMEBUFFER, framebuffer.glo)
        self._get_integer(GL_READ_BUFFER, ctypes.byref(was_reading))
        self._read_buffer(GL_COLOR_ATTACHMENT0)
        self._pixel_store(GL_PACK_ALIGNMENT, 1)
        self._pixel_store(GL_PACK_ROW_LENGTH, image.shape[1])
        self._read_pixels(x0, y0, x1 - x0, y1 - y0, GL_RGB, GL_UNSIGNED_BYTE, pointer)
        self._pixel_store(GL_PACK_ROW_LENGTH, 0)
        self._read_buffer(was_reading.value)
        self._bind_framebuffer(GL_READ_FRAMEBUFFER, was_bound.value)


def _box_pointer(image: np.ndarray, box: tuple[int, int, int, int]) -> ctypes.c_void_p:
    """Address of pixel (x0, y0) of a C-contiguous (H, W, 3) uint8 image, the box checked to lie inside."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or not image.flags.c_contiguous:
        raise ValueError(f"image must be a C-contiguous (H, W, 3) uint8 array, got {image.dtype} {image.shape}")
    x0, y0, x1, y1 = box
    if not (0 <= x0 < x1 <= image.shape[1] and 0 <= y0 < y1 <= image.shape[0]):
        raise ValueError(f"box {box} must be non-empty and inside the {image.shape[1]}x{image.shape[0]} image")
    return ctypes.c_void_p(image.ctypes.data + (y0 * image.shape[1] + x0) * 3)
