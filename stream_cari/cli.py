"""Command-line interface: ``stream-cari COMMAND …`` (also ``python -m stream_cari``).

The only module that prints to the terminal or exits the process. Errors that
stream-cari raises on purpose become one line on stderr and exit status 2
(argument errors too), and a ``batch`` that ran with a clip failing exits 1; an interrupted run exits 130 (SIGTERM interrupts as
Ctrl-C does), except ``live`` and a camera's job, which the first of either
ends cleanly, their output kept.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

from stream_cari import __version__, arguments, assets
from stream_cari.batch import BatchOptions, ClipResult, check_report_path, find_clips
from stream_cari.batch_engines import LocalPool, RayCluster
from stream_cari.batch_runner import BatchProgress, run_batch
from stream_cari.bench import run_bench
from stream_cari.config import (AVATAR_CAMERAS, DENSE_SOURCES, DETECTOR_KINDS, FIT_LANDMARKS, IDENTITY_METHODS,
                                RENDER_MODES, FitConfig)
from stream_cari.errors import StreamCariError
from stream_cari.io.image_sources import quiet_opencv_log
from stream_cari.job_driver import JobReport, write_json_atomic
from stream_cari.jobs import run_fit, run_landmarks, run_photo, run_process
from stream_cari.limits import (MAX_CAMERA_INDEX, MAX_FACE_INDEX, MAX_RETRIES, MAX_TURNTABLE_DEG,
                                MAX_VIRTUAL_CAMERA_FPS, MAX_WORKERS)
from stream_cari.live import VirtualCamera, run_live
from stream_cari.model.sparse import ORGANS
from stream_cari.pipeline import PipelineConfig
from stream_cari.warp.caricature import NORMS, STYLES, THRESHOLD_RULES, CaricatureParams

EXIT_ERROR = 2
#: ``batch``: it ran, and at least one clip failed (each is listed, with its error).
EXIT_CLIPS_FAILED = 1
EXIT_INTERRUPTED = 130
#: As a shell reports a program ended by SIGPIPE: its reader (``| head``) left before the output ended.
EXIT_READER_LEFT = 128 + signal.SIGPIPE
DESCRIPTION = ("Textured, exaggerated 3D caricatures of faces in video, images and cameras, after Shu et al., "
               "'3D Facial Caricaturing Based on Sparse Morphable Model' (2010).")


class _OneLineErrors(argparse.ArgumentParser):
    """Argument errors in one line, as every other error is, pointing at ``--help`` for the usage."""

    def error(self, message: str):
        self.exit(EXIT_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _add_input_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", nargs="?", help="video file, image, or folder of images")
    parser.add_argument("--camera", type=arguments.int_in(0, MAX_CAMERA_INDEX), metavar="N",
                        help="read camera N instead of a file")
    _add_detection_arguments(parser)
    parser.add_argument("--no-smooth", action="store_true", help="turn the One Euro landmark filter off")
    parser.add_argument("--max-frames", type=arguments.frame_count, metavar="N", help="stop after N frames")


def _add_replace_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--replace", action="store_true",
                        help="replace a folder of PNG frames an earlier run wrote under the output's name "
                             "(no other folder is ever replaced)")


def _add_detection_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--detector", choices=DETECTOR_KINDS, default="blazeface",
                        help="face detector (default: blazeface, with haar as fallback)")
    parser.add_argument("--face", type=arguments.int_in(0, MAX_FACE_INDEX), metavar="N",
                        help="with several faces, use the N-th from the left (default: the largest)")


def _add_fit_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fit-landmarks", choices=FIT_LANDMARKS, default=FitConfig().landmarks,
                        help="mesh: the face-mesh network's points on the model's surface (default); "
                             "sparse60: the paper's 60, the contour on the silhouette")
    parser.add_argument("--identity-method", choices=IDENTITY_METHODS, default="map",
                        help="map: MAP under the identity prior (default); paper: the paper's eq. 6")
    parser.add_argument("--fit-depth-sigma", type=arguments.depth_sigma, default=FitConfig().depth_sigma_cm,
                        metavar="CM",
                        help="take the face-mesh network's depth as a weak cue at this expected error, cm "
                             "(default 0: the image plane alone; the face-mesh MAP fit only, ignored with "
                             "--fit-landmarks sparse60 or --identity-method paper)")
    parser.add_argument("--dense-source", choices=DENSE_SOURCES, default="model",
                        help="dense mesh: the ICT reconstruction (model, default) or the GFM warped by TPS")


def _add_caricature_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = CaricatureParams()
    group = parser.add_argument_group("caricature")
    group.add_argument("--style", choices=tuple(STYLES), default="balanced",
                       help="exaggerate the global structure, the organs' local shape, or both (default)")
    group.add_argument("--strength", type=arguments.strength, default=defaults.strength, metavar="B",
                       help=f"how much further from the mean face: 0 = as fitted, 0.5 subtle, 1 plain to see, "
                            f"2 strong (default {defaults.strength})")
    group.add_argument("--norm", choices=NORMS, default=defaults.norm,
                       help="the average face to exaggerate against: the mean of real people's fits (population, "
                            "default) or the face model's own mean (ict, the paper's)")
    group.add_argument("--local-weight", type=arguments.unit_float, metavar="W",
                       help="blend weight of the local shape in [0, 1] (overrides --style)")
    group.add_argument("--organ", type=arguments.organ_weight, action="append", default=[], metavar="ORGAN=W",
                       help=f"strength multiplier for one organ ({', '.join(ORGANS)}); repeatable")
    group.add_argument("--threshold", choices=THRESHOLD_RULES, default=defaults.threshold,
                       help="exaggerate every difference (none: Brennan's rule; the default), those beyond 20%% "
                            "either way (symmetric: the paper's), or only positive ones, as its equations are printed")
    group.add_argument("--exaggerate-expression", action="store_true",
                       help="exaggerate the expressive face, not just the neutral one")
    group.add_argument("--no-landmark-detail", action="store_true",
                       help="exaggerate the fitted identity alone, not the detail the landmarks show beyond "
                            "the face model's modes")
    render = parser.add_argument_group("rendering")
    render.add_argument("--mode", choices=RENDER_MODES, default="overlay",
                        help="overlay: over the frame at the person's pose (default); avatar: the head alone")
    render.add_argument("--cartoon", action="store_true", help="cel-shaded colours and an outline")
    render.add_argument("--background", type=arguments.background, metavar="#RRGGBB|IMAGE",
                        help="avatar background colour or picture")
    render.add_argument("--avatar-camera", choices=AVATAR_CAMERAS, default="follow",
                        help="avatar: follow the person (default) or a fixed frontal view")
    render.add_argument("--turntable", type=arguments.float_in(0.0, MAX_TURNTABLE_DEG), default=0.0, metavar="DEG",
                        help="avatar: swing the head by up to DEG degrees to show it is 3D")


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineErrors(prog="stream-cari", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"stream-cari {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_OneLineErrors)

    landmarks = commands.add_parser("landmarks", help="track face landmarks; write JSON and/or a drawn video")
    _add_input_arguments(landmarks)
    landmarks.add_argument("--json", type=arguments.output_path, metavar="OUT.json",
                           help="per-frame landmarks, pose, expression")
    landmarks.add_argument("--draw", type=arguments.output_path, metavar="OUT.mp4",
                           help="the input with landmarks drawn")
    _add_replace_argument(landmarks)
    _add_fit_arguments(landmarks)

    process = commands.add_parser("process", help="turn a video, image or camera into its caricature")
    _add_input_arguments(process)
    process.add_argument("-o", "--output", type=arguments.output_path, required=True, metavar="OUT.mp4",
                         help="output video (.mp4/.mkv/.mov, audio kept), image, or new folder for PNG frames")
    process.add_argument("--report", type=arguments.output_path, metavar="REPORT.json",
                         help="counts and per-stage timings")
    _add_replace_argument(process)
    _add_fit_arguments(process)
    _add_caricature_arguments(process)

    batch = commands.add_parser("batch", help="many videos and pictures into their caricatures, here or on a Ray "
                                              "cluster; a rerun skips what is up to date")
    batch.add_argument("inputs", type=Path, help="a folder (searched recursively) or a text file listing paths")
    batch.add_argument("-o", "--output", type=arguments.output_path, required=True, metavar="OUT_DIR",
                       help="output folder: each input's caricature at its relative path, videos as .mp4; "
                            "not inside the input folder")
    batch.add_argument("--workers", type=arguments.int_in(1, MAX_WORKERS), metavar="N",
                       help="clips at a time (default: one per core, or the Ray cluster's CPUs)")
    batch.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                       help="run each clip as a Ray task, on a local Ray cluster or the one at ADDRESS "
                            "(HOST:PORT, ray://HOST:PORT, auto); pip install 'stream-cari[ray]'")
    batch.add_argument("--report", type=arguments.output_path, metavar="REPORT.json",
                       help="per clip: frames in, out, with a face, fps, wall time, status; totals; the engine")
    batch.add_argument("--whole-clips", action="store_true",
                       help="process a long clip whole, never as segments at once (slower at the end of a batch; "
                            "its output is then the very file process writes)")
    _add_detection_arguments(batch)
    batch.add_argument("--no-smooth", action="store_true", help="turn the One Euro landmark filter off")
    batch.add_argument("--max-frames", type=arguments.frame_count, metavar="N", help="each clip's first N frames")
    _add_fit_arguments(batch)
    _add_caricature_arguments(batch)

    photo = commands.add_parser("photo", help="fit and caricature one photo; write the fit, picture and mesh")
    photo.add_argument("image", type=Path, help="an image file")
    photo.add_argument("--json", type=arguments.output_path, metavar="OUT.json",
                       help="pose, identity, expression, 3D landmarks")
    photo.add_argument("-o", "--output", type=arguments.output_path, metavar="OUT.png", help="the caricature, drawn")
    photo.add_argument("--mesh", type=arguments.output_path, metavar="OUT.obj|OUT.glb",
                       help="the caricature's textured mesh (--strength 0: the fitted face)")
    _add_detection_arguments(photo)
    _add_fit_arguments(photo)
    _add_caricature_arguments(photo)

    fit = commands.add_parser("fit", help="the person's own 3D face from an image, images, a video or a camera")
    _add_input_arguments(fit)
    fit.add_argument("--json", type=arguments.output_path, required=True, metavar="OUT.json",
                     help="identity, neutral and expressive 3D landmarks, expression, frames used")
    fit.add_argument("--mesh", type=arguments.output_path, metavar="OUT.obj|OUT.glb",
                     help="the neutral head with the texture the input gave it")
    _add_fit_arguments(fit)

    live = commands.add_parser("live", help="process a camera, or a file paced like one, as frames arrive")
    live.add_argument("--camera", type=arguments.int_in(0, MAX_CAMERA_INDEX), metavar="N",
                      help="camera N (default 0 without --input)")
    live.add_argument("--input", type=Path, metavar="FILE", help="a video file instead of a camera")
    live.add_argument("--realtime", action="store_true",
                      help="deliver the file's frames at its own frame rate, as a camera (default: each frame "
                           "once the last was processed, none dropped)")
    live.add_argument("-o", "--output", type=arguments.output_path, metavar="RECORD.mp4",
                      help="record the processed frames")
    _add_replace_argument(live)
    live.add_argument("--virtual-cam", nargs="?", const="", metavar="DEVICE",
                      help="show the output as a webcam (pip install 'stream-cari[virtualcam]'); optional device")
    live.add_argument("--vc-size", type=arguments.frame_size, metavar="WxH",
                      help="virtual camera size (default: the input's)")
    live.add_argument("--vc-fps", type=arguments.float_in(0.0, MAX_VIRTUAL_CAMERA_FPS, above_smallest=True),
                      metavar="FPS", help="virtual camera rate (default: the input's)")
    live.add_argument("--preview", type=arguments.preview_address, metavar="[HOST:]PORT",
                      help="serve the browser control panel (output and settings) on localhost:PORT, "
                           "or on HOST (anyone who reaches it can change the settings)")
    live.add_argument("--loop", action="store_true", help="start the --input file over when it ends")
    live.add_argument("--retry", type=arguments.int_in(0, MAX_RETRIES), default=0, metavar="N",
                      help="when the camera is lost, reopen it up to N times, a second apart (default 0: end)")
    live.add_argument("--max-frames", type=arguments.frame_count, metavar="N", help="stop after N processed frames")
    live.add_argument("--report", type=arguments.output_path, metavar="REPORT.json",
                      help="captured, processed and dropped frames, capture-to-output latency")
    _add_detection_arguments(live)
    live.add_argument("--no-smooth", action="store_true", help="turn the One Euro filters off")
    _add_fit_arguments(live)
    _add_caricature_arguments(live)

    bench = commands.add_parser("bench", help="the whole job's speed per stage on one input, at a chosen size")
    bench.add_argument("input", nargs="?", type=Path, help="a video (default: the embedded recordings/astronaut.mp4)")
    bench.add_argument("--frames", type=arguments.frame_count, default=300, metavar="N", help="frames at most (300)")
    bench.add_argument("--size", type=arguments.frame_size, default=(640, 480), metavar="WxH",
                       help="scale the frames to this size, turned for a portrait input (default 640x480; "
                            "480x640 for a portrait video)")
    bench.add_argument("--json", type=arguments.output_path, metavar="OUT.json", help="write the figures")
    _add_detection_arguments(bench)
    _add_fit_arguments(bench)
    _add_caricature_arguments(bench)

    fetch = commands.add_parser("fetch-assets", help=f"download the ICT Face Model from {assets.ICT_REPOSITORY}")
    fetch.add_argument("--dest", type=Path, help="assets folder (default: the user cache)")
    commands.add_parser("where", help="show where the networks and the face model are found")
    return parser


class Progress:
    """A one-line progress bar on stderr when it is a terminal."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def __call__(self, done: int, expected: int, elapsed_s: float) -> None:
        if not self.enabled or (done % 5 and done != expected):
            return
        fps = done / elapsed_s if elapsed_s > 0 else 0.0
        if expected:
            left = (expected - done) / fps if fps > 0 else 0.0
            bar = "#" * int(30 * done / expected)
            text = f"\r[{bar:<30}] {done}/{expected} frames  {fps:5.1f} fps  {left:5.0f} s left"
        else:
            text = f"\r{done} frames  {fps:5.1f} fps"
        sys.stderr.write(text)
        sys.stderr.flush()

    def finish(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _finish(report: JobReport) -> int:
    summary = report.summary()
    for warning in report.warnings:
        print(f"warning: {report.input}: {warning}", file=sys.stderr)
    print(f"{report.input}: {report.frames_in} frames in, {report.frames_out} out, "
          f"{report.frames_with_face} with a face, {summary['fps']:.1f} fps")
    return 0


class BatchDisplay:
    """A batch's progress bar on stderr when it is a terminal, and a line for each clip that ends
    (``-v``; failures always)."""

    def __init__(self, bar: bool, verbose: bool) -> None:
        self.bar, self.verbose = bar, verbose
        self._drawn = False

    def progress(self, state: BatchProgress) -> None:
        if not self.bar:
            return
        filled = "#" * int(30 * state.clips_ended / state.clips_total)
        left = state.seconds_left
        left_text = f"{left:6.0f} s left" if left is not None else "       ..."
        sys.stderr.write(f"\r[{filled:<30}] {state.clips_ended}/{state.clips_total} clips  {state.fps:6.1f} fps  "
                         f"{left_text}")
        sys.stderr.flush()
        self._drawn = True

    def result(self, result: ClipResult) -> None:
        if not self.verbose and result.status != "failed":
            return
        self._end_bar()
        if result.status == "failed":
            print(f"failed: {result.clip.name}: {result.error}", file=sys.stderr)
        elif result.status == "skipped":
            print(f"skipped: {result.clip.name}: up to date", file=sys.stderr)
        elif result.status == "done":
            report = result.report
            segments = report.get("segments", 1)
            in_segments = f" in {segments} segments at once" if segments > 1 else ""
            print(f"done: {result.clip.name}: {report['frames_in']} frames, {report['frames_with_face']} with a face, "
                  f"{report['fps']:.1f} fps, {result.wall_s:.1f} s{in_segments}", file=sys.stderr)
        for warning in (result.report or {}).get("warnings", []):
            print(f"warning: {result.clip.name}: {warning}", file=sys.stderr)

    def _end_bar(self) -> None:
        if self._drawn:
            sys.stderr.write("\n")
            self._drawn = False

    def finish(self) -> None:
        self._end_bar()


def _run_batch(args: argparse.Namespace) -> int:
    clips = find_clips(args.inputs, args.output)
    options = BatchOptions(config=arguments.pipeline_config(args), max_frames=args.max_frames,
                           whole_clips=args.whole_clips)
    if args.report is not None:
        check_report_path(args.report, clips, args.inputs, args.output)
    engine = RayCluster(args.ray or None, args.workers) if args.ray is not None else LocalPool(args.workers)
    display = BatchDisplay(sys.stderr.isatty(), args.verbose)
    with engine:
        Path(args.output).mkdir(parents=True, exist_ok=True)
        try:
            report = run_batch(clips, options, engine, display.progress, display.result)
        finally:
            display.finish()
    summary = report.summary()
    if args.report is not None:
        write_json_atomic(args.report, summary)
    totals = summary["totals"]
    print(f"batch: {totals['clips']} clip{'s' if totals['clips'] != 1 else ''}: {totals['done']} done, {totals['skipped']} skipped (up to date), "
          f"{totals['failed']} failed; {totals['frames_in']} frames, {totals['fps']:.1f} fps on {report.workers} "
          f"{report.engine} worker{'s' if report.workers != 1 else ''}, {report.wall_s:.1f} s")
    return EXIT_CLIPS_FAILED if report.failed else 0


def _run_photo(args: argparse.Namespace) -> int:
    if args.json is None and args.mesh is None and args.output is None:
        raise StreamCariError("photo: give -o OUT.png, --json OUT.json and/or --mesh OUT.obj|OUT.glb")
    record = run_photo(args.image, config=arguments.pipeline_config(args), json_path=args.json, output_path=args.output,
                       mesh_path=args.mesh)
    yaw, pitch, roll = record["pose"]["yaw_pitch_roll_deg"]
    print(f"{record['input']}: face fitted, yaw {yaw:.1f}° pitch {pitch:.1f}° roll {roll:.1f}°, "
          f"reprojection {record['reprojection_px']:.2f} px")
    return 0


def _print_fit(record: dict) -> int:
    largest = max(record["expression"].items(), key=lambda item: item[1])
    identity = sum(value * value for value in record["identity"]) ** 0.5
    print(f"{record['input']}: {record['frames_used']} of {record['frames_in']} frames fitted, identity "
          f"{identity:.1f} sd from the mean face, last expression {largest[0]} {largest[1]:.2f}, "
          f"reprojection {record['reprojection_px']:.2f} px")
    return 0


@contextmanager
def _signals_stop_the_run() -> Iterator[threading.Event]:
    """An event that Ctrl-C or SIGTERM sets, ending ``live`` or a camera's job as its input's end would:
    the output is finished and kept. A second Ctrl-C interrupts at once (the output is then discarded)."""
    stop = threading.Event()

    def stop_cleanly(signum, frame) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print("stream-cari: stopping (Ctrl-C again to abandon the output)", file=sys.stderr, flush=True)

    # Python takes signals on the main thread only; called from another, the caller's handling stays.
    signums = (signal.SIGINT, signal.SIGTERM) if threading.current_thread() is threading.main_thread() else ()
    previous = {signum: signal.signal(signum, stop_cleanly) for signum in signums}
    try:
        yield stop
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _run_live(args: argparse.Namespace) -> int:
    camera = args.camera if args.camera is not None or args.input is not None else 0
    webcam = None
    if args.virtual_cam is not None:
        webcam = VirtualCamera(device=args.virtual_cam or None, size=args.vc_size, fps=args.vc_fps or None)
    if args.input is not None and not args.realtime and (webcam is not None or args.preview is not None):
        # Shown to others, a file would play as fast as it is processed: a fast-forward.
        print(f"warning: {args.input}: without --realtime its frames go out as fast as they are processed; "
              f"add --realtime to play it at its own rate", file=sys.stderr)
    with _signals_stop_the_run() as stop:
        report = run_live(args.input, camera, realtime=args.realtime, record_path=args.output,
                          virtual_camera=webcam, preview=args.preview, config=arguments.pipeline_config(args),
                          max_frames=args.max_frames, loop=args.loop, retries=args.retry, stop=stop,
                          announce=lambda line: print(line, file=sys.stderr, flush=True), report_path=args.report,
                          replace_folder=args.replace)
    summary = report.summary()
    latency, recorded = summary["arrival_to_output"], summary["arrival_to_written"]
    latency_text = f", capture to output {latency['median_ms']:.0f} ms median" if latency else ""
    if recorded:
        latency_text += f" (to the recording's encoder {recorded['median_ms']:.0f} ms)"
    print(f"{report.input}: {report.frames_captured} captured, {report.frames_processed} processed, "
          f"{report.frames_dropped} dropped, {report.frame_errors} failed, {summary['fps']:.1f} fps{latency_text}; "
          f"{report.ended_because}")
    return 0


def _run_bench(args: argparse.Namespace) -> int:
    result = run_bench(args.input, frames=args.frames, size=args.size, config=arguments.pipeline_config(args),
                       json_path=args.json)
    interval = result["frame_interval"]
    interval_text = (f" (a frame every {interval['median_ms']:.1f} ms median, {interval['p95_ms']:.1f} ms p95)"
                     if interval else "")
    print(f"{result['input']} at {result['size'][0]}x{result['size'][1]}: {result['frames']} frames, "
          f"{result['fps']:.1f} fps end to end{interval_text}")
    first = result["first_frame"]
    print(f"  first frame decoded in {first['decode_ms']:.1f} ms beside the set-up, "
          f"{first['waited_ms']:.1f} ms of it waited for")
    for name, figures in result["stages"].items():
        print(f"  {name:<11} median {figures['median_ms']:6.2f} ms   p95 {figures['p95_ms']:6.2f} ms")
    for label, key in (("decoding to output", "arrival_to_output"), ("decoding to written", "arrival_to_written")):
        latency = result[key]
        if latency:
            print(f"  {label}: median {latency['median_ms']:.1f} ms ({latency['median_frames']:.2f} frames), "
                  f"p95 {latency['p95_ms']:.1f} ms")
    tps = result["tps"]
    print(f"  TPS over the {tps['vertices']} drawn vertices: cached {tps['cached_ms']:.3f} ms, "
          f"naive re-solve {tps['naive_ms']:.2f} ms "
          f"({tps['naive_over_cached']:.1f}x), largest difference {tps['max_difference_cm']:.1e} cm")
    return 0


def _run(args: argparse.Namespace) -> int:
    if args.command == "fetch-assets":
        folder = assets.download_face_model(args.dest)
        print(f"ICT Face Model saved in {folder}")
        return 0
    if args.command == "where":
        for name in (assets.DETECTOR_NETWORK, assets.FAR_DETECTOR_NETWORK, assets.LANDMARK_NETWORK):
            print(f"{name}: {assets.network_path(name)}")
        print(f"ICT Face Model: {assets.find_face_model_folder()}")
        print(f"cache: {assets.cache_dir()}")
        return 0
    if args.command == "photo":
        return _run_photo(args)
    if args.command == "batch":
        return _run_batch(args)
    if args.command == "bench":
        return _run_bench(args)
    if args.command == "live":
        return _run_live(args)
    if args.input is None and args.camera is None:
        raise StreamCariError("no input given: pass a file or folder, or --camera N")
    progress = Progress(sys.stderr.isatty())
    if args.command == "landmarks" and args.json is None and args.draw is None:
        raise StreamCariError("landmarks: give --json OUT.json and/or --draw OUT.mp4")
    # A camera has no end of its own: Ctrl-C or SIGTERM is its end, and the output is kept. A file's
    # job interrupted is abandoned (its output would be cut short).
    with _signals_stop_the_run() if args.camera is not None else nullcontext() as stop:
        if args.command == "landmarks":
            report = run_landmarks(args.input, args.camera, config=arguments.tracking_config(args),
                                   fit_config=arguments.fit_config(args), json_path=args.json, video_path=args.draw,
                                   max_frames=args.max_frames, progress=progress, stop=stop,
                                   replace_folder=args.replace)
        elif args.command == "fit":
            record = run_fit(args.input, args.camera, json_path=args.json, mesh_path=args.mesh,
                             config=PipelineConfig(tracking=arguments.tracking_config(args),
                                                   fit=arguments.fit_config(args)),
                             max_frames=args.max_frames, progress=progress, stop=stop)
        else:
            report = run_process(args.input, args.camera, output_path=args.output,
                                 config=arguments.pipeline_config(args), max_frames=args.max_frames,
                                 progress=progress, stop=stop, report_path=args.report, replace_folder=args.replace)
    progress.finish()
    return _print_fit(record) if args.command == "fit" else _finish(report)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    # OpenCV's own warnings about a file it cannot read would stand before the one-line error that says so.
    if not args.verbose:
        quiet_opencv_log()
    # SIGTERM (a service manager, `kill`) unwinds as Ctrl-C does: no temporary file is left behind.
    on_main_thread = threading.current_thread() is threading.main_thread()
    previous_sigterm = signal.signal(signal.SIGTERM, _interrupt) if on_main_thread else None
    try:
        code = _run_saying_why_it_failed(args)
        # A reader that left is found here rather than by the interpreter's last flush, which would
        # print a traceback.
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        # Outputs were finished, or abandoned as on any error, before this; what is left to print has
        # nowhere to go, and must not be flushed into the closed pipe again at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_READER_LEFT
    finally:
        if on_main_thread:
            signal.signal(signal.SIGTERM, previous_sigterm)


def _run_saying_why_it_failed(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except StreamCariError as exc:
        print(f"stream-cari: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        for line in str(exc).splitlines()[1:]:
            print(f"  {line}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("stream-cari: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
