"""The caricature on real clips: every frame out, still-head stability, skin at the sides, speed, and a contact sheet.

For each clip (the embedded recordings and the videos in ``../shared/recordings``)
the pipeline runs in overlay mode over every frame (up to ``--frames``) and
the benchmark reports:

* frames in, frames out, frames with a face — every decoded frame must come out;
* **flicker**: on the embedded clips' still segment (frames 10–44, known from
  their sidecars), the mean absolute change of the output between
  consecutive frames inside the face box, beside the same figure for the
  input (which is still: ~0). Texture or shape flicker shows as a gap;
* **side skin**: the share of the texture's side texels (face part, outside
  the landmark outline) that the skin model calls skin at the end of the
  clip — hair or background baked in shows as a low share;
* the threshold rules of eq. 13–15 side by side on the clip's fits: how far
  the default (symmetric, |D| > T), the printed (D > T) rule and none (every
  difference) move the sparse face from the person's (mean mm), and the share
  of coordinates each exaggerates;
* per-stage median / p95 ms of that pass, and the frames per second of the
  real job (``stream-cari process``, streamed, encoding included) on the clip.

It writes ``benchmarks/results/caricature_quality.json`` and a contact sheet,
``caricature_contact_sheet.png``: per clip two frames, input beside overlay,
avatar and cartoon avatar. The sheet shows third-party footage: it stays in
``benchmarks/results/`` (ignored by git), for looking at, never for docs.

    python -m benchmarks.caricature_quality [--frames N] [CLIP ...]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from benchmarks.common import REPO_ROOT, RESULTS_DIR, shared_dir, write_json
from stream_cari.config import RenderConfig
from stream_cari.io.sources import open_source
from stream_cari.jobs import run_process
from stream_cari.model.sparse import face_region_vertices
from stream_cari.pipeline import STAGES, Pipeline, PipelineConfig
from stream_cari.warp.caricature import THRESHOLD_RULES, caricature_sparse, passes_threshold
from stream_cari.texture.skin import skin_mask

STILL_SEGMENT = (10, 45)
TILE_HEIGHT = 240
MODES = {"overlay": RenderConfig(),
         "avatar": RenderConfig(mode="avatar"),
         "cartoon avatar": RenderConfig(mode="avatar", style="cartoon")}


def side_texels(pipeline: Pipeline) -> np.ndarray:
    """Atlas texels of the face part outside the landmark outline (cheeks' sides, temples, jaw)."""
    model = pipeline.fit.face_model
    start, stop = model.part_ranges["face"]
    face = np.zeros(model.vertex_count, np.float32)
    face[start:stop] = 1.0
    inner = np.zeros(model.vertex_count, np.float32)
    inner[face_region_vertices(model)] = 1.0
    return pipeline.atlas_mask(face) & ~pipeline.atlas_mask(inner)


def face_box(pipeline: Pipeline, shape: tuple[int, ...]) -> tuple[slice, slice]:
    box = pipeline.last_face.box
    y0, x0 = max(int(box.y), 0), max(int(box.x), 0)
    return slice(y0, min(int(box.y + box.height), shape[0])), slice(x0, min(int(box.x + box.width), shape[1]))


def threshold_effect(pipeline: Pipeline, rule: str) -> tuple[float, float]:
    """For the last fit: mean |S_c − S_p| (mm) under a threshold rule, and the share of coordinates pushed."""
    stage = pipeline.caricature
    norm, person = stage.departure(pipeline.last_fit)
    exaggerated = caricature_sparse(norm, person, replace(stage.params, threshold=rule))
    pushed = passes_threshold(person - norm, rule)
    return float(np.linalg.norm(exaggerated - person, axis=1).mean() * 10.0), float(pushed.mean())


def tile(image: np.ndarray) -> np.ndarray:
    scale = TILE_HEIGHT / image.shape[0]
    return cv2.resize(image, (round(image.shape[1] * scale), TILE_HEIGHT), interpolation=cv2.INTER_AREA)


def label(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    return out


def measure_clip(path: Path, pipeline: Pipeline, max_frames: int, sides: np.ndarray, embedded: bool) -> tuple[dict, dict]:
    """Run one clip; its figures, and contact-sheet rows of the frames picked (index → row)."""
    pipeline.reset()
    pipeline.set_render(MODES["overlay"])
    stages = defaultdict(list)
    frames_in = frames_out = with_face = 0
    still_out, still_in = [], []
    previous = None
    kept = {}
    rules = {rule: {"moved_mm": [], "pushed_share": []} for rule in THRESHOLD_RULES}
    with open_source(path) as source:
        total = min(source.frames_in_header or max_frames, max_frames)
        picks = {total // 3, (2 * total) // 3}
        for frame in source:
            if frames_in >= max_frames:
                break
            rendered = pipeline.process(frame)
            frames_in += 1
            frames_out += rendered.image.shape == frame.image.shape
            with_face += rendered.has_face
            for name, value in rendered.stage_ms.items():
                stages[name].append(value)
            if embedded and rendered.has_face and STILL_SEGMENT[0] <= frame.index < STILL_SEGMENT[1]:
                rows, columns = face_box(pipeline, frame.image.shape)
                if previous is not None:
                    still_out.append(np.abs(rendered.image[rows, columns].astype(int)
                                            - previous[0][rows, columns]).mean())
                    still_in.append(np.abs(frame.image[rows, columns].astype(int) - previous[1][rows, columns]).mean())
                previous = (rendered.image, frame.image)
            if rendered.has_face:
                for rule in THRESHOLD_RULES:
                    moved = threshold_effect(pipeline, rule)
                    rules[rule]["moved_mm"].append(moved[0])
                    rules[rule]["pushed_share"].append(moved[1])
            if frame.index in picks and rendered.has_face:
                views = {mode: pipeline.render_again(frame, settings) for mode, settings in MODES.items()
                         if mode != "overlay"}
                kept[frame.index] = contact_row(frame, {"overlay": rendered.image, **views}, path.stem)
    texture = pipeline.texture_image()
    side_skin = float(skin_mask(texture[sides]).mean()) if with_face else float("nan")
    with tempfile.TemporaryDirectory() as scratch:
        job = run_process(path, output_path=Path(scratch) / "job.mp4", max_frames=max_frames).summary()
    figures = {"frames_in": frames_in, "frames_out": frames_out, "frames_with_face": with_face,
               "fps": job["fps"], "side_skin_share": side_skin,
               "threshold_rules": {rule: {k: float(np.mean(v)) if v else float("nan") for k, v in figures.items()}
                                   for rule, figures in rules.items()},
               "stages": {name: {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95))}
                          for name in STAGES if (v := stages.get(name))}}
    if still_out:
        figures["still_face_change_out"] = float(np.mean(still_out))
        figures["still_face_change_in"] = float(np.mean(still_in))
    return figures, kept


def contact_row(frame, images: dict[str, np.ndarray], name: str) -> np.ndarray:
    """Input | overlay | avatar | cartoon avatar for one frame."""
    cells = [label(tile(frame.image), f"{name} #{frame.index}")]
    cells += [label(tile(images[mode]), mode) for mode in MODES]
    return np.hstack(cells)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clips", nargs="*", type=Path)
    parser.add_argument("--frames", type=int, default=300, help="frames per clip at most")
    args = parser.parse_args()
    embedded = sorted((REPO_ROOT / "recordings").glob("*.mp4"))
    clips = [clip.resolve() for clip in args.clips] or embedded + sorted((shared_dir() / "recordings").glob("*.mp4"))
    report = {}
    sheet_rows = []
    with Pipeline(PipelineConfig()) as pipeline:
        sides = side_texels(pipeline)
        for clip in clips:
            figures, kept = measure_clip(clip, pipeline, args.frames, sides, clip in embedded)
            report[clip.name] = figures
            sheet_rows += [row for _, row in sorted(kept.items())]
            still = (f"{figures['still_face_change_out']:.2f} vs {figures['still_face_change_in']:.2f}"
                     if "still_face_change_out" in figures else "-")
            print(f"{clip.name:<24} {figures['frames_in']:>5} in {figures['frames_out']:>5} out "
                  f"{figures['frames_with_face']:>5} face  {figures['fps']:5.1f} fps  still-face change {still:>13}"
                  f"  side skin {figures['side_skin_share']:.0%}")
            rules = figures["threshold_rules"]
            print("    eq. 13–15: " + "; ".join(
                f"{rule} moves the sparse face {r['moved_mm']:.1f} mm, pushes {r['pushed_share']:.0%} of coordinates"
                for rule, r in rules.items()))
    width = max(row.shape[1] for row in sheet_rows)
    sheet = np.vstack([np.pad(row, ((0, 0), (0, width - row.shape[1]), (0, 0))) for row in sheet_rows])
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(RESULTS_DIR / "caricature_contact_sheet.png"), sheet)
    print(f"wrote {write_json('caricature_quality.json', report)} and {RESULTS_DIR / 'caricature_contact_sheet.png'}")
    print(json.dumps({name: figures["stages"] for name, figures in list(report.items())[:1]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
