"""Shader sources: loaded from the packaged ``shaders/`` folder; compile errors name file and line."""

from __future__ import annotations

import re
from importlib import resources

import moderngl

from stream_cari.errors import RenderError

SHADER_PACKAGE = "stream_cari.shaders"
#: Mesa and most drivers report "<source>:<line>(<column>): message"; NVIDIA "<source>(<line>) : message".
_LOCATION = re.compile(r"^\s*(?:ERROR:\s*)?(\d+)[:(](\d+)\)?(?:\((\d+)\))?\s*:?\s*(.*)$")


def shader_source(name: str) -> str:
    """The text of ``shaders/<name>``.

    Raises
    ------
    RenderError
        When the file is not in the package.
    """
    path = resources.files(SHADER_PACKAGE).joinpath(name)
    if not path.is_file():
        raise RenderError(f"shader shaders/{name} is missing from the installed package")
    return path.read_text()


def describe_compile_error(message: str, names: tuple[str, ...]) -> str:
    """Rewrite a driver's compile log so each line starts with ``shaders/<file>:<line>``.

    ``names`` are the files in the order the driver saw them; each stage is
    compiled from one file, so a log's source number is always 0 and the
    stage is told by the log's own header (moderngl prints it).
    """
    stage_file = {"vertex_shader": names[0], "fragment_shader": names[-1]}
    current = names[0]
    lines = []
    for line in message.splitlines():
        for stage, file_name in stage_file.items():
            if stage in line.replace(" ", "_").lower():
                current = file_name
        match = _LOCATION.match(line)
        if match:
            lines.append(f"shaders/{current}:{match.group(2)}: {match.group(4).strip()}")
    if lines:
        return "; ".join(lines)
    return message.strip().splitlines()[-1] if message.strip() else "unknown error"


def with_defines(source: str, defines: tuple[str, ...]) -> str:
    """``source`` with ``#define NAME`` for each of ``defines`` after its ``#version`` line.

    A ``#line 2`` follows them, so the compiler still numbers the file's own
    lines as the file does.
    """
    if not defines:
        return source
    version, rest = source.split("\n", 1)
    return "\n".join([version, *(f"#define {name}" for name in defines), "#line 2", rest])


def load_program(ctx: moderngl.Context, vertex: str, fragment: str, defines: tuple[str, ...] = ()) -> moderngl.Program:
    """Compile and link ``shaders/<vertex>`` with ``shaders/<fragment>``, both with ``defines`` set.

    Raises
    ------
    RenderError
        With ``shaders/<file>:<line>: <message>`` for each reported problem.
    """
    try:
        return ctx.program(vertex_shader=with_defines(shader_source(vertex), defines),
                           fragment_shader=with_defines(shader_source(fragment), defines))
    except moderngl.Error as exc:
        raise RenderError(f"shader compile failed: {describe_compile_error(str(exc), (vertex, fragment))}") from exc
