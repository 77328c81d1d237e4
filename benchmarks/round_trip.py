"""Is the overlay faithful to the frame? Input against output, judged by dlib, not by the pipeline.

For sampled frames of a clip run through the overlay (``--strength 0`` by
default: no exaggeration, so the output should be the input), the median of:

* ``psnr_face_db``: PSNR inside the face box (1.3 × the judge's detection);
* ``landmark_shift_pct``: the judge's 68 points found on the output against
  those on the input (same box), mean distance in % of the outer-eye distance;
* ``descriptor_distance``: the judge's face-descriptor distance, output against
  input (``reference_descriptor_distance``: the input against its next sampled
  frame, the same person a moment later);
* ``changed_outside_face_pct``: of the pixels outside the person's face (the
  hull of the judge's points with the forehead, widened by a tenth of the eye
  distance) but within twice its box, the share changed by more than
  ``CHANGED_LEVELS`` in any channel (``max_changed_outside_face_pct``: the
  worst frame).

Beside the medians: ``worst_psnr_face_db`` and ``identical_frames_pct`` (the
frames whose face box is the input's, byte for byte), and how many sampled
frames the pipeline drew no face on (``frames_without_a_drawn_face``): those
pass the input through and are left out of the figures, which they would
flatter.

Prints the figures as JSON and writes them to ``benchmarks/results/``.

    python -m benchmarks.round_trip CLIP [--strength S] [--style global|local|balanced] [--samples N]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from benchmarks.common import write_json
from benchmarks.judge import Judge, descriptor_distance, face_hull_mask, psnr, scaled_box
from stream_cari.io.sources import open_source
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.warp.caricature import STYLES, CaricatureParams

#: A pixel counts as changed when a channel moved by more than this (H.264-free: outputs are compared raw).
CHANGED_LEVELS = 12
FACE_BOX_SCALE = 1.3
SURROUND_BOX_SCALE = 2.0


def _sampled_frames(path: Path, config: PipelineConfig, samples: int, max_frames: int | None):
    """(input, output, whether a face was drawn) of about ``samples`` frames spread over the clip."""
    with open_source(path) as source:
        count = source.frames_in_header
        limit = min(count, max_frames) if count and max_frames else (count or max_frames or 300)
        step = max(1, limit // samples)
        kept: dict[int, np.ndarray] = {}

        def frames():
            for frame in source:
                if max_frames is not None and frame.index >= max_frames:
                    return
                if frame.index % step == 0:
                    kept[frame.index] = frame.image.copy()
                yield frame

        pairs = []
        with Pipeline(config) as pipeline:
            pipeline.warm_up(source.size)
            for rendered in pipeline.process_stream(frames()):
                if rendered.index in kept:
                    pairs.append((kept.pop(rendered.index), rendered.image, rendered.has_face))
    return pairs


def changed_outside_face(judged, original: np.ndarray, output: np.ndarray) -> float:
    """% of the pixels around the face but outside it that changed by more than CHANGED_LEVELS."""
    height, width = original.shape[:2]
    face = face_hull_mask(judged.points, (width, height))
    margin = max(int(round(0.1 * judged.eye_distance)), 1)
    face = cv2.dilate(face.astype(np.uint8), np.ones((2 * margin + 1,) * 2, np.uint8)).astype(bool)
    x0, y0, x1, y1 = scaled_box(judged.box, SURROUND_BOX_SCALE, (width, height))
    around = np.zeros_like(face)
    around[y0:y1, x0:x1] = True
    around &= ~face
    if not around.any():
        return 0.0
    moved = (np.abs(original.astype(np.int16) - output.astype(np.int16)).max(axis=2) > CHANGED_LEVELS)
    return float(100.0 * moved[around].mean())


def round_trip(path: Path, config: PipelineConfig, samples: int = 30, max_frames: int | None = None,
               judge: Judge | None = None) -> dict:
    """The four measures over a clip (see the module docstring)."""
    judge = judge or Judge()
    figures = {"psnr_face_db": [], "landmark_shift_pct": [], "descriptor_distance": [],
               "changed_outside_face_pct": []}
    references, previous, undrawn, identical = [], None, 0, 0
    for original, output, drawn_face in _sampled_frames(path, config, samples, max_frames):
        seen = judge.face(original)
        if seen is None:
            continue
        if not drawn_face:
            undrawn += 1
            continue
        drawn = judge.face(output, seen.box)
        height, width = original.shape[:2]
        x0, y0, x1, y1 = scaled_box(seen.box, FACE_BOX_SCALE, (width, height))
        figures["psnr_face_db"].append(min(psnr(original[y0:y1, x0:x1], output[y0:y1, x0:x1]), 99.0))
        identical += int(np.array_equal(original[y0:y1, x0:x1], output[y0:y1, x0:x1]))
        figures["landmark_shift_pct"].append(
            100.0 * float(np.linalg.norm(drawn.points - seen.points, axis=1).mean()) / seen.eye_distance)
        figures["descriptor_distance"].append(descriptor_distance(seen, drawn))
        figures["changed_outside_face_pct"].append(changed_outside_face(seen, original, output))
        if previous is not None:
            references.append(descriptor_distance(previous, seen))
        previous = seen
    caricature = config.caricature
    result = {"clip": str(path), "strength": caricature.strength, "local_weight": caricature.local_weight,
              "frames_compared": len(figures["psnr_face_db"]), "judge": f"dlib {judge.version}"}
    for name, values in figures.items():
        result[name] = float(np.median(values)) if values else None
    changed, compared = figures["changed_outside_face_pct"], len(figures["psnr_face_db"])
    result["max_changed_outside_face_pct"] = float(np.max(changed)) if changed else None
    result["worst_psnr_face_db"] = float(np.min(figures["psnr_face_db"])) if compared else None
    result["identical_frames_pct"] = 100.0 * identical / compared if compared else None
    result["frames_without_a_drawn_face"] = undrawn
    result["reference_descriptor_distance"] = float(np.median(references)) if references else None
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clip", type=Path)
    parser.add_argument("--strength", type=float, default=0.0)
    parser.add_argument("--style", choices=tuple(STYLES), default="balanced")
    parser.add_argument("--samples", type=int, default=30, help="frames compared, spread over the clip")
    parser.add_argument("--frames", type=int, help="use only the first N frames")
    args = parser.parse_args(argv)
    config = PipelineConfig(caricature=CaricatureParams.from_style(args.style, strength=args.strength))
    result = round_trip(args.clip, config, args.samples, args.frames)
    write_json(f"round_trip_{args.clip.stem}_s{args.strength:g}.json", result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
