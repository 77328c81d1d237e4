"""``batch`` against ``process`` one clip after another, and what a cluster would take, from measured figures.

    python -m benchmarks.batch_scaling [--rounds R] [--clips NAME ...] [--ray] [--machines N ...] [--json OUT.json]

Each round runs the shared clips both ways, in alternating order (this
machine's speed drifts): every clip through its own ``python -m stream_cari
process`` one after another, and all of them through one ``stream-cari
batch`` (one worker per core; with ``--ray``, also through ``batch --ray``).
It prints the wall time of each and checks that the files are the same.

From the sequential runs it sizes one clip's cost: the time outside the frame
loop (interpreter start, imports, networks and face model, the renderer's
set-up and what comes after the last frame: the job's wall time from its
``--report`` against the process's) and the time a frame takes at 640×480
(``stream-cari bench --size 640x480``, one job alone). With the batch's gain
over sequential runs on this machine, it states what 10,000 one-minute clips
at 640×480 and 30 fps would take on N such machines: an extrapolation from
these figures, not a measurement of a cluster.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import linked_clips, shared_dir
from stream_cari.arguments import int_in
from stream_cari.io.atomic import write_file_atomic

#: The cluster sized on paper: how many clips, how long, at what rate.
PAPER_CLIPS = 10_000
PAPER_CLIP_S = 60.0
PAPER_FPS = 30.0
DEFAULT_MACHINES = (1, 10, 100)


def _stream_cari(*arguments: str) -> float:
    """Run ``python -m stream_cari ARGUMENTS``; its wall time in seconds."""
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "stream_cari", *arguments], capture_output=True, text=True)
    wall_s = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"stream-cari {' '.join(arguments)} failed ({done.returncode}): {done.stderr.strip()}")
    return wall_s


def _digests(folder: Path) -> dict[str, str]:
    return {path.name: hashlib.sha256(path.read_bytes()).hexdigest() for path in sorted(folder.glob("*.mp4"))}


def _sequential(clips: list[Path], out: Path) -> dict:
    out.mkdir()
    walls, loops, frames = [], [], []
    started = time.perf_counter()
    for clip in clips:
        report_path = out / f"{clip.stem}.report.json"
        walls.append(_stream_cari("process", str(clip), "-o", str(out / f"{clip.stem}.mp4"),
                                  "--report", str(report_path)))
        report = json.loads(report_path.read_text())
        report_path.unlink()
        loops.append(report["wall_s"])
        frames.append(report["frames_in"])
    return {"wall_s": time.perf_counter() - started, "clip_wall_s": walls, "clip_loop_s": loops, "frames": frames,
            "digests": _digests(out)}


def _batch(folder: Path, out: Path, *engine: str) -> dict:
    report_path = out.parent / f"{out.name}.report.json"
    wall_s = _stream_cari("batch", str(folder), "-o", str(out), "--report", str(report_path), *engine)
    report = json.loads(report_path.read_text())
    return {"wall_s": wall_s, "workers": report["workers"], "frames": report["totals"]["frames_in"],
            "digests": _digests(out)}


def _frame_s_at_640x480(clip: Path, scratch: Path) -> float:
    """Seconds a frame takes at 640×480, one job alone (``bench``'s end-to-end rate)."""
    figures = scratch / "bench.json"
    _stream_cari("bench", str(clip), "--size", "640x480", "--frames", "300", "--json", str(figures))
    return 1.0 / json.loads(figures.read_text())["fps"]


def _paper_cluster(outside_loop_s: float, frame_s: float, batch_gain: float, machines: list[int]) -> dict:
    """10,000 one-minute clips at 640×480 on N machines like this one, from the measured figures."""
    clip_s = outside_loop_s + PAPER_CLIP_S * PAPER_FPS * frame_s
    machine_s = PAPER_CLIPS * clip_s / batch_gain
    return {"clips": PAPER_CLIPS, "clip_s": PAPER_CLIP_S, "fps": PAPER_FPS,
            "one_clip_alone_s": clip_s, "outside_loop_share": outside_loop_s / clip_s,
            "hours_on": {str(count): machine_s / count / 3600 for count in machines}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int_in(1, 20), default=2, help="alternating rounds (default 2)")
    parser.add_argument("--clips", nargs="+", metavar="NAME", help="shared clips by name (default: all)")
    parser.add_argument("--ray", action="store_true", help="also run batch --ray (a local Ray cluster)")
    parser.add_argument("--machines", type=int_in(1, 100_000), nargs="+", default=list(DEFAULT_MACHINES),
                        metavar="N", help="cluster sizes to state (default 1 10 100)")
    parser.add_argument("--json", type=Path, metavar="OUT.json", help="write the figures")
    args = parser.parse_args(argv)
    recordings = shared_dir() / "recordings"
    clips = sorted(recordings.glob("*.mp4"))
    if args.clips:
        clips = [recordings / name for name in args.clips]
    missing = [str(clip) for clip in clips if not clip.is_file()]
    if not clips or missing:
        raise SystemExit(f"batch_scaling: no shared clips to run ({', '.join(missing) or recordings})")
    rounds = []
    with tempfile.TemporaryDirectory(prefix="batch-scaling-") as scratch_name:
        scratch = Path(scratch_name)
        folder = linked_clips(scratch, clips)
        for number in range(args.rounds):
            arms = ["sequential", "batch"] if number % 2 == 0 else ["batch", "sequential"]
            if args.ray:
                arms.append("ray")
            result = {"order": arms}
            for arm in arms:
                out = scratch / f"{arm}{number}"
                if arm == "sequential":
                    result[arm] = _sequential([folder / clip.name for clip in clips], out)
                else:
                    result[arm] = _batch(folder, out, *(["--ray"] if arm == "ray" else []))
                print(f"round {number + 1} {arm}: {result[arm]['wall_s']:.1f} s", file=sys.stderr, flush=True)
            result["same_files"] = all(result[arm]["digests"] == result["sequential"]["digests"]
                                       for arm in arms if arm != "sequential")
            rounds.append(result)
        frame_s = _frame_s_at_640x480(clips[0], scratch)
    sequential = [r["sequential"] for r in rounds]
    outside = [wall - loop for run in sequential for wall, loop in zip(run["clip_wall_s"], run["clip_loop_s"])]
    gains = [r["sequential"]["wall_s"] / r["batch"]["wall_s"] for r in rounds]
    figures = {
        "clips": [clip.name for clip in clips], "frames": sum(sequential[0]["frames"]),
        "rounds": [{arm: {key: value for key, value in r[arm].items() if key != "digests"} if isinstance(r[arm], dict)
                    else r[arm] for arm in r} for r in rounds],
        "sequential_s": [run["wall_s"] for run in sequential], "batch_s": [r["batch"]["wall_s"] for r in rounds],
        "ray_s": [r["ray"]["wall_s"] for r in rounds if "ray" in r],
        "same_files": all(r["same_files"] for r in rounds),
        "batch_over_sequential": statistics.median(gains),
        "outside_loop_s_median": statistics.median(outside),
        "outside_loop_share_of_shared_clips": sum(outside) / sum(sum(run["clip_wall_s"]) for run in sequential),
        "frame_s_at_640x480": frame_s,
    }
    figures["paper_cluster"] = _paper_cluster(figures["outside_loop_s_median"], frame_s,
                                              figures["batch_over_sequential"], args.machines)
    if args.json:
        write_file_atomic(args.json, json.dumps(figures, indent=1).encode())
    print(json.dumps({key: value for key, value in figures.items() if key != "rounds"}, indent=1))
    return 0 if figures["same_files"] else 1


if __name__ == "__main__":
    sys.exit(main())
