"""Command-line interface: ``stream-cari COMMAND …`` (also ``python -m stream_cari``).

The only module that prints to the terminal or exits the process. Errors that
stream-cari raises on purpose become one line on stderr and exit status 2;
an interrupted run exits 130.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from stream_cari import __version__, assets
from stream_cari.config import (DENSE_SOURCES, DETECTOR_KINDS, IDENTITY_METHODS, DetectorConfig, FitConfig,
                                SmoothingConfig, TrackingConfig)
from stream_cari.errors import StreamCariError
from stream_cari.pipeline import run_landmarks, run_photo

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _add_input_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", nargs="?", help="video file, image, or folder of images")
    parser.add_argument("--camera", type=_non_negative_int, metavar="N", help="read camera N instead of a file")
    parser.add_argument("--detector", choices=DETECTOR_KINDS, default="blazeface",
                        help="face detector (default: blazeface, with haar as fallback)")
    parser.add_argument("--face", type=_non_negative_int, metavar="N",
                        help="with several faces, track the N-th from the left (default: the largest)")
    parser.add_argument("--no-smooth", action="store_true", help="turn the One Euro landmark filter off")
    parser.add_argument("--max-frames", type=_non_negative_int, metavar="N", help="stop after N frames")


def _add_fit_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--identity-method", choices=IDENTITY_METHODS, default="map",
                        help="map: MAP under the identity prior (default); paper: the paper's eq. 6")
    parser.add_argument("--dense-source", choices=DENSE_SOURCES, default="model",
                        help="dense mesh: the ICT reconstruction (model, default) or the GFM warped by TPS")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stream-cari", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"stream-cari {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    commands = parser.add_subparsers(dest="command", required=True)

    landmarks = commands.add_parser("landmarks", help="track face landmarks; write JSON and/or a drawn video")
    _add_input_arguments(landmarks)
    landmarks.add_argument("--json", type=Path, metavar="OUT.json", help="per-frame landmarks")
    landmarks.add_argument("--draw", type=Path, metavar="OUT.mp4", help="the input with landmarks drawn")
    _add_fit_arguments(landmarks)

    process = commands.add_parser("process", help="process a video or image into an output video or image")
    _add_input_arguments(process)
    process.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.mp4",
                         help="output video (.mp4/.mkv/.mov), image, or folder for PNG frames")
    process.add_argument("--report", type=Path, metavar="REPORT.json", help="counts and per-stage timings")

    photo = commands.add_parser("photo", help="fit the 3D face model to one photo; write the fit and the mesh")
    photo.add_argument("image", type=Path, help="an image file")
    photo.add_argument("--json", type=Path, metavar="OUT.json", help="pose, identity, expression, 3D landmarks")
    photo.add_argument("--mesh", type=Path, metavar="OUT.obj|OUT.glb", help="the dense fitted face with UVs")
    photo.add_argument("--detector", choices=DETECTOR_KINDS, default="blazeface", help="face detector")
    photo.add_argument("--face", type=_non_negative_int, metavar="N",
                       help="with several faces, fit the N-th from the left (default: the largest)")
    _add_fit_arguments(photo)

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


def _tracking_config(args: argparse.Namespace) -> TrackingConfig:
    return TrackingConfig(detector=DetectorConfig(kind=args.detector, face_index=args.face),
                          smoothing=SmoothingConfig(enabled=not args.no_smooth))


def _fit_config(args: argparse.Namespace) -> FitConfig:
    return FitConfig(identity_method=args.identity_method, dense_source=args.dense_source)


def _run_photo(args: argparse.Namespace) -> int:
    if args.json is None and args.mesh is None:
        raise StreamCariError("photo: give --json OUT.json and/or --mesh OUT.obj|OUT.glb")
    tracking = TrackingConfig(detector=DetectorConfig(kind=args.detector, face_index=args.face))
    record = run_photo(args.image, config=tracking, fit_config=_fit_config(args), json_path=args.json,
                       mesh_path=args.mesh)
    yaw, pitch, roll = record["pose"]["yaw_pitch_roll_deg"]
    print(f"{record['input']}: face fitted, yaw {yaw:.1f}° pitch {pitch:.1f}° roll {roll:.1f}°, "
          f"reprojection {record['reprojection_px']:.2f} px")
    return 0


def _run(args: argparse.Namespace) -> int:
    if args.command == "fetch-assets":
        folder = assets.download_face_model(args.dest)
        print(f"ICT Face Model saved in {folder}")
        return 0
    if args.command == "where":
        for name in (assets.DETECTOR_NETWORK, assets.LANDMARK_NETWORK):
            print(f"{name}: {assets.network_path(name)}")
        print(f"ICT Face Model: {assets.find_face_model_folder()}")
        print(f"cache: {assets.cache_dir()}")
        return 0
    if args.command == "photo":
        return _run_photo(args)
    if args.input is None and args.camera is None:
        raise StreamCariError("no input given: pass a file or folder, or --camera N")
    progress = Progress(sys.stderr.isatty())
    if args.command == "landmarks":
        if args.json is None and args.draw is None:
            raise StreamCariError("landmarks: give --json OUT.json and/or --draw OUT.mp4")
        report = run_landmarks(args.input, args.camera, config=_tracking_config(args), fit_config=_fit_config(args),
                               json_path=args.json, video_path=args.draw, max_frames=args.max_frames,
                               progress=progress)
    else:
        report = run_landmarks(args.input, args.camera, config=_tracking_config(args),
                               video_path=args.output, max_frames=args.max_frames, progress=progress)
    progress.finish()
    summary = report.summary()
    if getattr(args, "report", None) is not None:
        args.report.write_text(json.dumps(summary, indent=1))
    for warning in report.warnings:
        print(f"warning: {report.input}: {warning}", file=sys.stderr)
    print(f"{report.input}: {report.frames_in} frames in, {report.frames_out} out, "
          f"{report.frames_with_face} with a face, {summary['fps']:.1f} fps")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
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
