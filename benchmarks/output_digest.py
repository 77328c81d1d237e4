"""SHA-256 of what the commands write on the shared clips: a restructuring must leave them unchanged.

    python -m benchmarks.output_digest [--tree CHECKOUT] [--frames N] [--clips NAME ...] [--json OUT.json]

Each shared clip goes through ``process`` (overlay, then avatar with the
cartoon style and a turntable), ``landmarks --json --draw`` and ``fit --json
--mesh``, and one annotated photo through ``photo -o --json --mesh``, each a
``python -m stream_cari`` of its own, run with this interpreter from a
scratch folder, so the package it imports is the installed one, or the one
in ``--tree`` (an older checkout: ``git worktree add /tmp/old REV``; set
``STREAM_CARI_ASSETS`` when the face model is not beside it).
Reports are left out: they hold timings. Compare two runs' JSON for a
restructuring's "bit for bit".
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.common import shared_dir
from stream_cari.arguments import int_in
from stream_cari.io.atomic import write_file_atomic

#: Frames of each clip: enough for a new track, bakes, fills and an avatar's turn.
DEFAULT_FRAMES = 60
#: The commands run on every clip: (name, arguments after the input, outputs they write).
CLIP_COMMANDS = (
    ("process", ["process", "{input}", "-o", "{out}/overlay.mp4"], ["overlay.mp4"]),
    ("avatar", ["process", "{input}", "-o", "{out}/avatar.mp4", "--mode", "avatar", "--cartoon",
                "--turntable", "30", "--style", "local", "--strength", "2"], ["avatar.mp4"]),
    ("landmarks", ["landmarks", "{input}", "--json", "{out}/landmarks.json", "--draw", "{out}/drawn.mp4"],
     ["landmarks.json", "drawn.mp4"]),
    ("fit", ["fit", "{input}", "--json", "{out}/fit.json", "--mesh", "{out}/head.obj"],
     ["fit.json", "head.obj", "head_texture.png", "head.mtl"]),
)
PHOTO_COMMAND = ["photo", "{input}", "-o", "{out}/photo.png", "--json", "{out}/photo.json",
                 "--mesh", "{out}/photo.glb"]
PHOTO_OUTPUTS = ["photo.png", "photo.json", "photo.glb"]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else "missing"


def _run(arguments: list[str], input_path: Path, out: Path, frames: int | None, outputs: list[str],
         tree: Path | None) -> dict:
    command = [sys.executable, "-m", "stream_cari",
               *[part.format(input=input_path, out=out) for part in arguments]]
    if frames is not None:
        command += ["--max-frames", str(frames)]
    environment = dict(os.environ)
    if tree is not None:
        environment["PYTHONPATH"] = str(tree.resolve())
    # From the output's folder: ``-m`` puts the working folder first on the path, and a checkout's
    # own package there would win over ``tree``.
    finished = subprocess.run(command, capture_output=True, text=True, cwd=out, env=environment)
    if finished.returncode != 0:
        return {"error": finished.stderr.strip().splitlines()[-1:] or [f"exit {finished.returncode}"]}
    return {name: _digest(out / name) for name in outputs}


def digests(frames: int, names: list[str] | None = None, tree: Path | None = None) -> dict:
    """Every output's SHA-256 by clip and command (the clips named, or all and a photo), made by the
    package in ``tree`` (default: the one this interpreter imports); an empty dict without the shared
    data."""
    shared = shared_dir()
    clips = sorted((shared / "recordings").glob("*.mp4"))
    photos = sorted((shared / "faces").glob("*.png"))[:1]
    if names is not None:
        clips = [clip for clip in clips if clip.stem in names]
        photos = [photo for photo in photos if photo.stem in names]
    result: dict = {}
    with tempfile.TemporaryDirectory() as scratch:
        for clip in clips:
            for name, arguments, outputs in CLIP_COMMANDS:
                out = Path(scratch) / clip.stem / name
                out.mkdir(parents=True)
                result[f"{clip.stem}/{name}"] = _run(arguments, clip, out, frames, outputs, tree)
                print(clip.stem, name, result[f"{clip.stem}/{name}"], file=sys.stderr)
        for photo in photos:
            out = Path(scratch) / photo.stem
            out.mkdir()
            result[f"{photo.stem}/photo"] = _run(PHOTO_COMMAND, photo, out, None, PHOTO_OUTPUTS, tree)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.output_digest", description=__doc__.split("\n")[0])
    parser.add_argument("--tree", type=Path, help="a checkout whose package makes the outputs (default: this one)")
    parser.add_argument("--frames", type=int_in(1, 100_000), default=DEFAULT_FRAMES, help="frames of each clip")
    parser.add_argument("--clips", nargs="+", metavar="NAME",
                        help="only these clips (file names without .mp4) and photos (without .png)")
    parser.add_argument("--json", type=Path, help="also write the digests here")
    args = parser.parse_args(argv)
    if args.tree is not None and not (args.tree / "stream_cari" / "__init__.py").is_file():
        parser.error(f"--tree {args.tree}: no stream_cari package in it")
    result = digests(args.frames, args.clips, args.tree)
    if not result:
        print(f"no shared clips under {shared_dir()}: nothing to digest", file=sys.stderr)
        return 1
    text = json.dumps(result, indent=1, sort_keys=True)
    print(text)
    if args.json is not None:
        write_file_atomic(args.json, text.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
