"""Expressions the fit reads into a neutral face as the head moves and turns.

Each clip's person is drawn with no expression and fitted as a video:
whatever expression the fit finds is a phantom. The clip is fitted first as
usual (the identity settles). Its most neutral frame (the smallest sum of
fitted expression weights) is then the only one baked into a fresh texture,
and the person's neutral face is drawn from that texture alone
(:meth:`~stream_cari.pipeline.Pipeline.draw_person`), unexaggerated:

- ``follow``: at every frame's fitted pose, the clip's own head motion;
- ``turn``: turning from that frame's pose to ±``TURN_DEG`` and back (one
  turntable period), as a person turning their head for ``stream-cari fit``.

A texture taken from every frame, or the frame itself projected onto the
neutral mesh, would paint the clip's talking mouth and smiles onto the
neutral face, and the fit would rightly read them. The report gives, per
clip and motion, the largest expression weight of each frame (median and
p90; over the clips, the medians of those and, pooled, of every frame), the
median ``jawOpen`` and the blendshapes that were largest most often, with the
yaw range the fit saw and how much of the drawn yaw it reads (``yaw_gain``).
The faces' shape is the model's own (exactly representable), so this
measures expressions made up by landmark error and pose, not by a face the
model cannot fit. Their texture is a real frame's: what of that frame's
expression the fit did not read when it chose it (lids half lowered, lips
parted) and its gaze are painted on, as on a real face.

A check on real faces beside it (``clip_sideways``): on the clip's own fit,
how far the jaw and the mouth go sideways per 10° of the head's yaw and how
closely they follow it. People turning their heads do not move their jaws
with the turn; a fit that misreads the turned face's points does.

    python -m benchmarks.phantom_expression [CLIP ...] [--frames N] [--landmarks mesh|sparse60]
        [--expression-sparsity X] [--sideways-sparsity X] [--depth-sigma CM] [--network-relief]
"""

from __future__ import annotations

import argparse
import collections
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from benchmarks.common import shared_dir, write_json
from stream_cari.arguments import depth_sigma
from stream_cari.config import FIT_LANDMARKS, FitConfig, RenderConfig, TrackingConfig
from stream_cari.errors import InputError
from stream_cari.io.sources import open_source
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.render.avatar import TURNTABLE_HZ
from stream_cari.stages import FitStage, LandmarkStage
from stream_cari.types import Frame, Pose, rotation_from_euler
from stream_cari.warp.caricature import CaricatureParams

#: Clips of the shared recordings with the most head motion.
DEFAULT_CLIPS = ("liveportrait_d3", "liveportrait_d6", "liveportrait_d9", "liveportrait_d0")
#: The turn's largest yaw either way, degrees (the head turn of issue 23's scan clip).
TURN_DEG = 35.0
#: A slope against the yaw (a clip's jaw going sideways, the fit's reading of a drawn turn) is given only
#: where the yaw spans at least this (degrees): over a smaller range a talking mouth's sideways moves, or
#: the fit's noise, not the turn, would make it.
MIN_YAW_RANGE_DEG = 10.0
MOTIONS = ("follow", "turn")

AVATAR = replace(RenderConfig(), mode="avatar")
UNEXAGGERATED = replace(CaricatureParams(), strength=0.0)


@dataclass(frozen=True)
class ClipMotion:
    """A clip's frames with a face fitted as usual: each one's pose, the settled identity (100,), the
    index of the most neutral frame (the smallest sum of fitted weights), the clip's frame rate, and how
    the fitted jaw and mouth went sideways with the head's yaw (:func:`sideways_with_yaw`)."""

    frames: list[Frame]
    poses: list[Pose]
    identity: np.ndarray
    neutral_index: int
    fps: float
    sideways: dict


def sideways_with_yaw(expressions: np.ndarray, yaws: np.ndarray, names: tuple[str, ...]) -> dict:
    """How far a clip's fitted jaw and mouth go sideways (right weight less left) per 10° of yaw, and
    their correlation with it: real faces turning their heads do not move their jaws with the turn, so
    what follows the yaw is the fit's. ``expressions`` (N, E), ``yaws`` (N,) degrees. The figures are
    None where the yaw spans less than ``MIN_YAW_RANGE_DEG`` (and a correlation where the
    weights do not vary)."""
    result: dict = {"yaw_range_deg": [float(yaws.min()), float(yaws.max())] if yaws.size else None}
    turned = yaws.size > 1 and float(np.ptp(yaws)) >= MIN_YAW_RANGE_DEG
    for part in ("jaw", "mouth"):
        sideways = expressions[:, names.index(f"{part}Right")] - expressions[:, names.index(f"{part}Left")]
        spread = np.std(yaws) * np.std(sideways)
        result[f"{part}_per_10deg"] = float(10.0 * np.polyfit(yaws, sideways, 1)[0]) if turned else None
        result[f"{part}_yaw_correlation"] = (float(np.mean((yaws - yaws.mean()) * (sideways - sideways.mean()))
                                                   / spread) if turned and spread > 0 else None)
    return result


def clip_motion(clip: Path, frames: int, config: FitConfig) -> ClipMotion | None:
    """The clip's first ``frames`` frames fitted as a video with ``config``; None when none has a face."""
    kept, poses, expressions, identity = [], [], [], None
    with (open_source(clip) as source,
          Pipeline(PipelineConfig(fit=config, render=AVATAR, caricature=UNEXAGGERATED)) as pipeline):
        for frame in source:
            if frame.index >= frames:
                break
            if pipeline.process(frame).has_face:
                kept.append(frame)
                poses.append(pipeline.last_fit.pose)
                expressions.append(pipeline.last_fit.expression)
                identity = pipeline.last_fit.identity
        fps, names = source.fps, pipeline.fit.sparse_model.expression_names
    if not kept:
        return None
    expressions = np.array(expressions)
    yaws = np.array([pose.euler_degrees()[0] for pose in poses])
    return ClipMotion(kept, poses, identity, int(np.argmin(expressions.sum(axis=1))), fps,
                      sideways_with_yaw(expressions, yaws, names))


def turning_poses(start: Pose, count: int) -> list[Pose]:
    """``count`` poses turning from ``start`` about the head's vertical axis to ±TURN_DEG and back."""
    return [Pose(start.rotation @ rotation_from_euler(TURN_DEG * np.sin(2 * np.pi * index / count), 0.0, 0.0),
                 start.translation, start.scale) for index in range(count)]


def read_expressions(pipeline: Pipeline, poses: list[Pose], frame: Frame, fps: float, config: FitConfig) -> dict:
    """The person drawn neutral at each pose, the drawings fitted as one video: the phantom figures, and
    how much of the drawn yaw the fit reads (``yaw_gain``: the slope of fitted on drawn yaw)."""
    landmarks, fit = LandmarkStage(TrackingConfig()), FitStage(config)
    names = fit.sparse_model.expression_names
    jaw = names.index("jawOpen")
    largest, jaw_open, yaws, drawn_yaws, most = [], [], [], [], collections.Counter()
    for index, pose in enumerate(poses):
        drawn = Frame(pipeline.draw_person(pose, frame.size), index, index / fps)
        face = landmarks(drawn)
        fitted = fit(face.face if face else None, timestamp_s=drawn.timestamp_s)
        if fitted:
            largest.append(float(fitted.expression.max()))
            jaw_open.append(float(fitted.expression[jaw]))
            yaws.append(fitted.pose.euler_degrees()[0])
            drawn_yaws.append(pose.euler_degrees()[0])
            most[names[int(np.argmax(fitted.expression))]] += 1
    if not largest:
        return {"frames_fitted": 0}
    turned = float(np.ptp(drawn_yaws)) >= MIN_YAW_RANGE_DEG
    return {"frames_fitted": len(largest), "largest_median": float(np.median(largest)),
            "largest_p90": float(np.percentile(largest, 90)), "jaw_open_median": float(np.median(jaw_open)),
            "yaw_range_deg": [float(min(yaws)), float(max(yaws))],
            "yaw_gain": float(np.polyfit(drawn_yaws, yaws, 1)[0]) if turned else None,
            "most_often_largest": dict(most.most_common(4)),
            "largest_per_frame": [round(value, 4) for value in largest]}


def phantom_expressions(clip: Path, frames: int, config: FitConfig) -> dict:
    """Both motions' figures for one clip (see the module's text)."""
    motion = clip_motion(clip, frames, config)
    nothing = {"neutral_frame": None, "clip_sideways": None, **{name: {"frames_fitted": 0} for name in MOTIONS}}
    if motion is None:
        return nothing
    nothing["clip_sideways"] = motion.sideways
    neutral_frame = motion.frames[motion.neutral_index]
    held = PipelineConfig(fit=replace(config, held_identity=tuple(motion.identity.tolist())),
                          render=AVATAR, caricature=UNEXAGGERATED)
    with Pipeline(held) as pipeline:
        # The only bake of this pipeline's texture: the most neutral frame, at the settled identity.
        if not pipeline.process(neutral_frame).has_face:
            return nothing
        turn = turning_poses(motion.poses[motion.neutral_index], round(motion.fps / TURNTABLE_HZ))
        return {"neutral_frame": neutral_frame.index, "clip_sideways": motion.sideways,
                "follow": read_expressions(pipeline, motion.poses, neutral_frame, motion.fps, config),
                "turn": read_expressions(pipeline, turn, neutral_frame, motion.fps, config)}


def summary(per_clip: dict, motion: str) -> dict:
    """One motion over the clips: the medians of each clip's median and p90, and the median and p90
    of every frame of every clip together (``pooled_*``)."""
    fitted = [row[motion] for row in per_clip.values() if row[motion]["frames_fitted"]]
    if not fitted:
        return {"largest_median": None, "largest_p90": None, "pooled_median": None, "pooled_p90": None}
    pooled = np.concatenate([row["largest_per_frame"] for row in fitted])
    return {"largest_median": float(np.median([row["largest_median"] for row in fitted])),
            "largest_p90": float(np.median([row["largest_p90"] for row in fitted])),
            "pooled_median": float(np.median(pooled)), "pooled_p90": float(np.percentile(pooled, 90))}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clips", nargs="*", type=Path)
    parser.add_argument("--frames", type=int, default=150, help="frames of each clip (default 150)")
    parser.add_argument("--landmarks", choices=FIT_LANDMARKS, default=FitConfig().landmarks)
    parser.add_argument("--expression-sparsity", type=float, default=FitConfig().expression_sparsity)
    parser.add_argument("--sideways-sparsity", type=float, default=FitConfig().sideways_sparsity,
                        help="the sideways jaw's and mouth's sparsity, times the others'")
    parser.add_argument("--depth-sigma", type=depth_sigma, default=FitConfig().depth_sigma_cm,
                        help="cm; 0 leaves the network's depth out")
    parser.add_argument("--network-relief", action="store_true",
                        help="match the face-mesh points at the network's relief, not at ICT's surface")
    args = parser.parse_args(argv)
    clips = args.clips or [shared_dir() / "recordings" / f"{name}.mp4" for name in DEFAULT_CLIPS]
    clips = [clip for clip in clips if clip.is_file()]
    if not clips:
        parser.error(f"no clips given and none of {DEFAULT_CLIPS} under {shared_dir() / 'recordings'}")
    try:
        config = FitConfig(landmarks=args.landmarks, expression_sparsity=args.expression_sparsity,
                           sideways_sparsity=args.sideways_sparsity, depth_sigma_cm=args.depth_sigma,
                           network_relief=args.network_relief)
    except InputError as error:
        parser.error(str(error))
    per_clip = {clip.stem: phantom_expressions(clip, args.frames, config) for clip in clips}
    result = {"config": {"landmarks": config.landmarks, "expression_sparsity": config.expression_sparsity,
                         "sideways_sparsity": config.sideways_sparsity,
                         "depth_sigma_cm": config.depth_sigma_cm, "network_relief": config.network_relief},
              **{motion: summary(per_clip, motion) for motion in MOTIONS}, "clips": per_clip}
    write_json("phantom_expression.json", result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
