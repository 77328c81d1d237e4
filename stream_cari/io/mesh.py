"""Writing a textured face mesh: Wavefront OBJ (our own writer) or binary glTF (trimesh).

Both files are in metres (glTF's unit, and what Blender assumes for OBJ),
+y up, +z out of the face — ICT's model space scaled from centimetres. Texture
coordinates follow OBJ/glTF conventions as trimesh writes them. Files are
written under a temporary name and renamed into place, all of a mesh's files
together.
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import PIL.Image

from stream_cari.errors import OutputError
from stream_cari.io.atomic import Output, Publication
from stream_cari.model.atlas import split_seams

MESH_SUFFIXES = (".obj", ".glb")
CM_TO_M = 0.01
MATERIAL_NAME = "face"


def obj_text(vertices_m: np.ndarray, uvs: np.ndarray, triangles: np.ndarray, triangle_uvs: np.ndarray,
             material_library: str | None = None) -> str:
    """An OBJ file's text: ``v``, ``vt`` and ``f v/vt`` records (1-based), optionally with a material."""
    out = io.StringIO()
    out.write("# stream-cari face mesh; metres, +y up, +z out of the face\n")
    if material_library is not None:
        out.write(f"mtllib {material_library}\nusemtl {MATERIAL_NAME}\n")
    np.savetxt(out, vertices_m, fmt="v %.6f %.6f %.6f")
    np.savetxt(out, uvs, fmt="vt %.6f %.6f")
    corners = np.stack([triangles + 1, triangle_uvs + 1], axis=2).reshape(-1, 6)
    np.savetxt(out, corners, fmt="f %d/%d %d/%d %d/%d")
    return out.getvalue()


def check_mesh_path(path: Path | None) -> None:
    """Refuse an unknown mesh format before any work is done (``None`` passes)."""
    if path is not None and Path(path).suffix.lower() not in MESH_SUFFIXES:
        raise OutputError(f"mesh {path}: unknown format {Path(path).suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")


def mesh_outputs(path: Path, role: str = "--mesh") -> list[Output]:
    """Every file :func:`write_mesh` writes for ``path``: an OBJ's material and texture beside it too."""
    path = Path(path)
    outputs = [Output(role, path)]
    if path.suffix.lower() == ".obj":
        outputs += [Output(f"{role}'s texture", path.with_name(f"{path.stem}_texture.png")),
                    Output(f"{role}'s material", path.with_name(f"{path.stem}.mtl"))]
    return outputs


def write_mesh(path: Path, vertices_cm: np.ndarray, triangles: np.ndarray, triangle_uvs: np.ndarray,
               uvs: np.ndarray, texture_rgb: np.ndarray | None = None, publication: Publication | None = None) -> None:
    """Write a mesh as ``.obj`` or ``.glb``, chosen by the suffix (the files of :func:`mesh_outputs`).

    Parameters
    ----------
    path : Path
    vertices_cm : ndarray, shape (V, 3)
        Model space, centimetres (written in metres).
    triangles, triangle_uvs : ndarray, shape (F, 3), int
    uvs : ndarray, shape (T, 2)
        Texture coordinates, (0, 0) at the bottom-left.
    texture_rgb : ndarray, shape (H, W, 3), uint8, optional
        The texture, bottom row first (GL order). Embedded in a ``.glb``;
        beside an ``.obj`` as ``NAME.mtl`` and ``NAME_texture.png``.
    publication : Publication, optional
        Written aside into it, to be published with a command's other
        outputs; without one the files are published here, together.

    Raises
    ------
    OutputError
        Unknown suffix, or a folder or write that fails; nothing is left
        under the files' names.
    """
    path = Path(path)
    check_mesh_path(path)
    if publication is None:
        with Publication() as own:
            write_mesh(path, vertices_cm, triangles, triangle_uvs, uvs, texture_rgb, own)
        return
    vertices_m = np.asarray(vertices_cm, np.float64) * CM_TO_M
    # Image files hold the top row first.
    picture = None if texture_rgb is None else np.ascontiguousarray(texture_rgb[::-1])
    if path.suffix.lower() == ".obj":
        library = None
        if picture is not None:
            image_name, library = f"{path.stem}_texture.png", f"{path.stem}.mtl"
            encoded, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
            if not encoded:
                raise OutputError(f"mesh {path}: the texture could not be encoded")
            publication.add_bytes(path.with_name(image_name), png.tobytes())
            material = f"newmtl {MATERIAL_NAME}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {image_name}\n"
            publication.add_bytes(path.with_name(library), material.encode())
        payload = obj_text(vertices_m, uvs, triangles, triangle_uvs, library).encode()
    else:
        # Imported here, for the one output that needs it: importing trimesh at the top would add a
        # large share to every command's start-up.
        import trimesh

        vertex_ids, uv_ids, faces = split_seams(triangles, triangle_uvs)
        image = None if picture is None else PIL.Image.fromarray(picture)
        mesh = trimesh.Trimesh(vertices_m[vertex_ids], faces, process=False,
                               visual=trimesh.visual.TextureVisuals(uv=uvs[uv_ids], image=image))
        payload = mesh.export(file_type="glb")
    publication.add_bytes(path, payload)
