"""Expressions the fit reads into a neutral face as the head turns.

A neutral face is drawn following each clip's real head motion: the clip's
person fitted with no expression (``fit_expression=False``) and drawn as an
avatar at the fitted pose, unexaggerated. Those frames then go through the
landmark and fit stages as a video. Whatever expression the fit finds is a
phantom: the report gives, per clip, the largest expression weight of each
frame (median and p90), the median ``jawOpen`` and the blendshapes that were
largest most often, with the clip's yaw range. The faces are the model's own
(their shape is exactly representable), so this measures expressions made up
by landmark error and pose, not by a face the model cannot fit.

    python -m benchmarks.phantom_expression [CLIP ...] [--frames N] [--landmarks mesh|sparse60]
        [--expression-sparsity X] [--depth-sigma CM]
"""

from __future__ import annotations

import argparse
import collections
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.common import shared_dir, write_json
from stream_cari.arguments import depth_sigma
from stream_cari.config import FIT_LANDMARKS, FitConfig, RenderConfig, TrackingConfig
from stream_cari.io.sources import open_source
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.stages import FitStage, LandmarkStage
from stream_cari.types import Frame
from stream_cari.warp.caricature import CaricatureParams

#: Clips of the shared recordings with the most head motion.
DEFAULT_CLIPS = ("liveportrait_d3", "liveportrait_d6", "liveportrait_d9", "liveportrait_d0")


def phantom_expressions(clip: Path, frames: int, config: FitConfig) -> dict:
    neutral = PipelineConfig(fit=replace(FitConfig(), fit_expression=False),
                             render=replace(RenderConfig(), mode="avatar"),
                             caricature=replace(CaricatureParams(), strength=0.0))
    landmarks, fit = LandmarkStage(TrackingConfig()), FitStage(config)
    largest, jaw_open, yaws, names = [], [], [], collections.Counter()
    jaw = fit.sparse_model.expression_names.index("jawOpen")
    with open_source(clip) as source, Pipeline(neutral) as pipeline:
        for frame in source:
            if frame.index >= frames:
                break
            rendered = pipeline.process(frame)
            if not rendered.has_face:
                continue
            face = landmarks(Frame(rendered.image, frame.index, frame.timestamp_s))
            fitted = fit(face.face if face else None, timestamp_s=frame.timestamp_s)
            if fitted:
                largest.append(float(fitted.expression.max()))
                jaw_open.append(float(fitted.expression[jaw]))
                yaws.append(pipeline.last_fit.pose.euler_degrees()[0])
                names[fit.sparse_model.expression_names[int(np.argmax(fitted.expression))]] += 1
    if not largest:
        return {"frames_fitted": 0}
    return {"frames_fitted": len(largest), "largest_median": float(np.median(largest)),
            "largest_p90": float(np.percentile(largest, 90)), "jaw_open_median": float(np.median(jaw_open)),
            "yaw_range_deg": [float(min(yaws)), float(max(yaws))], "most_often_largest": dict(names.most_common(4))}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clips", nargs="*", type=Path)
    parser.add_argument("--frames", type=int, default=150, help="frames of each clip (default 150)")
    parser.add_argument("--landmarks", choices=FIT_LANDMARKS, default=FitConfig().landmarks)
    parser.add_argument("--expression-sparsity", type=float, default=FitConfig().expression_sparsity)
    parser.add_argument("--depth-sigma", type=depth_sigma, default=FitConfig().depth_sigma_cm,
                        help="cm; 0 leaves the network's depth out")
    args = parser.parse_args(argv)
    clips = args.clips or [shared_dir() / "recordings" / f"{name}.mp4" for name in DEFAULT_CLIPS]
    clips = [clip for clip in clips if clip.is_file()]
    if not clips:
        parser.error(f"no clips given and none of {DEFAULT_CLIPS} under {shared_dir() / 'recordings'}")
    config = FitConfig(landmarks=args.landmarks, expression_sparsity=args.expression_sparsity,
                       depth_sigma_cm=args.depth_sigma)
    per_clip = {clip.stem: phantom_expressions(clip, args.frames, config) for clip in clips}
    fitted = [row for row in per_clip.values() if row["frames_fitted"]]
    result = {"config": {"landmarks": config.landmarks, "expression_sparsity": config.expression_sparsity,
                         "depth_sigma_cm": config.depth_sigma_cm},
              "largest_median": float(np.median([row["largest_median"] for row in fitted])) if fitted else None,
              "largest_p90": float(np.median([row["largest_p90"] for row in fitted])) if fitted else None,
              "clips": per_clip}
    write_json("phantom_expression.json", result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
