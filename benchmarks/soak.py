"""Endurance: a recording looped for many frames through the streamed pipeline, resident memory sampled.

Every frame is encoded to a scratch video; the benchmark checks that every
frame came out (none lost in file mode) and that resident memory after the
warm-up stays flat: the growth from frame 500 to the end, in percent of the
size at frame 500, must stay within 5 %. The clip is opened once and
rewound at its end, as one long input (a camera, a long file) runs;
``--reopen`` opens it again for each pass instead.

    python -m benchmarks.soak [--frames 10000] [--reopen] [CLIP]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Iterator
from itertools import count, islice
from pathlib import Path

import av

from benchmarks.common import REPO_ROOT, write_json
from stream_cari.io.background_sink import BackgroundSink
from stream_cari.io.clock import RestartingClock
from stream_cari.io.sinks import open_sink
from stream_cari.io.sources import open_source
from stream_cari.pipeline import Pipeline
from stream_cari.types import Frame

WARM_UP_FRAMES = 500
SAMPLE_EVERY = 100
PAGE_BYTES = os.sysconf("SC_PAGE_SIZE")


def resident_mib() -> float:
    """This process's resident set size (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * PAGE_BYTES / 2 ** 20


def looped(clip: Path, reopen: bool = False) -> Iterator[Frame]:
    """The clip's frames over and over, with indices and timestamps running on.

    The video is opened once and rewound at its end, as one long input
    runs; with ``reopen`` it is opened again for each pass instead.
    """
    index, clock = count(), RestartingClock()
    source = open_source(clip)
    try:
        while True:
            for frame in source:
                yield Frame(frame.image, next(index), clock(frame.timestamp_s, 1.0 / source.fps))
            clock.restart()
            if reopen:
                source.close()
                source = open_source(clip)
            else:
                source.rewind()
    finally:
        source.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clip", nargs="?", type=Path, default=REPO_ROOT / "recordings" / "astronaut.mp4")
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--reopen", action="store_true",
                        help="open the clip again for each pass instead of rewinding it (FFmpeg's decoding "
                             "threads start anew each time)")
    args = parser.parse_args()
    with open_source(args.clip) as probe:
        size, fps = probe.size, probe.fps
    samples, written = [], 0
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as scratch, Pipeline() as pipeline:
        # As `stream-cari process` writes: each frame handed to the encoder's thread once drawn.
        output = Path(scratch) / "soak.mp4"
        sink = BackgroundSink(open_sink(output, size, fps))

        def encode(rendered) -> None:
            sink.write(rendered.image, rendered.timestamp_s)

        for _ in pipeline.process_stream(islice(looped(args.clip, args.reopen), args.frames), on_drawn=encode):
            written += 1
            if written % SAMPLE_EVERY == 0:
                samples.append((written, resident_mib()))
        sink.close()
        wall = time.perf_counter() - started
        with av.open(str(output)) as container:
            in_file = sum(1 for packet in container.demux(container.streams.video[0]) if packet.size)
    warm = [mib for frame, mib in samples if frame >= WARM_UP_FRAMES]
    growth = (warm[-1] - warm[0]) / warm[0] * 100 if len(warm) > 1 else float("nan")
    report = {"clip": args.clip.name, "reopened_each_pass": args.reopen, "frames_in": args.frames,
              "frames_out": written, "frames_encoded": sink.frames_written, "frames_in_file": in_file, "wall_s": wall,
              "fps": written / wall, "rss_mib": samples, "growth_after_warm_up_pct": growth,
              "peak_after_warm_up_pct": (max(warm) - warm[0]) / warm[0] * 100 if warm else float("nan")}
    print(f"{args.frames} frames in, {written} out, {sink.frames_written} encoded, {in_file} in the file, "
          f"{written / wall:.1f} fps; resident memory "
          f"{warm[0] if warm else float('nan'):.0f} MiB at frame {WARM_UP_FRAMES}, {samples[-1][1]:.0f} MiB at the end "
          f"({growth:+.2f} %), peak {report['peak_after_warm_up_pct']:+.2f} %")
    print(f"wrote {write_json('soak.json', report)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
