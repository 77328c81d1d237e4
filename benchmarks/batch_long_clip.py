"""One clip much longer than the others: ``batch`` with it cut into segments against ``batch --whole-clips``.

    python -m benchmarks.batch_long_clip [--copies N] [--rounds R] [--workers N] [--json OUT.json]

The long clip is a shared clip joined to itself ``--copies`` times without
re-encoding (:class:`~stream_cari.io.video_join.JoinedVideo`; no sound), made
in a scratch folder beside three short shared clips. Each round runs the same
batch both ways, in alternating order (this machine's speed drifts), each
through its own ``python -m stream_cari batch``, and prints the wall times
and the segments the long clip was cut in.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import linked_clips, shared_dir
from stream_cari.arguments import int_in
from stream_cari.io.atomic import write_file_atomic
from stream_cari.io.video_join import JoinedVideo
from stream_cari.io.video_source import VideoFileSource

LONG_SOURCE = "liveportrait_d6.mp4"
SHORT_CLIPS = ("video_retalking_1.mp4", "video_retalking_2.mp4", "video_retalking_3.mp4")


def _long_clip(source: Path, copies: int, path: Path) -> float:
    """``source`` joined to itself ``copies`` times; the long clip's length in seconds."""
    with VideoFileSource(source) as clip:
        step_s = sum(1 for _ in clip) / clip.fps
    with JoinedVideo(path, [source] * copies, [step_s * number for number in range(copies)]):
        pass
    return step_s * copies


def _batch(folder: Path, out: Path, *options: str) -> dict:
    report_path = out.parent / f"{out.name}.json"
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "stream_cari", "batch", str(folder), "-o", str(out),
                           "--report", str(report_path), *options], capture_output=True, text=True)
    wall_s = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"batch failed ({done.returncode}): {done.stderr.strip()}")
    report = json.loads(report_path.read_text())
    long = next(clip for clip in report["clips"] if Path(clip["input"]).name == "long.mp4")
    return {"wall_s": wall_s, "long_segments": long["segments"], "long_wall_s": long["wall_s"],
            "frames": report["totals"]["frames_in"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int_in(2, 100), default=4, help="the long clip's copies of its source (4)")
    parser.add_argument("--rounds", type=int_in(1, 20), default=1, help="alternating rounds (default 1)")
    parser.add_argument("--workers", type=int_in(2, 4096), help="batch's --workers (default: one per core)")
    parser.add_argument("--json", type=Path, metavar="OUT.json", help="write the figures")
    args = parser.parse_args(argv)
    recordings = shared_dir() / "recordings"
    needed = [recordings / name for name in (LONG_SOURCE, *SHORT_CLIPS)]
    if not all(path.is_file() for path in needed):
        raise SystemExit(f"batch_long_clip: needs {', '.join(str(path) for path in needed)}")
    rounds = []
    with tempfile.TemporaryDirectory(prefix="batch-long-") as scratch_name:
        scratch = Path(scratch_name)
        folder = linked_clips(scratch, [recordings / name for name in SHORT_CLIPS])
        long_s = _long_clip(recordings / LONG_SOURCE, args.copies, folder / "long.mp4")
        for number in range(args.rounds):
            arms = ["segments", "whole"] if number % 2 == 0 else ["whole", "segments"]
            result = {}
            for arm in arms:
                out = scratch / f"{arm}{number}"
                workers = ["--workers", str(args.workers)] if args.workers else []
                result[arm] = _batch(folder, out, *workers, *(["--whole-clips"] if arm == "whole" else []))
                print(f"round {number + 1} {arm}: {result[arm]['wall_s']:.1f} s "
                      f"(the long clip in {result[arm]['long_segments']})", file=sys.stderr, flush=True)
            rounds.append(result)
    figures = {"long_clip_s": long_s, "short_clips": list(SHORT_CLIPS), "workers": args.workers, "rounds": rounds,
               "segments_over_whole": [r["segments"]["wall_s"] / r["whole"]["wall_s"] for r in rounds]}
    if args.json:
        write_file_atomic(args.json, json.dumps(figures, indent=1).encode())
    print(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
