"""The GL calls that wait, made without holding Python's GIL.

moderngl holds the GIL for the whole of every call. On a software
rasteriser two calls take most of a frame: a draw (llvmpipe shades the
vertices and bins the triangles in the calling thread) and the finish that
waits for its rasteriser threads. Held, they stall the thread that tracks and
fits the next frame; made through ctypes, which releases the GIL for every
foreign call, they let it run. Everything else (resources, uniforms, state)
stays with moderngl; these act on the context current in the calling thread.
"""

from __future__ import annotations

import ctypes
import ctypes.util

import moderngl

from stream_cari.errors import RenderError

GL_TRIANGLES = 0x0004
GL_UNSIGNED_INT = 0x1405
GL_TEXTURE_2D = 0x0DE1
GL_RENDERBUFFER = 0x8D41


class UnlockedGL:
    """``glFinish``, indexed triangle draws and texture-to-renderbuffer copies through EGL's entry points.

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
        self._copy_image = entry("glCopyImageSubData", *[ctypes.c_uint, ctypes.c_uint] + [ctypes.c_int] * 4,
                                 *[ctypes.c_uint, ctypes.c_uint] + [ctypes.c_int] * 4, *[ctypes.c_int] * 3)

    def finish(self) -> None:
        """Wait for every GL command so far (``ctx.finish()``, with the GIL released)."""
        self._finish()

    def draw_triangles(self, vao: moderngl.VertexArray, program: moderngl.Program, index_count: int) -> None:
        """``vao.render(TRIANGLES, vertices=index_count)`` for a VAO with a 4-byte index buffer."""
        self._use_program(program.glo)
        self._bind_vertex_array(vao.glo)
        self._draw_elements(GL_TRIANGLES, index_count, GL_UNSIGNED_INT, None)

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
