"""Is the fitted identity the person's? Checks that need no ground truth of the model's own making.

For each clip (default: the videos in ``../shared/recordings``) the landmark
and fit stages run over each half of the clip separately, the identity
accumulated afresh in each, and over the whole clip. It reports:

* ``same_person``: per clip, the distance between its two halves' identities
  (standard deviations), and their median;
* ``different_people``: the median distance between different clips'
  whole-clip identities;
* ``mean_norm`` / ``norm_of_mean``: the identities' mean norm and the norm of
  their mean, and ``shared_share`` = their ratio: independent identities give
  about 1/√N, a vector every fit shares gives about 1;
* ``largest_shared``: the mean's largest coefficients;
* per clip, the largest expression weight of each frame (median and p90):
  a talking face moves its mouth; phantom weights on a still face show here too.

    python -m benchmarks.identity_consistency [CLIP ...] [--frames N] [--landmarks mesh|sparse60]
        [--expression-sparsity X] [--mesh-sigma CM] [--depth-sigma CM] [--frames-per-view N] [--view-bin DEG]
        [--max-evidence-frames N]
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from benchmarks.common import shared_dir, write_json
from stream_cari.arguments import depth_sigma
from stream_cari.config import FIT_LANDMARKS, FitConfig, TrackingConfig
from stream_cari.io.sources import open_source
from stream_cari.stages import FitStage, LandmarkStage


def fitted_identities(path: Path, max_frames: int | None, config: FitConfig) -> dict:
    """The identity after each half of the clip and after all of it, and each frame's largest expression."""
    with open_source(path) as source:
        frames = [frame for frame, _ in zip(source, range(max_frames or 10**9))]
    halves = {"first": frames[:len(frames) // 2], "second": frames[len(frames) // 2:], "whole": frames}
    landmarks, fit = LandmarkStage(TrackingConfig()), FitStage(config)
    result = {"frames": len(frames)}
    for name, part in halves.items():
        landmarks.reset()
        fit.reset()
        identity, largest = None, []
        for frame in part:
            face = landmarks(frame)
            fitted = fit(face.face if face else None, timestamp_s=frame.timestamp_s)
            if fitted:
                identity = fitted.identity
                largest.append(float(fitted.expression.max()))
        result[name] = identity
        if name == "whole":
            result["largest_expression"] = ({"median": float(np.median(largest)), "p90": float(np.percentile(largest, 90))}
                                            if largest else None)
    return result


def consistency(clips: list[Path], max_frames: int | None, config: FitConfig = FitConfig()) -> dict:
    fits = {clip.stem: fitted_identities(clip, max_frames, config) for clip in clips}
    fits = {name: fit for name, fit in fits.items() if all(fit[k] is not None for k in ("first", "second", "whole"))}
    same = {name: float(np.linalg.norm(fit["first"] - fit["second"])) for name, fit in fits.items()}
    wholes = np.array([fit["whole"] for fit in fits.values()])
    different = [float(np.linalg.norm(a - b)) for a, b in itertools.combinations(wholes, 2)]
    mean = wholes.mean(axis=0)
    mean_norm = float(np.linalg.norm(wholes, axis=1).mean())
    largest = np.argsort(-np.abs(mean))[:5]
    return {"clips": list(fits), "same_person": same, "same_person_median": float(np.median(list(same.values()))),
            "different_people_median": float(np.median(different)) if different else None,
            "mean_norm": mean_norm, "norm_of_mean": float(np.linalg.norm(mean)),
            "shared_share": float(np.linalg.norm(mean) / mean_norm) if mean_norm else None,
            "independent_share": 1.0 / np.sqrt(len(wholes)),
            "largest_shared": {f"mode {int(k)}": round(float(mean[k]), 2) for k in largest},
            "norm": {name: float(np.linalg.norm(fit["whole"])) for name, fit in fits.items()},
            "largest_expression": {name: fit["largest_expression"] for name, fit in fits.items()}}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clips", nargs="*", type=Path)
    parser.add_argument("--frames", type=int, default=180, help="frames of each clip (default 180)")
    parser.add_argument("--landmarks", choices=FIT_LANDMARKS, default=FitConfig().landmarks)
    parser.add_argument("--expression-sparsity", type=float, default=FitConfig().expression_sparsity)
    parser.add_argument("--mesh-sigma", type=float, default=FitConfig().mesh_sigma_cm)
    parser.add_argument("--depth-sigma", type=depth_sigma, default=FitConfig().depth_sigma_cm,
                        help="cm; 0 leaves the network's depth out")
    parser.add_argument("--frames-per-view", type=float, default=FitConfig().frames_per_view)
    parser.add_argument("--view-bin", type=float, default=FitConfig().view_bin_deg, help="degrees")
    parser.add_argument("--max-evidence-frames", type=float, default=FitConfig().max_evidence_frames)
    args = parser.parse_args(argv)
    clips = args.clips or sorted((shared_dir() / "recordings").glob("*.mp4"))
    if not clips:
        parser.error(f"no clips given and none under {shared_dir() / 'recordings'}")
    config = FitConfig(landmarks=args.landmarks, expression_sparsity=args.expression_sparsity,
                       mesh_sigma_cm=args.mesh_sigma, depth_sigma_cm=args.depth_sigma,
                       frames_per_view=args.frames_per_view, view_bin_deg=args.view_bin,
                       max_evidence_frames=args.max_evidence_frames)
    settings = ("landmarks", "expression_sparsity", "mesh_sigma_cm", "depth_sigma_cm", "frames_per_view",
                "view_bin_deg", "max_evidence_frames")
    result = {"config": {name: getattr(config, name) for name in settings}, **consistency(clips, args.frames, config)}
    write_json("identity_consistency.json", result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
