"""The one place an OpenGL context is made: offscreen, through EGL (no display needed).

On machines without a GPU, Mesa's llvmpipe provides OpenGL 4.5 in software.
"""

from __future__ import annotations

import os

import moderngl

from stream_cari.errors import RenderError

#: GLSL 3.30 is all the shaders use.
REQUIRED_GL = 330
GL_PACKAGES = "libegl1 libgl1 libgbm1 libgl1-mesa-dri"
#: llvmpipe's rasteriser threads (read when Mesa starts; the environment's value wins). None (0): the
#: GL thread rasterises itself when it waits for the drawing, without the GIL (``render/unlocked.py``).
#: The other core already tracks the next frame and encodes the last, so rasteriser threads of
#: llvmpipe's own (its default is one per core) would only compete with them (README, "Speed"). No
#: effect on a GPU.
LLVMPIPE_THREADS = "0"


def create_context() -> moderngl.Context:
    """A standalone (offscreen) moderngl context on EGL.

    Sets ``LP_NUM_THREADS`` to ``LLVMPIPE_THREADS`` unless the environment
    already does (it counts only before the process's first context).

    Raises
    ------
    RenderError
        When EGL or a capable driver is missing, naming the packages to install.
    """
    os.environ.setdefault("LP_NUM_THREADS", LLVMPIPE_THREADS)
    try:
        return moderngl.create_standalone_context(backend="egl", require=REQUIRED_GL)
    except Exception as exc:  # moderngl raises plain Exception subclasses from its loaders
        raise RenderError(
            f"no offscreen OpenGL {REQUIRED_GL // 100}.{REQUIRED_GL % 100 // 10} context through EGL ({exc}); "
            f"install Mesa's EGL and drivers (Debian/Ubuntu: apt-get install {GL_PACKAGES})") from exc
