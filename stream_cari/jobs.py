"""File and camera jobs over the pipeline: what ``stream-cari landmarks``, ``process`` and ``photo`` run.

Each job opens its source and sinks, drives frames through the stages,
records per-stage timings in a :class:`JobReport`, and writes every output
under a temporary name that is renamed only when it is complete.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from itertools import islice
from pathlib import Path

import numpy as np

from stream_cari.config import FitConfig, TrackingConfig
from stream_cari.errors import InputError
from stream_cari.fitting.morphable import FitResult
from stream_cari.io.atomic import Output, Publication, check_paths, write_file_atomic
from stream_cari.io.background_sink import BackgroundSink
from stream_cari.io.json_list import JsonListFile
from stream_cari.io.mesh import check_mesh_path, mesh_outputs, write_mesh
from stream_cari.io.sinks import check_sink_suffix, is_folder_output, open_sink
from stream_cari.io.sources import input_files, open_source
from stream_cari.loop import Deliver, FrameTally, Latency, Outputs, Stream, caricature_stream, run_frames
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.stages import FitStage, LandmarkStage
from stream_cari.timings import FrameTimings
from stream_cari.types import Frame, TrackedFace
from stream_cari.vision.drawing import draw_landmarks
from stream_cari.vision.tracking import STILL_SETTLE_PASSES
from stream_cari.warp.caricature import CaricatureParams
from stream_cari.warp.dense import DenseFaceBuilder

Progress = Callable[[int, int, float], None]
#: Texture size of ``photo`` (relative to the full atlas): its mesh file carries the texture.
PHOTO_TEXTURE_SCALE = 1.0


@dataclass(kw_only=True)
class JobReport(FrameTally):
    """What a run read, wrote and how long each stage and frame took (each series in constant memory)."""

    input: str
    frames_in: int = 0
    frames_out: int = 0
    frames_in_header: int = 0
    #: Damaged frames the decoder could not read and the job went past.
    frames_skipped: int = 0
    warnings: list[str] = field(default_factory=list)
    latency: Latency = field(default_factory=Latency)
    wall_s: float = 0.0

    def summary(self) -> dict:
        """JSON-ready figures: counts, per-stage median and p95 ms (in pipeline order), latency, fps."""
        return {"input": self.input, "frames_in": self.frames_in, "frames_out": self.frames_out,
                "frames_with_face": self.frames_with_face, "detections": self.detections,
                "frames_in_header": self.frames_in_header, "frames_skipped": self.frames_skipped,
                "warnings": self.warnings, "stages": self.stages_summary(), **self.latency.summary(),
                "wall_s": self.wall_s, "fps": self.frames_in / self.wall_s if self.wall_s > 0 else 0.0}


def face_json(face: TrackedFace) -> dict:
    """The per-face landmark record of ``stream-cari landmarks --json``."""
    return {"box": face.box.as_list(), "score": float(face.presence),
            "ibug68": np.round(face.ibug68.astype(np.float64), 3).tolist(),
            "sparse60": np.round(face.sparse60.astype(np.float64), 3).tolist(),
            "mesh468": np.round(face.mesh468.astype(np.float64), 3).tolist()}


def fit_json(fit: FitResult, expression_names: tuple[str, ...]) -> dict:
    """Per-face fit fields of the JSON outputs: pose and expression (or why there is none)."""
    if not fit:
        return {"pose": None, "expression": None, "fit_failure": fit.reason}
    return {"pose": fit.pose.as_json(),
            "expression": {name: round(float(w), 4) for name, w in zip(expression_names, fit.expression)},
            "reprojection_px": round(fit.reprojection_px, 3)}


def _rounded(array: np.ndarray, digits: int) -> list:
    return np.round(np.asarray(array, np.float64), digits).tolist()


def neutral_landmarks(fit_stage: FitStage, identity: np.ndarray) -> np.ndarray:
    """The person's face without expression (mean plus identity modes) at ICT's 68 landmark vertices;
    (68, 3) cm, model space."""
    model = fit_stage.sparse_model
    return fit_stage.fitter.shape(identity, np.zeros(model.expression_count), model.landmark_rows)


def photo_json(source_path: Path, size: tuple[int, int], face: TrackedFace, fit: FitResult,
               expression_names: tuple[str, ...], dense_source: str, neutral_ibug68: np.ndarray) -> dict:
    """The record of ``stream-cari photo --json``."""
    return {"input": str(source_path), "image_size": list(size), "box": face.box.as_list(),
            "landmarks_ibug68_px": _rounded(face.ibug68, 3),
            "pose": fit.pose.as_json(), "identity": _rounded(fit.identity, 5),
            "expression": {name: round(float(w), 5) for name, w in zip(expression_names, fit.expression)},
            "sparse60_3d_cm": _rounded(fit.sparse60, 5), "ibug68_3d_cm": _rounded(fit.ibug68, 5),
            "neutral_ibug68_3d_cm": _rounded(neutral_ibug68, 5),
            "reprojection_px": round(fit.reprojection_px, 4), "dense_source": dense_source}


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON under a temporary name and rename it into place."""
    write_file_atomic(path, json.dumps(data).encode())


def output_of(role: str, path: Path | None, frames: bool = False) -> Output | None:
    """``path`` as an :class:`Output` for :func:`check_paths` (None stays None); ``frames``: written
    by :func:`open_sink`, so its suffix must be one it knows, and a name without one is a folder."""
    if path is None:
        return None
    if frames:
        check_sink_suffix(path)
    return Output(role, Path(path), folder=frames and is_folder_output(path))


def job_inputs(input_path: str | Path | None, config: PipelineConfig | None = None) -> list[tuple[str, Path]]:
    """What a job reads, as the inputs of :func:`check_paths`: the input (a folder's pictures too) and
    the avatar's background picture."""
    inputs = [("input", path) for path in input_files(input_path)]
    if config is not None and config.render.background_image is not None:
        inputs.append(("--background", Path(config.render.background_image)))
    return inputs


def check_frame_count(name: str, count: int | None) -> None:
    """A limit on frames (``max_frames``, ``frames``) must let at least one through; None is no limit."""
    if count is not None and count < 1:
        raise ValueError(f"{name} must be >= 1 (or None for every frame), got {count}")


def _timed_frames(source, report: JobReport, outputs: Outputs, stop: threading.Event | None) -> Iterator[Frame]:
    """The frames of ``source`` until ``stop`` is set, their decode times into ``report``, each's
    arrival into ``outputs``."""
    frames = iter(source)
    # A video file's first frame decodes from its opening on; what the job waited for it before this
    # is counted here (a wait inside the iteration is timed with it).
    decoded_before_s = source.first_frame_wait_s
    while stop is None or not stop.is_set():
        start = time.perf_counter()
        frame = next(frames, None)
        if frame is None:
            return
        ready = time.perf_counter()
        outputs.arrived(frame, ready)
        report.stage_ms["decode"].add((ready - start + decoded_before_s) * 1e3)
        decoded_before_s = 0.0
        yield frame


def drive(source, report: JobReport, stream: Stream, video_path: Path | None, max_frames: int | None,
          progress: Progress | None, outputs: Publication, stop: threading.Event | None = None,
          replace_folder: bool = False) -> None:
    """Every frame of ``source`` through ``stream``; its images to ``video_path`` with the audio kept.

    ``stream`` is as :func:`stream_cari.loop.run_frames` takes it. The
    video is finished into ``outputs``, to be published with the job's other
    outputs; nothing is left under ``video_path`` when anything fails. A
    source that yields no frame is an :class:`InputError`; a container that
    claims more frames than decode is reported as a warning. ``stop``, once
    set, ends the input there as its end would (a camera's job is finished,
    its output kept); with one given, the sound ends with the picture, as
    with ``max_frames``. A frame folder under ``video_path`` is replaced only
    with ``replace_folder`` (see :class:`PngSequenceSink`).
    """
    started = time.perf_counter()
    waited_before_s = source.first_frame_wait_s
    with source:
        recording = None
        if video_path is not None:
            # Encoded on a thread of its own, overlapping the next frames' tracking and rendering.
            # A job told to stop after some frames keeps the sound of those frames only.
            recording = outputs.add(BackgroundSink(open_sink(
                video_path, source.size, source.fps, audio_from=source.audio_path, single_frame=source.is_still,
                sound_ends_with_picture=max_frames is not None or stop is not None, replace_folder=replace_folder)))
        fan_out = Outputs(report.latency, recording)
        frames = islice(_timed_frames(source, report, fan_out, stop), max_frames)

        def count() -> None:
            report.frames_in += 1
            if progress is not None:
                progress(report.frames_in, report.frames_in_header, time.perf_counter() - started)

        run_frames(frames, stream, fan_out, count)
        if report.frames_in == 0:
            raise InputError(f"input {source.path}: no frame could be decoded")
        report.frames_out = fan_out.frames_written
        report.stage_ms["encode"].extend(fan_out.finish_recording())
    report.frames_skipped = source.frames_skipped
    if report.frames_skipped:
        count = report.frames_skipped
        report.warnings.append(f"{count} damaged frame{'s' if count != 1 else ''} could not be decoded and "
                               f"{'were' if count != 1 else 'was'} skipped")
    decode_error = source.decode_error
    if decode_error:
        report.warnings.append(f"decoding stopped after {report.frames_in} frames: {decode_error}")
    stopped = stop is not None and stop.is_set()
    if max_frames is None and not stopped:
        _warn_of_a_missing_end(report, source, fan_out)
    accounted = report.frames_in + report.frames_skipped
    if max_frames is None and not stopped and report.frames_in_header and accounted != report.frames_in_header:
        report.warnings.append(f"the container claims {report.frames_in_header} frames; "
                               f"{report.frames_in} decoded and processed")
    # With the wait for the first frame before the start, as _timed_frames counts it.
    report.wall_s = time.perf_counter() - started + waited_before_s


#: A video whose frames end this much before the file says it does (seconds, or this share of its
#: length if more) warns that its end could not be read: an audio track may outlast the picture a little.
MISSING_END_S = 1.0
MISSING_END_SHARE = 0.1


def _warn_of_a_missing_end(report: JobReport, source, delivered: Outputs) -> None:
    """Warn when the frames stopped well before the end the container gives (damage that the
    demuxer could not get past, in a file with no frame count to compare with)."""
    duration = source.duration_s
    if not duration or delivered.last_timestamp_s is None:
        return
    until = delivered.last_timestamp_s - delivered.first_timestamp_s + 1.0 / source.fps
    if duration - until > max(MISSING_END_S, MISSING_END_SHARE * duration):
        report.warnings.append(f"the frames stop at {until:.2f} s of the {duration:.2f} s the file says it lasts: "
                               f"about {round((duration - until) * source.fps)} frames past them could not be read")


def for_source(config: TrackingConfig, source) -> TrackingConfig:
    """``config`` with the thorough detection a still image can afford (every face, small ones too) and
    its single crop refinement (:data:`~stream_cari.vision.tracking.STILL_SETTLE_PASSES`)."""
    if not source.is_still:
        return config
    return replace(config, detector=replace(config.detector, thorough=True),
                   tracker=replace(config.tracker, settle_passes=STILL_SETTLE_PASSES))


def build(source, make: Callable):
    """``make()``, closing ``source`` if it fails (a missing model, no OpenGL): the job never started."""
    try:
        return make()
    except BaseException:
        source.close()
        raise


def warm_up(pipeline: Pipeline, source) -> None:
    """Compile the renderer's shaders at the source's size before its first frame (a still's one frame
    would wait as long either way)."""
    if not source.is_still:
        pipeline.warm_up(source.size)


def report_for(source) -> JobReport:
    return JobReport(input=str(source.path), frames_in_header=source.frames_in_header)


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
        report.detections += int(result.detected)
        report.frames_with_face += int(bool(result))
        if fit_stage is not None:
            fit = fit_stage(result.face, timestamp_s=frame.timestamp_s, timings=timings)
            faces = [face_json(result.face) | fit_json(fit, fit_stage.sparse_model.expression_names)
                     ] if result else []
            frames_file.write({"index": frame.index, "timestamp_s": frame.timestamp_s, "faces": faces})
        if video_path is not None:
            with timings.stage("draw"):
                drawn = draw_landmarks(frame.image, result.face)
        for name, value in timings.ms.items():
            report.stage_ms[name].add(value)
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
                report_path: Path | None = None, replace_folder: bool = False) -> JobReport:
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
        by name), ``frames_in``, ``frames_used`` (frames with a fit),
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
        record = {"input": str(source.path), "identity": _rounded(last_fit.identity, 5),
                  "neutral_ibug68_3d_cm": _rounded(neutral, 5), "ibug68_3d_cm": _rounded(last_fit.ibug68, 5),
                  "expression": {name: round(float(w), 5) for name, w in zip(names, last_fit.expression)},
                  "frames_in": report.frames_in, "frames_used": report.frames_with_face,
                  "reprojection_px": round(last_fit.reprojection_px, 4)}
        if mesh_path is not None:
            model, atlas = pipeline.fit.face_model, pipeline.atlas
            head = DenseFaceBuilder(model).from_model(last_fit.identity, np.zeros_like(last_fit.expression))
            write_mesh(mesh_path, head, model.triangles, atlas.triangle_uvs, atlas.uvs,
                       texture_rgb=pipeline.texture_image(), publication=outputs)
        outputs.add_bytes(json_path, json.dumps(record).encode())
    return record
