"""File and camera jobs over the pipeline: what ``stream-cari landmarks``, ``process``, ``photo`` and ``fit`` run.

Each job checks its paths, opens its source, drives its frames through the
frame loop (:func:`stream_cari.job_driver.drive`), records per-stage timings
in a :class:`~stream_cari.job_driver.JobReport`, and writes every output
under a temporary name that is renamed only when it is complete.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np

from stream_cari.config import FitConfig, TrackingConfig
from stream_cari.errors import InputError
from stream_cari.fitting.morphable import FitResult
from stream_cari.io.atomic import Publication, check_paths
from stream_cari.io.json_list import JsonListFile
from stream_cari.io.mesh import check_mesh_path, mesh_outputs, write_mesh
from stream_cari.io.sinks import open_sink
from stream_cari.io.sources import open_source
from stream_cari.io.video_source import VideoFileSource
from stream_cari.job_driver import (JobReport, Progress, build, check_frame_count, drive, for_source, job_inputs,
                                    output_of, report_for, warm_up)
from stream_cari.loop import Deliver, caricature_stream
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.records import face_json, fit_json, neutral_landmarks, photo_json, rounded
from stream_cari.stages import FitStage, LandmarkStage
from stream_cari.timings import FrameTimings
from stream_cari.types import Frame
from stream_cari.vision.drawing import draw_landmarks
from stream_cari.warp.caricature import CaricatureParams
from stream_cari.warp.dense import DenseFaceBuilder

#: Texture size of ``photo`` (relative to the full atlas): its mesh file carries the texture.
PHOTO_TEXTURE_SCALE = 1.0


def run_landmarks(input_path: str | Path | None = None, camera: int | None = None, *,
                  config: TrackingConfig = TrackingConfig(), fit_config: FitConfig = FitConfig(),
                  json_path: Path | None = None, video_path: Path | None = None, max_frames: int | None = None,
                  progress: Progress | None = None, stop: threading.Event | None = None,
                  replace_folder: bool = False) -> JobReport:
    """Track landmarks through an input; write JSON (with the fit) and/or a video with them drawn.

    Parameters
    ----------
    input_path, camera
        The source (see :func:`stream_cari.io.sources.open_source`).
    config : TrackingConfig
    fit_config : FitConfig
        The SMM fit behind the JSON's per-frame pose and expression.
    json_path : Path, optional
        Per-frame landmarks, pose and expression in the documented JSON layout.
    video_path : Path, optional
        The input with the landmarks drawn; audio copied through.
    max_frames : int, optional
        Stop after this many frames (cameras run until stopped otherwise).
    progress : callable, optional
        Called as ``progress(frames_done, frames_expected, elapsed_s)``.
    stop : threading.Event, optional
        Set it (from another thread, a signal handler) to end the input
        there as its end would: what came so far is written and kept, as a
        camera's job ends. With one given, a video's sound ends with its
        picture.
    replace_folder : bool
        Replace a frame folder an earlier run wrote under ``video_path``
        (any other folder there is refused).

    Returns
    -------
    JobReport

    Raises
    ------
    InputError
        Bad input, or an input that yields no frame; no output is left behind.
    OutputError
        An output that cannot be written, or that would be an input or
        another output (checked before anything is read): no partial file is
        left behind.
    """
    check_frame_count("max_frames", max_frames)
    check_paths(job_inputs(input_path), [output_of("--json", json_path), output_of("--draw", video_path, frames=True)],
                replace_folder=replace_folder)
    source = open_source(input_path, camera)
    report = report_for(source)
    stage, fit_stage = build(source, lambda: (
        LandmarkStage(for_source(config, source)),
        FitStage(fit_config, smoothing=config.smoothing) if json_path is not None else None))
    # Each frame's record written as it comes: a long video's would not fit in memory.
    frames_file = build(source, lambda: JsonListFile(json_path, {"input": str(source.path), "fps": source.fps},
                                                      "frames")) if json_path is not None else None

    def handle(frame: Frame) -> np.ndarray | None:
        timings = FrameTimings()
        result = stage(frame, timings)
        if fit_stage is not None:
            fit = fit_stage(result.face, timestamp_s=frame.timestamp_s, timings=timings)
            faces = [face_json(result.face) | fit_json(fit, fit_stage.sparse_model.expression_names)
                     ] if result else []
            frames_file.write({"index": frame.index, "timestamp_s": frame.timestamp_s, "faces": faces})
        if video_path is not None:
            with timings.stage("draw"):
                drawn = draw_landmarks(frame.image, result.face)
        report.count(bool(result), result.detected, timings.ms)
        return drawn if video_path is not None else None

    def stream(frames: Iterator[Frame], deliver: Deliver) -> Iterator[None]:
        for frame in frames:
            deliver(frame.index, frame.timestamp_s, handle(frame))
            yield

    with Publication() as outputs:
        if frames_file is not None:
            outputs.add(frames_file)
        drive(source, report, stream, video_path, max_frames, progress, outputs, stop, replace_folder)
    return report


def run_process(input_path: str | Path | None = None, camera: int | None = None, *, output_path: Path,
                config: PipelineConfig = PipelineConfig(), max_frames: int | None = None,
                progress: Progress | None = None, stop: threading.Event | None = None,
                report_path: Path | None = None, replace_folder: bool = False,
                segment_s: tuple[float, float] | None = None) -> JobReport:
    """Turn every frame of an input into its caricature; write the video (audio kept) or image.

    Frames without a face pass through unchanged (overlay) or repeat the last
    avatar (avatar): every decoded frame is written.

    Parameters
    ----------
    input_path, camera
        The source (see :func:`stream_cari.io.sources.open_source`).
    output_path : Path
        ``.mp4``/``.mkv``/``.mov``, an image, or a folder for PNG frames.
    config : PipelineConfig
    max_frames, progress, stop, replace_folder
        As for :func:`run_landmarks`.
    report_path : Path, optional
        The report's JSON (:meth:`JobReport.summary`), published with the output.
    segment_s : (float, float), optional
        Only the frames a video shows from the first time up to the second
        (seconds, the input's clock), without sound: a segment of a long
        clip (:meth:`~stream_cari.io.video_source.VideoFileSource.segment`).

    Returns
    -------
    JobReport

    Raises
    ------
    InputError, OutputError, RenderError
        Nothing is left under ``output_path`` or ``report_path``.
    """
    check_frame_count("max_frames", max_frames)
    check_paths(job_inputs(input_path, config),
                [output_of("-o", output_path, frames=True), output_of("--report", report_path)],
                replace_folder=replace_folder)
    source = open_source(input_path, camera)
    if segment_s is not None:
        if not isinstance(source, VideoFileSource):
            source.close()
            raise InputError(f"input {source.path}: only a video file has segments")
        build(source, lambda: source.segment(*segment_s))
    report = report_for(source)
    tracking = for_source(config.tracking, source)
    pipeline = build(source, lambda: Pipeline(replace(config, tracking=tracking)))
    with pipeline, Publication() as outputs:
        warm_up(pipeline, source)
        drive(source, report, caricature_stream(pipeline, report), output_path, max_frames, progress, outputs, stop,
              replace_folder)
        if report_path is not None:
            outputs.add_bytes(report_path, json.dumps(report.summary()).encode())
    return report


def run_photo(image_path: str | Path, *, config: PipelineConfig = PipelineConfig(), json_path: Path | None = None,
              output_path: Path | None = None, mesh_path: Path | None = None) -> dict:
    """The paper's single-photo mode: fit, caricature, and any of JSON, picture and textured mesh.

    Parameters
    ----------
    image_path : str or Path
        One image file.
    config : PipelineConfig
    json_path : Path, optional
        The fit (see :func:`photo_json`).
    output_path : Path, optional
        The caricature drawn as ``config.render`` says, as an image file.
    mesh_path : Path, optional
        ``.obj`` or ``.glb``: the caricature's dense mesh with its texture, in
        metres (``strength`` 0 gives the fitted face itself).

    Returns
    -------
    dict
        The JSON record.

    Raises
    ------
    InputError
        Not an image, an unreadable image, or no face in it.
    OutputError
        An output that cannot be written, or that would be an input or
        another output (checked before anything is read); nothing is left
        under any output's name.
    """
    check_mesh_path(mesh_path)
    check_paths(job_inputs(image_path, config),
                [output_of("--json", json_path), output_of("-o", output_path, frames=True),
                 *(mesh_outputs(mesh_path) if mesh_path is not None else [])])
    source = open_source(image_path)
    with source:
        if not source.is_still:
            raise InputError(f"input {source.path}: photo takes one image; use `stream-cari process` for video")
        frame = next(iter(source))
    # The exported mesh carries the texture: at least the full atlas size.
    render = replace(config.render, texture_scale=max(config.render.texture_scale, PHOTO_TEXTURE_SCALE))
    tracking = for_source(config.tracking, source)
    with Pipeline(replace(config, render=render, tracking=tracking)) as pipeline, Publication() as outputs:
        rendered = pipeline.process(frame)
        if not rendered.has_face:
            raise InputError(f"input {source.path}: no face found ({rendered.reason})")
        fit, face = pipeline.last_fit, pipeline.last_face
        record = photo_json(source.path, frame.size, face, fit, pipeline.fit.sparse_model.expression_names,
                            config.fit.dense_source, neutral_landmarks(pipeline.fit, fit.identity))
        if mesh_path is not None:
            model, atlas = pipeline.fit.face_model, pipeline.atlas
            write_mesh(mesh_path, pipeline.last_caricature, model.triangles, atlas.triangle_uvs, atlas.uvs,
                       texture_rgb=pipeline.texture_image(), publication=outputs)
        if output_path is not None:
            outputs.add(open_sink(output_path, frame.size, source.fps, single_frame=True)).write(rendered.image)
        if json_path is not None:
            outputs.add_bytes(json_path, json.dumps(record).encode())
    return record


def run_fit(input_path: str | Path | None = None, camera: int | None = None, *, json_path: Path,
            mesh_path: Path | None = None, config: PipelineConfig = PipelineConfig(), max_frames: int | None = None,
            progress: Progress | None = None, stop: threading.Event | None = None) -> dict:
    """The person's own 3D face from an image, a folder of images, a video or a camera.

    Every frame goes through the pipeline unexaggerated (so the kept texture
    bakes each new view); the identity is what the frames accumulated.

    Parameters
    ----------
    input_path, camera
        The source (see :func:`stream_cari.io.sources.open_source`).
    json_path : Path
        ``identity`` (100 coefficients, standard deviations),
        ``neutral_ibug68_3d_cm`` (68 × 3: mean plus identity modes at ICT's
        landmark vertices, model space), ``ibug68_3d_cm`` (the same with the
        last fitted frame's expression), ``expression`` (that frame's weights
        by name), ``sparse60_detail_cm`` (60 × 3: the person's landmark
        detail at the sparse points, what the identity modes do not reach:
        the running mean over the track's latest frames, model space),
        ``frames_in``, ``frames_used`` (frames with a fit),
        ``reprojection_px`` (that frame's mean landmark error).
    mesh_path : Path, optional
        ``.obj`` or ``.glb``: the neutral head (no expression) with the
        texture the kept atlas holds after the input, in metres.
    config : PipelineConfig
        Tracking and fit settings (the exaggeration is not used).
    max_frames, progress, stop
        As for :func:`run_landmarks`.

    Returns
    -------
    dict
        The JSON record.

    Raises
    ------
    InputError
        Bad input, or no frame with a face.
    OutputError
        An output that cannot be written, or that would be an input or
        another output; nothing is left under any output's name.
    """
    check_frame_count("max_frames", max_frames)
    check_mesh_path(mesh_path)
    check_paths(job_inputs(input_path, config),
                [output_of("--json", json_path), *(mesh_outputs(mesh_path) if mesh_path is not None else [])])
    source = open_source(input_path, camera)
    unexaggerated = CaricatureParams(strength=0.0)
    render = replace(config.render, mode="overlay", texture_scale=max(config.render.texture_scale,
                                                                       PHOTO_TEXTURE_SCALE))
    tracking = for_source(config.tracking, source)
    pipeline = build(source, lambda: Pipeline(replace(config, caricature=unexaggerated, render=render,
                                                       tracking=tracking)))
    report = report_for(source)
    images = caricature_stream(pipeline, report)
    fits: list[FitResult] = []

    def stream(frames: Iterator[Frame], deliver: Deliver) -> Iterator[None]:
        for _ in images(frames, deliver):
            # The stream works a frame ahead: the fit kept is the latest one, whichever frame it was.
            if pipeline.last_fit:
                fits[:] = [pipeline.last_fit]
            yield

    with pipeline, Publication() as outputs:
        warm_up(pipeline, source)
        drive(source, report, stream, None, max_frames, progress, outputs, stop)
        if not fits:
            raise InputError(f"input {source.path}: no face found in any of its {report.frames_in} frames")
        last_fit = fits[0]
        names = pipeline.fit.sparse_model.expression_names
        neutral = neutral_landmarks(pipeline.fit, last_fit.identity)
        record = {"input": str(source.path), "identity": rounded(last_fit.identity, 5),
                  "neutral_ibug68_3d_cm": rounded(neutral, 5), "ibug68_3d_cm": rounded(last_fit.ibug68, 5),
                  "expression": {name: round(float(w), 5) for name, w in zip(names, last_fit.expression)},
                  "sparse60_detail_cm": rounded(last_fit.detail60, 5),
                  "frames_in": report.frames_in, "frames_used": report.frames_with_face,
                  "reprojection_px": round(last_fit.reprojection_px, 4)}
        if mesh_path is not None:
            model, atlas = pipeline.fit.face_model, pipeline.atlas
            head = DenseFaceBuilder(model).from_model(last_fit.identity, np.zeros_like(last_fit.expression))
            write_mesh(mesh_path, head, model.triangles, atlas.triangle_uvs, atlas.uvs,
                       texture_rgb=pipeline.texture_image(), publication=outputs)
        outputs.add_bytes(json_path, json.dumps(record).encode())
    return record
