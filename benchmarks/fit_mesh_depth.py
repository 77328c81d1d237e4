"""Fit how the face-mesh network's depth relates to the model's: :mod:`stream_cari.model.mesh_depth`.

Each annotated photo in ``../shared/faces`` is fitted alone with the depth
left out (``depth_sigma_cm=0``, the default), so that the relation does not
depend on itself.
Against the fitted face's depth at each face-mesh point (frames turned by at
most ``MAX_YAW_DEG``):

* ``scale``: the median over the photos of the least-squares slope of the
  network's depth on s (R X)_z, both centred (the sign flipped: the network's
  depth grows away from the camera);
* ``offset_cm``: per point, the median over the people (frames of one 300-VW
  video averaged first, as they are one person) of the network's depth over
  ``scale`` and s less the fitted face's, centred in each photo.

It prints how much of the difference every face shares and how much is the
person's. Writes ``stream_cari/data/mesh_depth.json``: the scale and 468
offsets, no picture or point of the data.

    python -m benchmarks.fit_mesh_depth
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict

import numpy as np

from benchmarks.common import REPO_ROOT, annotated_faces, track_annotated
from benchmarks.fit_population_mean import person_of
from stream_cari.config import FitConfig
from stream_cari.io.atomic import write_file_atomic
from stream_cari.model.mesh_depth import MESH_DEPTH_RESOURCE, MeshDepth
from stream_cari.stages import FitStage
from stream_cari.vision.tracking import FaceTracker

OUTPUT = REPO_ROOT / "stream_cari" / "data" / MESH_DEPTH_RESOURCE
#: Photos turned further than this are left out: the network's depth of a far-turned face is its least sure.
MAX_YAW_DEG = 30.0


def photo_depths() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Per usable photo: its person, the network's depth (468,) over s, the fitted face's (R X)_z (468,), both
    centred; model cm (the network's still in its own scale and sign)."""
    tracker = FaceTracker()
    # Without the relief: the offset it would add is what this measures.
    fit_stage = FitStage(FitConfig(depth_sigma_cm=0.0, network_relief=False), raw_detail=True)
    fitter, model = fit_stage.fitter, fit_stage.sparse_model
    depths = []
    for face in annotated_faces():
        result = track_annotated(face, tracker)
        fit = fit_stage(result.face, accumulate=False) if result else None
        fit_stage.reset()
        if not fit or abs(fit.pose.euler_degrees()[0]) > MAX_YAW_DEG:
            continue
        network = result.face.mesh468[:, 2].astype(np.float64) / fit.pose.scale
        fitted = fitter.shape(fit.identity, fit.expression)[model.mesh_rows] @ fit.pose.rotation[2]
        depths.append((person_of(face.name), network - network.mean(), fitted - fitted.mean()))
    return depths


def main() -> int:
    depths = photo_depths()
    if len(depths) < 2:
        print("fewer than two usable annotated photos under ../shared/faces", file=sys.stderr)
        return 1
    scale = float(np.median([-(network @ fitted) / (fitted @ fitted) for _, network, fitted in depths]))
    relation = MeshDepth(scale, np.zeros(len(depths[0][1])))
    people = defaultdict(list)
    for person, network, fitted in depths:
        people[person].append(relation.model_depth_px(network) - fitted)
    per_person = np.stack([np.mean(offsets, axis=0) for offsets in people.values()])
    offset = np.median(per_person, axis=0)
    offset -= offset.mean()
    shared, own = np.sqrt((offset ** 2).mean()), np.sqrt(((per_person - offset) ** 2).mean())
    print(f"{len(depths)} photos of {len(people)} people: scale {scale:.3f}; offset rms {shared:.3f} cm shared by "
          f"everyone, {own:.3f} cm each person's own about it")
    # Written beside the file and renamed over it, so that a failed run leaves the old file whole.
    write_file_atomic(OUTPUT, (json.dumps({
        "description": "the face-mesh network's depth against ICT's surface: its scale, and per face-mesh point "
                       "the offset every face shares (cm); see stream_cari/model/mesh_depth.py",
        "fitted_by": "benchmarks/fit_mesh_depth.py",
        "photos": len(depths),
        "people": len(people),
        "scale": round(scale, 4),
        "offset_cm": [round(float(value), 4) for value in offset],
    }) + "\n").encode())
    print(f"wrote {OUTPUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
