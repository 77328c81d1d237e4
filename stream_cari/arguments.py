"""The command line's argument types and what the parsed arguments configure.

Each type refuses a bad value with an :class:`argparse.ArgumentTypeError`
that says what it expected; :func:`pipeline_config` turns the parsed
arguments into the :class:`~stream_cari.pipeline.PipelineConfig` a job runs with.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from stream_cari.config import DetectorConfig, FitConfig, RenderConfig, SmoothingConfig, TrackingConfig
from stream_cari.errors import InputError
from stream_cari.io.preview import parse_address
from stream_cari.limits import (MAX_DEPTH_SIGMA_CM, MAX_FRAME_SIDE, MAX_FRAMES, MAX_ORGAN_WEIGHT, MAX_STRENGTH,
                                MIN_DEPTH_SIGMA_CM, MIN_SCALED_SIDE)
from stream_cari.model.sparse import ORGANS
from stream_cari.pipeline import PipelineConfig
from stream_cari.warp.caricature import CaricatureParams


def int_in(smallest: int, largest: int) -> Callable[[str], int]:
    """An argparse type: a whole number in [``smallest``, ``largest``], refused with a message saying so."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number in {smallest}-{largest}, got {text!r}") from None
        if not smallest <= value <= largest:
            raise argparse.ArgumentTypeError(f"must be in {smallest}-{largest}, got {text}")
        return value

    return parse


#: Frame counts: none at all would end a job with "no frame could be decoded", about a good input.
frame_count = int_in(1, MAX_FRAMES)


def float_in(smallest: float, largest: float, above_smallest: bool = False) -> Callable[[str], float]:
    """An argparse type: a number in [``smallest``, ``largest``] (``(smallest, largest]`` with
    ``above_smallest``), refused with a message saying so."""
    interval = f"{'(' if above_smallest else '['}{smallest:g}, {largest:g}]"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number in {interval}, got {text!r}") from None
        if not smallest <= value <= largest or (above_smallest and value == smallest):
            raise argparse.ArgumentTypeError(f"must be a number in {interval}, got {text}")
        return value

    return parse


def depth_sigma(text: str) -> float:
    """An argparse type: the face-mesh depth's expected error, cm: 0 (the depth left out) or in
    [``MIN_DEPTH_SIGMA_CM``, ``MAX_DEPTH_SIGMA_CM``]."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if value != 0.0 and not MIN_DEPTH_SIGMA_CM <= value <= MAX_DEPTH_SIGMA_CM:
        raise argparse.ArgumentTypeError(f"must be 0 (no depth) or a number in [{MIN_DEPTH_SIGMA_CM:g}, "
                                         f"{MAX_DEPTH_SIGMA_CM:g}], got {text}")
    return value


strength = float_in(0.0, MAX_STRENGTH)
unit_float = float_in(0.0, 1.0)


def frame_size(text: str) -> tuple[int, int]:
    width, _, height = text.lower().partition("x")
    try:
        size = int(width), int(height)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    if not MIN_SCALED_SIDE <= min(size) <= max(size) <= MAX_FRAME_SIDE:
        raise argparse.ArgumentTypeError(f"each side must be {MIN_SCALED_SIDE}-{MAX_FRAME_SIDE} pixels, got {text}")
    return size


def output_path(text: str) -> Path:
    """An argparse type for an output's name: refused when empty (``Path("")`` would be the current
    folder), or when it ends in a slash but has a file's suffix (``new.mp4/`` would write a file)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an output needs a name, got an empty one")
    if text.endswith(("/", os.sep)) and Path(text).suffix:
        raise argparse.ArgumentTypeError(f"{text!r} ends in a slash, as a folder does, but has a file's suffix; "
                                         f"name the file without the slash, or a folder of frames without a suffix")
    return Path(text)


def preview_address(text: str) -> tuple[str, int]:
    try:
        return parse_address(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def organ_weight(text: str) -> tuple[str, float]:
    name, _, weight = text.partition("=")
    if name not in ORGANS or not weight:
        raise argparse.ArgumentTypeError(f"expected ORGAN=WEIGHT with ORGAN one of {', '.join(ORGANS)}, got {text!r}")
    return name, float_in(0.0, MAX_ORGAN_WEIGHT)(weight)


def background(text: str) -> tuple[tuple[int, int, int], str | None]:
    """``#RRGGBB`` → a colour (as B, G, R); anything else is an image path."""
    if text.startswith("#") and len(text) == 7:
        try:
            red, green, blue = (int(text[i:i + 2], 16) for i in (1, 3, 5))
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a #RRGGBB colour: {text!r}") from None
        return (blue, green, red), None
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"background must be #RRGGBB or an image file; {text} does not exist")
    return RenderConfig().background_bgr, text


def tracking_config(args: argparse.Namespace) -> TrackingConfig:
    return TrackingConfig(detector=DetectorConfig(kind=args.detector, face_index=args.face),
                          smoothing=SmoothingConfig(enabled=not getattr(args, "no_smooth", False)))


def fit_config(args: argparse.Namespace) -> FitConfig:
    return FitConfig(landmarks=args.fit_landmarks, identity_method=args.identity_method,
                     depth_sigma_cm=args.fit_depth_sigma, dense_source=args.dense_source)


def pipeline_config(args: argparse.Namespace) -> PipelineConfig:
    organ_weights = CaricatureParams().organ_weights | dict(args.organ)
    caricature = CaricatureParams.from_style(args.style, strength=args.strength, threshold=args.threshold,
                                             organ_weights=organ_weights,
                                             identity_only=not args.exaggerate_expression, norm=args.norm,
                                             landmark_detail=not args.no_landmark_detail)
    if args.local_weight is not None:
        caricature = replace(caricature, local_weight=args.local_weight)
    colour, image = args.background if args.background else (RenderConfig().background_bgr, None)
    render = RenderConfig(mode=args.mode, style="cartoon" if args.cartoon else "textured", background_bgr=colour,
                          background_image=image, camera=args.avatar_camera, turntable_deg=args.turntable)
    return PipelineConfig(tracking=tracking_config(args), fit=fit_config(args), caricature=caricature,
                          render=render)
