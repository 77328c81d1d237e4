"""Render a caricature video offscreen from Python, with the sound kept.

    python examples/caricature_video.py recordings/grace_hopper.mp4 out/hopper.mp4 --strength 1

The same objects ``stream-cari process`` drives: a source, a Pipeline and a sink.
"""

from __future__ import annotations

import argparse
from itertools import islice
from pathlib import Path

from stream_cari.config import RenderConfig
from stream_cari.io.sinks import open_sink
from stream_cari.io.sources import open_source
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.warp.caricature import CaricatureParams


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("input", type=Path)
    parser.add_argument("output", type=Path)
    parser.add_argument("--strength", type=float, default=1.0)
    parser.add_argument("--frames", type=int, default=None, help="stop after this many frames")
    args = parser.parse_args()
    config = PipelineConfig(caricature=CaricatureParams.from_style("local", strength=args.strength),
                            render=RenderConfig(mode="avatar", style="cartoon", turntable_deg=25.0))
    with open_source(args.input) as source, Pipeline(config) as pipeline:
        # Shaders compile now rather than on the first frame.
        pipeline.warm_up(source.size)
        sink = open_sink(args.output, source.size, source.fps, audio_from=source.audio_path)
        try:
            # process_stream renders on the pipeline's GL thread while it tracks the next frames.
            for rendered in pipeline.process_stream(islice(source, args.frames)):
                sink.write(rendered.image)
            sink.close()
        except BaseException:
            sink.abort()
            raise
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
