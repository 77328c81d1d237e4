"""Per-stage milliseconds per frame of the landmark job (decode → encode).

Runs ``run_landmarks`` with a drawn output video on each clip and prints the
median and 95th percentile of every stage, the detector runs and the fps.

    python -m benchmarks.stage_timing [CLIP ...]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from benchmarks.common import REPO_ROOT, shared_dir, write_json
from stream_cari.jobs import run_landmarks
from stream_cari.pipeline import STAGES


def main(argv: list[str]) -> int:
    clips = [Path(a) for a in argv] or (
        sorted((REPO_ROOT / "recordings").glob("*.mp4")) + sorted((shared_dir() / "recordings").glob("*.mp4")))
    report = {}
    header = " ".join(f"{s:>13}" for s in STAGES)
    print(f"{'clip':<20} {'frames':>6} {'detect':>6} {header} {'fps':>6}   (median/p95 ms)")
    with tempfile.TemporaryDirectory() as scratch:
        for clip in clips:
            summary = run_landmarks(clip, video_path=Path(scratch) / "drawn.mp4").summary()
            report[clip.name] = summary
            cells = " ".join(
                f"{summary['stages'][s]['median_ms']:6.2f}/{summary['stages'][s]['p95_ms']:6.2f}"
                if s in summary["stages"] else f"{'-':>13}" for s in STAGES)
            print(f"{clip.stem[:20]:<20} {summary['frames_in']:6d} {summary['detections']:6d} {cells} {summary['fps']:6.1f}")
    print(f"\nwrote {write_json('stage_timing.json', report)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
