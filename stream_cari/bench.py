"""``stream-cari bench``: the whole job's speed on one input, and the cached TPS against a naive re-solve.

It runs the process job's own set-up and frame loop (:func:`stream_cari.job_driver.drive`)
into a scratch file, so its figures are the job's.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from stream_cari.io.atomic import Publication, check_paths
from stream_cari.io.sources import open_source
from stream_cari.job_driver import (build, check_frame_count, drive, job_inputs, output_of, report_for, warm_up,
                                    write_json_atomic)
from stream_cari.loop import caricature_stream
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.warp.tps import ThinPlateSpline

#: ``stream-cari bench`` without an input uses the embedded clip beside the package (a source checkout).
DEFAULT_BENCH_INPUT = Path(__file__).resolve().parent.parent / "recordings" / "astronaut.mp4"
#: Repeats of the TPS timing: the cached product is sub-millisecond.
TPS_REPEATS = 50


def turned_upright(size: tuple[int, int], source_size: tuple[int, int]) -> tuple[int, int]:
    """``size`` = (width, height) turned to the source's orientation, as a camera held upright.

    A landscape size becomes portrait for a portrait source (taller than
    wide) and the other way round; a square one, or any size for a square
    source, stays as it is: a portrait clip squeezed into a landscape size
    distorts faces past tracking.
    """
    width, height = size
    source_width, source_height = source_size
    if width == height or source_width == source_height or (width > height) == (source_width > source_height):
        return width, height
    return height, width


def tps_speed(builder_tps: ThinPlateSpline, repeats: int = TPS_REPEATS) -> dict:
    """The cached dense warp against a naive re-solve (system and evaluation matrix built anew), timed now.

    BLAS runs on one thread for both, as in the pipeline: a re-solve's
    factorisation on two threads sharing the cores would time thread start-up.
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _tps_speed(builder_tps, repeats)


def _tps_speed(builder_tps: ThinPlateSpline, repeats: int) -> dict:
    anchors, points = builder_tps.anchors, builder_tps.points
    targets = anchors + np.random.default_rng(0).normal(0.0, 0.3, anchors.shape)

    def timed(function, count):
        function()
        start = time.perf_counter()
        for _ in range(count):
            result = function()
        return (time.perf_counter() - start) / count * 1e3, result

    cached_ms, cached = timed(lambda: builder_tps.warp_points(targets), repeats)
    naive_ms, naive = timed(lambda: ThinPlateSpline(anchors).warp(points, targets), max(repeats // 10, 3))
    return {"cached_ms": cached_ms, "naive_ms": naive_ms, "naive_over_cached": naive_ms / cached_ms,
            "max_difference_cm": float(np.abs(cached - naive).max())}


def run_bench(input_path: str | Path | None = None, *, frames: int | None = 300,
              size: tuple[int, int] | None = (640, 480), config: PipelineConfig = PipelineConfig(),
              json_path: Path | None = None) -> dict:
    """The whole job's speed on one input, frames scaled to ``size`` (:func:`turned_upright`), the encoder included.

    Returns (and writes to ``json_path``) per-stage median and p95 ms,
    end-to-end fps with the median and p95 time between output frames
    (``frame_interval``), each frame's latency from its decoding to its
    hand-over to the outputs once drawn (``arrival_to_output``) and to the end of its
    write into the encoder (``arrival_to_written``; see :mod:`stream_cari.loop`), in ms and in
    frames of the output rate, and the cached-vs-naive TPS ratio measured in the same run. ``first_frame``
    says how long the first frame took to decode, beside the set-up, and
    how much of it the job waited for (and counts).
    """
    check_frame_count("frames", frames)
    path = Path(input_path) if input_path is not None else DEFAULT_BENCH_INPUT
    check_paths(job_inputs(path, config), [output_of("--json", json_path)])
    source = open_source(path)
    # Set up as the process job is: the first frame decodes meanwhile.
    pipeline = build(source, lambda: Pipeline(config))
    with pipeline, tempfile.TemporaryDirectory() as scratch, Publication() as outputs:
        if size is not None:
            size = turned_upright(size, source.size)
            source = build(source, lambda: source.scaled(size))
        report = report_for(source)
        warm_up(pipeline, source)
        drive(source, report, caricature_stream(pipeline, report), Path(scratch) / "bench.mp4", frames, None, outputs)
        tps = tps_speed(pipeline.caricature.builder.tps)
        # The scratch file is dropped with its folder, not published into it.
        outputs.abort()
    summary = report.summary()
    for latency in (summary["arrival_to_output"], summary["arrival_to_written"]):
        if latency and summary["fps"] > 0:
            # In frames of the measured output rate: how many frames behind the input the output runs.
            latency["median_frames"] = latency["median_ms"] * summary["fps"] / 1e3
    result = {"input": str(path), "size": list(size or source.size), "frames": report.frames_in,
              "frames_with_face": report.frames_with_face, "fps": summary["fps"],
              "frame_interval": summary["frame_interval"], "stages": summary["stages"],
              "arrival_to_output": summary["arrival_to_output"], "arrival_to_written": summary["arrival_to_written"],
              # Decoded beside the pipeline's set-up; the job counts only the wait.
              "first_frame": {"decode_ms": source.first_decode_s * 1e3, "waited_ms": source.first_frame_wait_s * 1e3},
              "tps": tps | {"vertices": int(pipeline.caricature.builder.rows.size)}}
    if json_path is not None:
        write_json_atomic(json_path, result)
    return result
