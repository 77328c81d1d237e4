"""A contact sheet of the caricature at each style and strength, for looking at.

Per input (clips: their frame ``--frame``; photos: the photo), one row: the
input's face, then the overlay at ``global``, ``local`` and ``balanced`` for
strengths 0.5, 1 and 2, each cropped to the face. The inputs default to the
shared clips and the manually annotated photos. The sheet shows third-party
footage. It goes to ``out/`` (ignored by git) for looking at, never into docs.

    python -m benchmarks.caricature_sheet [INPUT ...] [--frame N] [--output out/caricature_sheet.png]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from benchmarks.caricature_quality import label
from benchmarks.common import REPO_ROOT, shared_dir
from stream_cari.arguments import int_in
from stream_cari.errors import InputError
from stream_cari.io.sources import open_source
from stream_cari.limits import MAX_FRAMES
from stream_cari.pipeline import Pipeline
from stream_cari.warp.caricature import STYLES, CaricatureParams

STRENGTHS = (0.5, 1.0, 2.0)
TILE = 200
#: The crop around the tracked face box, so that a longer chin or wider head stays in the tile.
CROP_SCALE = 1.7


def face_crop(image: np.ndarray, box) -> np.ndarray:
    """The square around ``box`` (a FaceBox) scaled by ``CROP_SCALE``, as a TILE × TILE tile."""
    side = CROP_SCALE * max(box.width, box.height)
    cx, cy = box.centre
    x0, y0 = int(max(cx - side / 2, 0)), int(max(cy - side / 2, 0))
    x1, y1 = int(min(cx + side / 2, image.shape[1])), int(min(cy + side / 2, image.shape[0]))
    return cv2.resize(image[y0:y1, x0:x1], (TILE, TILE), interpolation=cv2.INTER_AREA)


def frames_until(path: Path, frame_index: int) -> list:
    with open_source(path) as source:
        return [frame for frame in source if frame.index <= frame_index]


def row(pipeline: Pipeline, path: Path, frame_index: int) -> np.ndarray | None:
    """Input | each style × strength, at the input's frame ``frame_index`` (its last for a photo)."""
    frames = frames_until(path, frame_index)
    cells = []
    for style in STYLES:
        for strength in STRENGTHS:
            pipeline.reset()
            pipeline.set_caricature(CaricatureParams.from_style(style, strength=strength))
            rendered = None
            for frame in frames:
                rendered = pipeline.process(frame)
            if rendered is None or not rendered.has_face:
                return None
            box = pipeline.last_face.box
            if not cells:
                cells.append(label(face_crop(frames[-1].image, box), path.stem[:22]))
            cells.append(label(face_crop(rendered.image, box), f"{style} {strength:g}"))
    return np.hstack(cells)


def default_inputs() -> list[Path]:
    shared = shared_dir()
    manual_photos = []
    if (shared / "faces" / "index.json").is_file():
        manual_photos = [shared / "faces" / entry["image"]
                         for entry in json.loads((shared / "faces" / "index.json").read_text())
                         if entry["annotation"].startswith("manual")]
    return sorted((shared / "recordings").glob("*.mp4")) + manual_photos


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("inputs", nargs="*", type=Path)
    parser.add_argument("--frame", type=int_in(0, MAX_FRAMES - 1), default=60, help="the clips' frame shown (0 or more)")
    parser.add_argument("--output", type=Path, default=REPO_ROOT / "out" / "caricature_sheet.png")
    args = parser.parse_args(argv)
    rows = []
    with Pipeline() as pipeline:
        for path in args.inputs or default_inputs():
            try:
                made = row(pipeline, path, args.frame)
            except InputError as exc:
                print(f"{path.name}: left out ({exc})")
                continue
            if made is None:
                print(f"{path.name}: no face drawn, left out")
                continue
            rows.append(made)
    if not rows:
        print("no input had a face")
        return 1
    args.output.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.output), np.vstack(rows))
    print(f"wrote {args.output} ({len(rows)} rows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
