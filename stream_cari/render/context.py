"""The one place an OpenGL context is made: offscreen, through EGL (no display needed).

On machines without a GPU, Mesa's llvmpipe provides OpenGL 4.5 in software.
"""

from __future__ import annotations

import moderngl

from stream_cari.errors import RenderError

#: GLSL 3.30 is all the shaders use.
REQUIRED_GL = 330
GL_PACKAGES = "libegl1 libgl1 libgbm1 libgl1-mesa-dri"


def create_context() -> moderngl.Context:
    """A standalone (offscreen) moderngl context on EGL.

    Raises
    ------
    RenderError
        When EGL or a capable driver is missing, naming the packages to install.
    """
    try:
        return moderngl.create_standalone_context(backend="egl", require=REQUIRED_GL)
    except Exception as exc:  # moderngl raises plain Exception subclasses from its loaders
        raise RenderError(
            f"no offscreen OpenGL {REQUIRED_GL // 100}.{REQUIRED_GL % 100 // 10} context through EGL ({exc}); "
            f"install Mesa's EGL and drivers (Debian/Ubuntu: apt-get install {GL_PACKAGES})") from exc
