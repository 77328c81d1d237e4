"""Does the caricature push the person's own features away from the average face? Judged by dlib.

Brennan's caricature moves a face further from the average face along its own
deviation from it. For sampled frames of each clip or photo, the independent
judge (:mod:`benchmarks.judge`) finds 68 points on the input and on the output
(overlay mode); both are similarity-aligned, over the inner 51 points, onto a
population mean shape — the Procrustes mean of the annotated faces in
``../shared/faces`` — and:

* ``ratio`` = |output − mean| / |input − mean|: above 1 is exaggerated;
* ``cos`` = cosine between (output − input) and (input − mean): above 0 moves
  along the person's own deviation;
* ``identity`` = the judge's face-descriptor distance, output vs input (dlib's
  same-person threshold: 0.6);
* ``judge_floor``: what the judge reads into the input resampled by half a
  pixel, no caricature at all: ratio, cos and identity, and the length of
  that step against the caricature's judged step (``step_share``). Where it
  is large (on some of the group photos' 52–90-pixel faces the ratio alone
  moves by 0.1–0.3), an input's figures say little; ``face_width_px`` is the
  judge's box width;
* ``organ_ratio``: the ratio of each organ's own shape (the sparse model's
  organs: jaw, each brow, nose, each eye, the outer lips), its points aligned
  onto the mean's organ on their own, so that where the organ sits does not
  count — what ``local`` exaggerates; a similarity per organ takes out its
  size and tilt too;
* ``organ_ratio_in_face``: the same with the organ kept in the face's frame
  (the whole face aligned over the inner 51 points, then the organ's centroid
  put on the mean organ's): its shape with its size and tilt against the
  face, where only its position does not count.
* ``folded_triangles``: how many of the face's triangles the caricature mesh
  turns over against the fitted mesh (the surface folded), median and
  largest over every sampled frame with a face, judged or not.

Input and output are each judged in dlib's own detection on them: the face
whose box holds the centre of the face the pipeline tracks. Sampled frames
where the pipeline drew no face, or the judge finds no face or only other
faces in the input or the output, are left out and counted by reason
(``frames_left_out``). Give a picture once: the same picture under two names
counts as two people.

Each is the median over the sampled frames. ``stages`` measures the same
ratio and cos at each step of the change. For the model's steps, the change
the model makes, projected with the frame's fitted pose, is added to the
judge's input points: the figures the picture would give if it moved exactly
as the model did and the judge followed (inner 51 points; the sparse face has
43 of them):

* ``fit``: the fitted model's iBUG-68 landmarks against the judge's input
  points (``error_pct``: mean distance in % of the outer-eye distance) —
  how far the face the exaggeration starts from is the person's;
* ``sparse``: the change from the fitted S_p to the exaggerated S_c (eq. 13–16);
* ``dense``: the change from the fitted mesh to the caricature mesh after TPS,
  at ICT's 68 landmark vertices;
* ``moved``: where the picture itself took what lay under the judge's input
  points, followed by dense optical flow from the input frame to the output
  (OpenCV's DIS) — the rendered frame's own change, read without the judge's
  shape prior: how much of ``dense`` the picture carries;
* ``rendered``: the judge's points on the output against those on the input
  (the headline figures): how much of ``moved`` the judge reads.

With more than one input, ``across`` compares people: the mean pairwise
cosine of their mean steps (output − input) against that of their mean
deviations (input − mean). A caricature that gives everyone the same
deformation has steps far more alike than the deviations.

``frontal`` gives the headline medians over the frames whose fitted yaw and
pitch are each within 10° (``across.frontal``: over the inputs with at least
10 such frames, beside the same inputs' medians over all their frames), with
each input's median fitted yaw and pitch (``yaw_pitch_deg``) and median |yaw|:
a similarity alignment takes out the face's size and its roll in the
picture, not its turn.

``across.deviation_parts`` asks what the judge's deviation from the mean
shape is made of, as the fit reads it, over the inner points the sparse face
has (17–59; ``deviation_parts_with_contour``: 0–59): how the inputs' mean
deviations differ from each other (each less what they all share), split
into the head's pose (the norm's face at the fitted pose), the person (S_p −
S_a: what an identity-only caricature exaggerates), the expression, and what
the fit does not explain; each part's share of it and cosine with it. Only
the person's part is a caricature's to exaggerate.

    python -m benchmarks.caricature_direction CLIP|PHOTO [...] [--strength S] [--style global|local|balanced]
        [--norm population|ict] [--threshold none|symmetric|positive] [--no-landmark-detail]
        [--max-move-cm CM|inf] [--kept-gap SHARE] [--fit-depth-sigma CM] [--samples N] [--frames N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from itertools import combinations
from pathlib import Path

import cv2
import numpy as np

from benchmarks.common import annotated_faces, similarity_aligned, write_json
from benchmarks.judge import Judge, descriptor_distance, largest_box
from stream_cari.arguments import depth_sigma, float_in, int_in
from stream_cari.config import FitConfig
from stream_cari.errors import StreamCariError
from stream_cari.io.sources import open_source
from stream_cari.limits import MAX_FRAMES, MAX_STRENGTH
from stream_cari.model.correspondence import similarity_transform
from stream_cari.model.geometry import part_triangles, turned_over
from stream_cari.model.sparse import ORGANS
from stream_cari.pipeline import Pipeline, PipelineConfig
from stream_cari.warp.caricature import (DETAIL_GAIN, NORMS, STRENGTH_GAIN, STYLES, THRESHOLD_RULES,
                                        CaricatureParams)

#: iBUG-68's inner points (brows, nose, eyes, mouth): the contour is where detectors disagree most.
INNER = np.arange(17, 68)
#: The points the 60-point sparse face has (iBUG 0–59: no inner lip), and its inner ones.
SPARSE_COUNT = 60
SPARSE_INNER = np.arange(17, SPARSE_COUNT)
#: The faces whose deviations from the mean shape ``deviation_parts`` compares: the judge's points on
#: the input, and the fit's faces projected at the frame's pose (the norm's, the person's S_p, and S_p
#: with the frame's expression).
DEVIATION_FACES = ("judge", "norm_posed", "person_posed", "expressive_posed")
#: A frame whose fitted yaw and pitch are each within this (degrees) counts as frontal (``frontal``).
FRONTAL_DEG = 10.0
#: Frontal frames an input needs for its frontal medians to count across inputs: a third of the
#: default samples, so that an input's frontal median is not one or two frames'.
MIN_FRONTAL_FRAMES = 10
#: Inputs' mean deviations that differ by less than this share of their size do not differ.
SAME_DEVIATION_TOLERANCE = 1e-9
#: Frames a source without a frame count is sampled over.
DEFAULT_FRAMES = 300
#: Frames compared per input at most: each costs three judged faces (input, output, the floor's).
MAX_SAMPLES = 10_000
#: Why a sampled frame was not compared (``frames_left_out``).
LEFT_OUT_REASONS = ("pipeline_face_not_found", "input_face_not_found", "judge_saw_another_face",
                    "output_face_not_found", "output_saw_another_face")


class NothingToJudge(RuntimeError):
    """No sampled frame of an input had a face that both the pipeline and the judge found."""


#: Rounds of the Procrustes mean: it settles to rounding within a few.
PROCRUSTES_ROUNDS = 10


def population_mean_shape() -> np.ndarray:
    """The Procrustes mean of the annotated faces' 68 points, shape (68, 2); unit size, centred.

    Raises
    ------
    FileNotFoundError
        When ``../shared/faces`` is absent: the mean is of real people's faces.
    """
    shapes = [face.points for face in annotated_faces()]
    if not shapes:
        raise FileNotFoundError("the population mean shape needs the annotated faces in ../shared/faces")
    mean = _normalised(shapes[0])
    for _ in range(PROCRUSTES_ROUNDS):
        mean = _normalised(np.mean([similarity_aligned(shape, mean) for shape in shapes], axis=0))
    return mean


def _normalised(points: np.ndarray) -> np.ndarray:
    centred = points - points.mean(axis=0)
    return centred / np.linalg.norm(centred)


def direction(before: np.ndarray, after: np.ndarray, mean: np.ndarray) -> dict[str, float | np.ndarray]:
    """Ratio and cos of a change of one face, both shapes aligned onto the mean shape.

    Parameters
    ----------
    before, after : ndarray, shape (n, 2)
        The face's points before and after the change, pixels.
    mean : ndarray, shape (n, 2)
        The mean shape at the same points.

    Returns
    -------
    dict
        ``ratio``, ``cos``, and the aligned ``step`` (after − before) and
        ``deviation`` (before − mean), each (n, 2), in the mean shape's units.
    """
    before_aligned, after_aligned = similarity_aligned(before, mean), similarity_aligned(after, mean)
    deviation, step = before_aligned - mean, after_aligned - before_aligned
    step_norm = float(np.linalg.norm(step))
    return {"ratio": float(np.linalg.norm(after_aligned - mean) / np.linalg.norm(deviation)),
            "cos": float((step * deviation).sum() / (step_norm * np.linalg.norm(deviation))) if step_norm else 0.0,
            "step": step, "deviation": deviation}


def organ_ratios(before: np.ndarray, after: np.ndarray, mean: np.ndarray) -> dict[str, dict[str, float]]:
    """Each organ's ratio |after − mean| / |before − mean| with the organ aligned alone and in the face's frame.

    Parameters
    ----------
    before, after : ndarray, shape (n, 2)
        The face's iBUG points 0 … n − 1 before and after the change, pixels (n = 60 or 68: the
        organs of ``ORGANS`` all lie in the first 60).
    mean : ndarray, shape (n, 2)
        The mean shape at the same points.

    Returns
    -------
    dict
        ``alone``: organ → ratio, each organ similarity-aligned onto the mean's organ on its own;
        ``in_face``: organ → ratio, the face similarity-aligned over the inner points the sparse
        face has (17–59, at every step alike), then each organ's centroid moved onto the mean organ's.
    """
    in_face = [aligned_over_inner(points, mean) for points in (before, after)]
    figures: dict[str, dict[str, float]] = {"alone": {}, "in_face": {}}
    for organ, points in ORGANS.items():
        figures["alone"][organ] = direction(before[points], after[points], mean[points])["ratio"]
        centred = [shape[points] - shape[points].mean(axis=0) for shape in (*in_face, mean)]
        figures["in_face"][organ] = float(np.linalg.norm(centred[1] - centred[2])
                                          / np.linalg.norm(centred[0] - centred[2]))
    return figures


def aligned_over_inner(points: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Every one of ``points`` moved by the similarity that takes their inner ones (17–59, those the
    sparse face has) onto the mean shape's.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        iBUG points 0 … n − 1, pixels, n ≥ 60.
    mean : ndarray, shape (n, 2)
        The mean shape at the same points.

    Returns
    -------
    ndarray, shape (n, 2)
        In the mean shape's units.
    """
    scale, rotation, translation = similarity_transform(points[SPARSE_INNER], mean[SPARSE_INNER])
    return scale * points @ rotation.T + translation


def half_pixel_resample(image: np.ndarray) -> np.ndarray:
    """``image`` sampled bilinearly at (x + ½, y + ½): the picture moved half a pixel up and left and
    softened by a 2 × 2 box blur, no caricature at all.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
        Each pixel the mean of the four from (x, y) to (x + 1, y + 1), the border repeated.
    """
    height, width = image.shape[:2]
    map_x, map_y = np.meshgrid(np.arange(width, dtype=np.float32) + 0.5, np.arange(height, dtype=np.float32) + 0.5)
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def picture_flow(before: np.ndarray, after: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Where the content of ``before`` at ``points`` lies in ``after``, by dense optical flow.

    Parameters
    ----------
    before, after : ndarray, shape (H, W, 3), uint8
        BGR frames of one size: the input and the output.
    points : ndarray, shape (n, 2)
        Pixels of ``before``, x right, y down.

    Returns
    -------
    ndarray, shape (n, 2)
        The same content's pixels in ``after`` (the flow bilinearly sampled at ``points``).
    """
    flow = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(
        cv2.cvtColor(before, cv2.COLOR_BGR2GRAY), cv2.cvtColor(after, cv2.COLOR_BGR2GRAY), None)
    map_x, map_y = points[:, 0].astype(np.float32)[None], points[:, 1].astype(np.float32)[None]
    sampled = cv2.remap(flow, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]
    return points + sampled


def measure(path: Path, config: PipelineConfig, mean: np.ndarray, judge: Judge, samples: int = 30,
            max_frames: int | None = None) -> dict:
    """The figures of one clip or photo (see the module docstring).

    Parameters
    ----------
    path : Path
        A clip or a photo.
    config : PipelineConfig
        The pipeline and the caricature judged.
    mean : ndarray, shape (68, 2)
        The population mean shape (:func:`population_mean_shape`).
    judge : Judge
    samples : int
        About how many frames to compare, spread evenly over the first ``max_frames`` (or the
        clip's header frame count, or ``DEFAULT_FRAMES``).
    max_frames : int, optional

    Returns
    -------
    dict
        The figures the report prints per input, and for the comparisons across inputs the mean
        judged step and deviation (``mean_step``, ``mean_deviation``: each (51, 2), the mean shape's
        units) and the mean deviations of ``DEVIATION_FACES`` (``mean_parts``: each (60, 2)).

    Raises
    ------
    NothingToJudge
        When no sampled frame could be compared.
    """
    per_stage: dict[str, dict[str, list]] = {name: {"ratio": [], "cos": []}
                                            for name in ("sparse", "dense", "moved", "rendered")}
    fit_error, identity, steps, deviations, poses, face_widths, folded = [], [], [], [], [], [], []
    floor: dict[str, list[float]] = {"ratio": [], "cos": [], "identity": [], "step_share": []}
    parts: dict[str, list[np.ndarray]] = {name: [] for name in DEVIATION_FACES}
    organ_figures: dict[str, dict[str, dict[str, list[float]]]] = {
        stage: {alignment: {organ: [] for organ in ORGANS} for alignment in ("alone", "in_face")}
        for stage in ("sparse", "dense", "moved", "rendered")}
    left_out = dict.fromkeys(LEFT_OUT_REASONS, 0)
    sampled = 0
    with Pipeline(config) as pipeline, open_source(path) as source:
        count = source.frames_in_header
        limit = min(count, max_frames) if count and max_frames else (count or max_frames or DEFAULT_FRAMES)
        step_frames = max(1, limit // samples)
        landmark_vertices = pipeline.fit.face_model.landmark_vertex_ids
        face_triangles = part_triangles(pipeline.fit.face_model, "face")
        for frame in source:
            if frame.index >= limit:
                break
            rendered = pipeline.process(frame)
            if frame.index % step_frames:
                continue
            sampled += 1
            if not rendered.has_face:
                left_out["pipeline_face_not_found"] += 1
                continue
            fitted_mesh, caricature_mesh = pipeline.caricature.full_meshes(pipeline.last_fit)
            folded.append(int(turned_over(face_triangles, fitted_mesh, caricature_mesh).sum()))
            # The face judged in each picture is the one whose box holds the tracked face's centre: in
            # a picture of several people the largest face may be another one, and in the output the
            # caricature's box may no longer be the largest.
            centre = pipeline.last_face.box.centre
            input_boxes, output_boxes = judge.boxes(frame.image), judge.boxes(rendered.image)
            input_box, output_box = largest_box(input_boxes, centre), largest_box(output_boxes, centre)
            if input_box is None:
                left_out["judge_saw_another_face" if input_boxes else "input_face_not_found"] += 1
                continue
            if output_box is None:
                left_out["output_saw_another_face" if output_boxes else "output_face_not_found"] += 1
                continue
            # Each picture is judged in its own detection, as dlib's predictor was trained: it keeps
            # its points inside the box it is given, so in the input's box a caricature's longer
            # chin is pulled back in, and in a box grown to hold a caricature made larger the
            # input's points spread out to the box.
            seen, drawn = judge.face(frame.image, input_box), judge.face(rendered.image, output_box)
            fit = pipeline.last_fit
            fitted_68 = fit.pose.project(fit.ibug68)
            fit_error.append(100.0 * float(np.linalg.norm(fitted_68[INNER] - seen.points[INNER], axis=1).mean())
                             / seen.eye_distance)
            # The model's own change, projected, applied to what the judge saw: what the rendered
            # figures would be if the picture moved exactly as the model did and the judge followed.
            sparse_step = fit.pose.project(pipeline.caricature.exaggerated_sparse(fit)) - fit.pose.project(fit.sparse60)
            dense_step = (fit.pose.project(caricature_mesh[landmark_vertices])
                          - fit.pose.project(fitted_mesh[landmark_vertices]))
            sparse = direction(seen.points[SPARSE_INNER], seen.points[SPARSE_INNER] + sparse_step[SPARSE_INNER],
                               mean[SPARSE_INNER])
            dense = direction(seen.points[INNER], seen.points[INNER] + dense_step[INNER], mean[INNER])
            moved_points = picture_flow(frame.image, rendered.image, seen.points)
            moved = direction(seen.points[INNER], moved_points[INNER], mean[INNER])
            judged = direction(seen.points[INNER], drawn.points[INNER], mean[INNER])
            for name, figures in (("sparse", sparse), ("dense", dense), ("moved", moved), ("rendered", judged)):
                per_stage[name]["ratio"].append(figures["ratio"])
                per_stage[name]["cos"].append(figures["cos"])
            sparse_points = seen.points[:SPARSE_COUNT]
            for name, before, after, shape in (
                    ("sparse", sparse_points, sparse_points + sparse_step, mean[:SPARSE_COUNT]),
                    ("dense", seen.points, seen.points + dense_step, mean),
                    ("moved", seen.points, moved_points, mean),
                    ("rendered", seen.points, drawn.points, mean)):
                for alignment, ratios in organ_ratios(before, after, shape).items():
                    for organ, ratio in ratios.items():
                        organ_figures[name][alignment][organ].append(ratio)
            # The judge's own floor: the input resampled by half a pixel is no caricature, and what the
            # judge reads into it is how far its figures on this face can be trusted.
            resampled = half_pixel_resample(frame.image)
            resampled_box = judge.detect(resampled, covering=centre)
            if resampled_box is not None:
                again = judge.face(resampled, resampled_box)
                unchanged = direction(seen.points[INNER], again.points[INNER], mean[INNER])
                floor["ratio"].append(unchanged["ratio"])
                floor["cos"].append(unchanged["cos"])
                floor["identity"].append(descriptor_distance(seen, again))
                judged_step = float(np.linalg.norm(judged["step"]))
                if judged_step:
                    floor["step_share"].append(float(np.linalg.norm(unchanged["step"])) / judged_step)
            face_widths.append(input_box[2] - input_box[0])
            identity.append(descriptor_distance(seen, drawn))
            steps.append(judged["step"])
            deviations.append(judged["deviation"])
            # The judge's deviation beside the fit's reading of it: the norm's face at the frame's pose,
            # then with the person's S_p, then with the frame's expression, each projected and aligned.
            norm_face, person_face = pipeline.caricature.departure(fit)
            # With identity_only S_p is the neutral face, and the frame's expression is added to it;
            # without, S_p already holds it.
            expressive_face = (person_face + fit.sparse60 - pipeline.caricature.neutral_sparse(fit)
                               if config.caricature.identity_only else person_face)
            parts["judge"].append(sparse_deviation(seen.points[:SPARSE_COUNT], mean))
            for name, face in (("norm_posed", norm_face), ("person_posed", person_face),
                               ("expressive_posed", expressive_face)):
                parts[name].append(sparse_deviation(fit.pose.project(face), mean))
            poses.append(fit.pose.euler_degrees()[:2])
    if not identity:
        raise NothingToJudge(f"{path}: no sampled frame had a face both the pipeline and the judge found "
                             f"({left_out})")
    stages = {name: {key: float(np.median(values)) for key, values in figures.items()}
              for name, figures in per_stage.items()}
    stages["fit"] = {"error_pct": float(np.median(fit_error))}
    organ_medians = {stage: {alignment: {organ: float(np.median(values)) for organ, values in ratios.items()}
                             for alignment, ratios in alignments.items()}
                     for stage, alignments in organ_figures.items()}
    for stage, alignments in organ_medians.items():
        stages[stage]["organ_ratio"], stages[stage]["organ_ratio_in_face"] = alignments["alone"], alignments["in_face"]
    caricature = config.caricature
    return {"input": str(path), "strength": caricature.strength, "local_weight": caricature.local_weight,
            "norm": caricature.norm, "frames_sampled": sampled,
            "frames_compared": len(identity), "frames_left_out": left_out,
            "ratio": stages["rendered"]["ratio"], "cos": stages["rendered"]["cos"],
            "identity": float(np.median(identity)), "stages": stages,
            "organ_ratio": organ_medians["rendered"]["alone"],
            "organ_ratio_in_face": organ_medians["rendered"]["in_face"],
            "yaw_pitch_deg": np.median(poses, axis=0).tolist(),
            "abs_yaw_deg": float(np.median(np.abs(np.asarray(poses)[:, 0]))),
            "face_width_px": float(np.median(face_widths)),
            "folded_triangles": {"median": float(np.median(folded)), "max": int(max(folded))},
            "frontal": frontal_figures(poses, per_stage["rendered"], identity),
            "judge_floor": {"frames": len(floor["ratio"]),
                            **{key: float(np.median(values)) if values else None for key, values in floor.items()}},
            "mean_step": np.mean(steps, axis=0), "mean_deviation": np.mean(deviations, axis=0),
            "mean_parts": {name: np.mean(values, axis=0) for name, values in parts.items()}}


def frontal_figures(poses: list[tuple[float, float]], judged: dict[str, list[float]],
                    identity: list[float]) -> dict[str, float | int | None]:
    """The headline medians over the frames whose fitted yaw and pitch are each within ``FRONTAL_DEG``.

    Parameters
    ----------
    poses : list of (yaw, pitch)
        Each compared frame's fitted head pose, degrees (:meth:`Pose.euler_degrees`).
    judged : dict
        ``ratio`` and ``cos``: each compared frame's judged figures, in the order of ``poses``.
    identity : list of float
        Each compared frame's descriptor distance, in the same order.

    Returns
    -------
    dict
        ``frames``: how many are frontal; ``ratio``, ``cos``, ``identity``: their medians (None
        without any).
    """
    frontal = [index for index, (yaw, pitch) in enumerate(poses) if max(abs(yaw), abs(pitch)) <= FRONTAL_DEG]
    if not frontal:
        return {"frames": 0, "ratio": None, "cos": None, "identity": None}
    return {"frames": len(frontal), "ratio": float(np.median(np.take(judged["ratio"], frontal))),
            "cos": float(np.median(np.take(judged["cos"], frontal))),
            "identity": float(np.median(np.take(identity, frontal)))}


def sparse_deviation(points: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """iBUG points 0–59 aligned onto the mean shape (:func:`aligned_over_inner`), less the mean.

    Parameters
    ----------
    points : ndarray, shape (60, 2)
        Pixels.
    mean : ndarray, shape (68, 2)
        The mean shape.

    Returns
    -------
    ndarray, shape (60, 2)
        The deviation, in the mean shape's units.
    """
    return aligned_over_inner(points, mean[:SPARSE_COUNT]) - mean[:SPARSE_COUNT]


def deviation_parts(inputs: list[dict], points: np.ndarray = SPARSE_INNER) -> dict[str, dict[str, float]] | None:
    """How much of the judge's deviation, across people, each part of the fit's reading of it explains.

    Each input's mean deviations (``mean_parts``) at ``points``, less their mean over the inputs
    (what every input shares is left out): how the inputs' mean deviations differ from each other,
    not a frame's deviation. For the judge's deviation D and each part X: ``share`` = ⟨X, D⟩ / |D|²
    (the shares of the four parts add up to 1) and ``cos``.

    Parameters
    ----------
    inputs : list of dict
        :func:`measure`'s results; ``mean_parts`` holds each of ``DEVIATION_FACES``, (60, 2) float64,
        the mean shape's units.
    points : ndarray of int
        The iBUG points compared: by default the inner ones the sparse face has (17–59), those the
        headline cos is over less the inner lips.

    Returns
    -------
    dict or None
        Under ``pose`` (the norm's face at each frame's fitted pose: rotation, scale and shift),
        ``person`` (S_p − S_a as the caricature takes them: the neutral face with the landmark
        detail at its gain, against the norm's), ``expression`` (the frame's expression) and
        ``unexplained`` (D less the three): ``share`` and ``cos``. None when the inputs'
        deviations do not differ.
    """
    mean_parts = {name: np.array([r["mean_parts"][name] for r in inputs])[:, points] for name in DEVIATION_FACES}
    centred = {name: values - values.mean(axis=0) for name, values in mean_parts.items()}
    judge = centred["judge"]
    judge_norm = float(np.linalg.norm(judge))
    # Inputs that are one picture leave rounding, not a difference, once their mean is taken off.
    if judge_norm <= SAME_DEVIATION_TOLERANCE * float(np.linalg.norm(mean_parts["judge"])):
        return None
    pieces = {"pose": centred["norm_posed"], "person": centred["person_posed"] - centred["norm_posed"],
              "expression": centred["expressive_posed"] - centred["person_posed"]}
    pieces["unexplained"] = judge - centred["expressive_posed"]
    figures = {}
    for name, piece in pieces.items():
        piece_norm = float(np.linalg.norm(piece))
        figures[name] = {"share": float((piece * judge).sum()) / judge_norm ** 2,
                         "cos": float((piece * judge).sum()) / (piece_norm * judge_norm) if piece_norm else 0.0}
    return figures


def mean_pairwise_cosine(vectors: list[np.ndarray]) -> float | None:
    """The mean cosine over every pair of the (flattened) vectors; None when one of them is zero."""
    norms = [np.linalg.norm(v) for v in vectors]
    if min(norms) == 0.0:
        return None
    flat = [v.ravel() / n for v, n in zip(vectors, norms)]
    return float(np.mean([a @ b for a, b in combinations(flat, 2)]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("inputs", nargs="+", type=Path, help="clips or photos")
    parser.add_argument("--strength", type=float_in(0.0, MAX_STRENGTH), default=CaricatureParams().strength)
    parser.add_argument("--style", choices=tuple(STYLES), default="balanced")
    parser.add_argument("--norm", choices=NORMS, default=CaricatureParams().norm)
    parser.add_argument("--threshold", choices=THRESHOLD_RULES, default=CaricatureParams().threshold)
    parser.add_argument("--fit-depth-sigma", type=depth_sigma, default=FitConfig().depth_sigma_cm, metavar="CM",
                        help="the fit takes the network's depth at this expected error (default 0: not at all)")
    parser.add_argument("--no-landmark-detail", action="store_true",
                        help="exaggerate the fitted identity alone, as before the landmark detail")
    parser.add_argument("--max-move-cm", type=float_in(0.0, math.inf, above_smallest=True),
                        default=CaricatureParams().max_move_cm, metavar="CM",
                        help="how far a point may move at most (inf: every move in full)")
    parser.add_argument("--kept-gap", type=float_in(0.0, 1.0), default=CaricatureParams().kept_gap, metavar="SHARE",
                        help="the share of the gap between neighbouring points kept at least (0: no hold, they may "
                             "meet and pass)")
    parser.add_argument("--samples", type=int_in(1, MAX_SAMPLES), default=30,
                        help="frames compared per clip, spread over it")
    parser.add_argument("--frames", type=int_in(1, MAX_FRAMES), help="use only the first N frames of each clip")
    args = parser.parse_args(argv)
    config = PipelineConfig(fit=FitConfig(depth_sigma_cm=args.fit_depth_sigma),
                            caricature=CaricatureParams.from_style(args.style, strength=args.strength,
                                                                   norm=args.norm, threshold=args.threshold,
                                                                   landmark_detail=not args.no_landmark_detail,
                                                                   max_move_cm=args.max_move_cm,
                                                                   kept_gap=args.kept_gap))
    judge, mean = Judge(), population_mean_shape()
    results, left_out = [], {}
    for path in args.inputs:
        try:
            results.append(measure(path, config, mean, judge, args.samples, args.frames))
        except (StreamCariError, NothingToJudge) as exc:
            print(f"{path.name}: left out: {exc}", file=sys.stderr)
            left_out[str(path)] = str(exc)
    report = {"judge": f"dlib {judge.version}", "style": args.style, "strength": args.strength, "norm": args.norm,
              "threshold": args.threshold, "fit_depth_sigma_cm": args.fit_depth_sigma,
              "strength_gain": STRENGTH_GAIN, "detail_gain": DETAIL_GAIN,
              "max_move_cm": args.max_move_cm if math.isfinite(args.max_move_cm) else None,
              "kept_gap": args.kept_gap,
              "landmark_detail": not args.no_landmark_detail,
              "inputs": [{k: v for k, v in r.items() if not k.startswith("mean_")} for r in results],
              "left_out": left_out}
    if len(results) > 1:
        report["across"] = {
            "step_pairwise_cos": mean_pairwise_cosine([r["mean_step"] for r in results]),
            "deviation_pairwise_cos": mean_pairwise_cosine([r["mean_deviation"] for r in results]),
            "median_ratio": float(np.median([r["ratio"] for r in results])),
            "median_cos": float(np.median([r["cos"] for r in results])),
            "median_identity": float(np.median([r["identity"] for r in results])),
            "folded_triangles": {"median": float(np.median([r["folded_triangles"]["median"] for r in results])),
                                 "max": max(r["folded_triangles"]["max"] for r in results)},
            **{f"median_{key}": {organ: float(np.median([r[key][organ] for r in results])) for organ in ORGANS}
               for key in ("organ_ratio", "organ_ratio_in_face")},
            "deviation_parts": deviation_parts(results),
            "deviation_parts_with_contour": deviation_parts(results, np.arange(SPARSE_COUNT))}
        # The frontal medians beside the same inputs' medians over all their frames: what leaving
        # out turned frames changes, apart from which inputs have enough frontal ones.
        frontal = [r for r in results if r["frontal"]["frames"] >= MIN_FRONTAL_FRAMES]
        report["across"]["frontal"] = {
            "inputs": len(frontal),
            **{f"median_{key}": float(np.median([r["frontal"][key] for r in frontal])) if frontal else None
               for key in ("ratio", "cos", "identity")},
            **{f"all_frames_median_{key}": float(np.median([r[key] for r in frontal])) if frontal else None
               for key in ("ratio", "cos", "identity")}}
    name = args.inputs[0].stem if len(args.inputs) == 1 else f"{len(args.inputs)}_inputs"
    defaults = CaricatureParams()
    # Each option away from its default names itself in the file name, so that runs do not overwrite each other.
    options = "_no_detail" if args.no_landmark_detail else ""
    options += "" if args.threshold == defaults.threshold else f"_{args.threshold}"
    options += f"_depth{args.fit_depth_sigma:g}" if args.fit_depth_sigma else ""
    options += "" if args.max_move_cm == defaults.max_move_cm else f"_hold{args.max_move_cm:g}"
    options += "" if args.kept_gap == defaults.kept_gap else f"_gap{args.kept_gap:g}"
    write_json(f"caricature_direction_{name}_{args.style}_s{args.strength:g}_{args.norm}{options}.json", report)
    print(json.dumps(report, indent=1))
    return 0 if results else 1


if __name__ == "__main__":
    raise SystemExit(main())
