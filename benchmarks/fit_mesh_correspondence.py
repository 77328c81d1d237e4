"""Build the face-mesh → ICT surface correspondence of :mod:`stream_cari.model.correspondence`.

Geometry from the two neutral meshes (MediaPipe's canonical face mesh in
``../shared/assets/mediapipe-face-geometry``, ICT's mean face, the published
mesh-to-iBUG map); then the points the fit uses: every eyelid point (those
the eyelid blendshapes move) and lip point, and the rest of ``--points`` spread evenly over the canonical face by
farthest-point sampling. Writes ``stream_cari/data/ict_from_mesh468.json``.

    python -m benchmarks.fit_mesh_correspondence [--points N]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import numpy as np

from benchmarks.common import REPO_ROOT, shared_dir
from stream_cari.assets import load_face_model
from stream_cari.model.correspondence import build_mesh_correspondence
from stream_cari.model.face_model import parse_obj_vertices
from stream_cari.model.layouts import IBUG_INNER

OUTPUT = REPO_ROOT / "stream_cari" / "data" / "ict_from_mesh468.json"
CANONICAL = "assets/mediapipe-face-geometry/canonical_face_model.obj"
IBUG_MAP = "assets/landmark-maps/mediapipe468_to_ibug68.json"
#: Face-mesh points the fit uses: the 468 crowd round the eyes and lips, and half of them, spread
#: evenly, fit synthetic faces as well (``benchmarks/fit_synthetic.py``) at half the cost.
FITTED_POINTS = 234
#: iBUG-68 points of the lips.
IBUG_LIPS = np.arange(48, 68)
#: Blendshapes of the eyelids, and how far (cm) one must move a point for it to be an eyelid point.
EYELID_SHAPES = ("eyeBlink", "eyeSquint", "eyeWide")
EYELID_MOTION_CM = 0.3


def evenly_spread(points: np.ndarray, count: int, kept: np.ndarray) -> np.ndarray:
    """Farthest-point sampling: which of ``points`` (n, 3) to keep so that ``count`` of them, ``kept``
    (indices) among them, cover the face evenly; shape (n,), bool."""
    keep = np.zeros(len(points), bool)
    keep[kept] = True
    distance = np.min(np.linalg.norm(points[:, None] - points[kept][None], axis=2), axis=1)
    while keep.sum() < min(count, len(points)):
        chosen = int(np.argmax(np.where(keep, -1.0, distance)))
        keep[chosen] = True
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen], axis=1))
    return keep


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=FITTED_POINTS,
                        help=f"face-mesh points the fit uses, spread evenly (default {FITTED_POINTS})")
    args = parser.parse_args(argv)
    canonical_path, map_path = shared_dir() / CANONICAL, shared_dir() / IBUG_MAP
    for path in (canonical_path, map_path):
        if not path.is_file():
            print(f"error: {path} is missing (the shared assets)", file=sys.stderr)
            return 1
    model = load_face_model()
    canonical = parse_obj_vertices(canonical_path.read_text())
    ibug_map = json.loads(map_path.read_text())["ibug68_to_mediapipe"]
    correspondence = build_mesh_correspondence(model, canonical, ibug_map, IBUG_INNER)
    # The eyelids' and lips' points carry the blinks and the mouth's shape: all of them are kept. The
    # eyelids' are those the eyelid blendshapes move; the lips', those the iBUG map takes the lips from.
    eyelid_shapes = [k for k, name in enumerate(model.expression_names) if name.startswith(EYELID_SHAPES)]
    eyelid_motion = np.linalg.norm(correspondence.points(model.expression_basis[eyelid_shapes]), axis=2).max(axis=0)
    lips = np.concatenate([ibug_map[k] for k in IBUG_LIPS])
    moving = np.union1d(np.flatnonzero(eyelid_motion > EYELID_MOTION_CM), lips)
    correspondence = replace(correspondence, weights=evenly_spread(canonical, args.points, moving).astype(np.float64))
    print(f"surface distance of the bent canonical mesh: median {np.median(correspondence.distance_cm):.3f} cm, "
          f"max {correspondence.distance_cm.max():.3f} cm")
    OUTPUT.write_text(json.dumps({
        "description": "Each MediaPipe face-mesh point as a point of the ICT face surface (triangle and "
                       "barycentric weights) and its weight in the fit; see stream_cari/model/correspondence.py",
        "sources": {"canonical_face_model": "MediaPipe canonical_face_model.obj, Apache-2.0",
                    "ict_face_model": "ICT Face Model Light, MIT",
                    "ibug_map": "PeizhiYan/Mediapipe_2_Dlib_Landmarks, MIT"},
        "fitted_by": "benchmarks/fit_mesh_correspondence.py",
        "fitted_points": int(np.count_nonzero(correspondence.weights)),
        **correspondence.to_json(),
    }) + "\n")
    print(f"wrote {OUTPUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
