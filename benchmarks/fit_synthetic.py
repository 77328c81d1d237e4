"""The SMM fit on synthetic ground truth, and the cached TPS against a naive re-solve.

(a) Random ICT faces — identity ~ N(0, 1) on all 100 modes, three random
    blendshapes at weights U(0, 0.7), yaw U(±40°), pitch U(±20°), roll U(±10°),
    20 px/cm (a face about 300 px wide) — projected as each layout's
    landmarks (the face-mesh network's 468 surface points; the paper's 60
    with the silhouette contour), plus 0, 1 or 2 px Gaussian landmark noise,
    then fitted. Errors
    after a similarity alignment of the dense face region (the camera's scale
    and the model's size are not separable from one view):
    dense face-region vertex error (mm) of the ICT reconstruction ("model")
    and of the GFM warped onto the fitted sparse face ("tps"), sparse-60
    error (mm), rotation error (degrees), for the MAP fit (468 points and
    60) and the paper's eq. 6 (60).
(b) TPS: per-frame dense warp cached (one product) against a naive re-solve
    (build and solve the system, build the evaluation matrix) and against
    scipy's RBFInterpolator (linear kernel, degree 1: the same spline), as
    ratios measured in one run, and their largest difference.
(c) Per-stage milliseconds of the fit.

    python -m benchmarks.fit_synthetic [--cases N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.interpolate import RBFInterpolator
from threadpoolctl import threadpool_limits

from benchmarks.common import aligned_error_mm, write_json
from stream_cari.assets import load_drawn_mesh, load_face_model
from stream_cari.config import FitConfig, RenderConfig
from stream_cari.fitting.camera import estimate_pose
from stream_cari.fitting.design import FitRound
from stream_cari.types import Pose, rotation_from_euler
from stream_cari.fitting.morphable import MorphableFitter
from stream_cari.bench import tps_speed as tps_speed_against_naive
from stream_cari.model.atlas import build_atlas
from stream_cari.model.geometry import overlay_region
from stream_cari.model.sparse import SparseModel, face_region_vertices, sparse_vertex_ids
from stream_cari.warp.dense import DenseFaceBuilder

SCALE_PX_PER_CM = 20.0
IMAGE_CENTRE = np.array([320.0, 240.0])
NOISE_PX = (0.0, 1.0, 2.0)


def rotation_error_deg(estimate: np.ndarray, truth: np.ndarray) -> float:
    cosine = (np.trace(estimate.T @ truth) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def random_case(rng: np.random.Generator, model: SparseModel):
    identity = rng.standard_normal(model.identity_count)
    expression = np.zeros(model.expression_count)
    expression[rng.choice(model.expression_count, 3, replace=False)] = rng.uniform(0.0, 0.7, 3)
    rotation = rotation_from_euler(rng.uniform(-40, 40), rng.uniform(-20, 20), rng.uniform(-10, 10))
    return identity, expression, Pose(rotation, IMAGE_CENTRE + rng.uniform(-40, 40, 2), SCALE_PX_PER_CM)


def time_ms(function, repeats: int) -> float:
    function()
    start = time.perf_counter()
    for _ in range(repeats):
        function()
    return (time.perf_counter() - start) / repeats * 1e3


def fit_accuracy(face_model, sparse_model, builder, region, cases: int) -> dict:
    """Each method fitted to its own layout's landmarks of the same faces, with noise of the same seed:
    ``map`` the default (the face-mesh network's 468 points), ``map_sparse60`` and ``paper`` the 60."""
    fitters = {"map": MorphableFitter(sparse_model),
               "map_sparse60": MorphableFitter(sparse_model, FitConfig(landmarks="sparse60")),
               "paper": MorphableFitter(sparse_model, FitConfig(landmarks="sparse60", identity_method="paper"))}
    results = {}
    for noise in NOISE_PX:
        rng = np.random.default_rng(7)
        rows = {method: {"model_mm": [], "tps_mm": [], "sparse_mm": [], "rotation_deg": [], "reprojection_px": []}
                for method in fitters}
        for case in range(cases):
            identity, expression, pose = random_case(rng, sparse_model)
            truth = builder.from_model(identity, expression)[region]
            truth_sparse = fitters["map"].shape(identity, expression, sparse_model.sparse_rows)
            for method, fitter in fitters.items():
                landmarks = fitter.project_landmarks(pose, identity, expression)
                landmarks = landmarks + np.random.default_rng(case).normal(0.0, noise, landmarks.shape)
                fit = fitter.fit(landmarks, accumulate=False)
                row = rows[method]
                row["model_mm"].append(aligned_error_mm(builder.from_model(fit.identity, fit.expression)[region], truth))
                row["tps_mm"].append(aligned_error_mm(builder.from_sparse(fit.sparse60)[region], truth))
                row["sparse_mm"].append(aligned_error_mm(fit.sparse60, truth_sparse))
                row["rotation_deg"].append(rotation_error_deg(fit.pose.rotation, pose.rotation))
                row["reprojection_px"].append(fit.reprojection_px)
        results[f"noise_{noise:g}px"] = {
            method: {key: float(np.mean(values)) for key, values in row.items()} for method, row in rows.items()}
    return results


def sigma_sweep(sparse_model, builder, region, cases: int) -> dict:
    """The MAP fit's dense error at 1 px for a few face-mesh point σ (the default is a compromise: real
    points err together, which independent synthetic noise does not show)."""
    sweep = {}
    for sigma in (0.2, 0.3, 0.4, 0.6):
        fitter = MorphableFitter(sparse_model, FitConfig(mesh_sigma_cm=sigma))
        rng = np.random.default_rng(7)
        errors = []
        for _ in range(cases):
            identity, expression, pose = random_case(rng, sparse_model)
            landmarks = fitter.project_landmarks(pose, identity, expression)
            landmarks = landmarks + rng.normal(0.0, 1.0, landmarks.shape)
            fit = fitter.fit(landmarks, accumulate=False)
            errors.append(aligned_error_mm(builder.from_model(fit.identity, fit.expression)[region],
                                           builder.from_model(identity, expression)[region]))
        sweep[f"{sigma:g}"] = float(np.mean(errors))
    return sweep


def tps_speed(face_model, builder) -> dict:
    """The library's cached-vs-naive timing (``bench.tps_speed``) plus scipy's RBF of the same spline."""
    cached = builder.tps
    result = tps_speed_against_naive(cached, repeats=200)
    targets = cached.anchors + np.random.default_rng(3).normal(0.0, 0.3, cached.anchors.shape)

    def scipy_rbf():
        return RBFInterpolator(cached.anchors, targets, kernel="linear", degree=1)(cached.points)

    rbf_ms = time_ms(scipy_rbf, 10)
    warped = cached.warp_points(targets)
    return result | {"vertices": int(cached.points.shape[0]), "scipy_rbf_ms": rbf_ms,
                     "scipy_rbf_over_cached": rbf_ms / result["cached_ms"],
                     "max_difference_scipy_cm": float(np.abs(warped - scipy_rbf()).max()),
                     "max_anchor_error_cm": float(np.abs(warped[builder.sparse_ids] - targets).max())}


def frame_rows(face_model) -> np.ndarray:
    """The vertices a video frame builds and warps: the drawn (decimated) mesh's and the sparse ones."""
    _, overlay = overlay_region(face_model, RenderConfig().feather_cm)
    drawn = load_drawn_mesh(face_model, build_atlas(face_model), overlay)
    return np.union1d(drawn.vertex_ids, sparse_vertex_ids(face_model))


def stage_times(sparse_model, builder) -> dict:
    rng = np.random.default_rng(11)
    identity, expression, pose = random_case(rng, sparse_model)
    fitter = MorphableFitter(sparse_model)
    landmarks = fitter.project_landmarks(pose, identity, expression)
    landmarks = landmarks + rng.normal(0.0, 1.0, landmarks.shape)
    fit = fitter.fit(landmarks, accumulate=False)
    shape = fitter.shape(fit.identity, fit.expression)
    rows = fitter.landmark_rows(fit.pose, shape)
    used = landmarks[fitter.used_points]
    weights = np.ones(rows.size)

    def video_frame():
        # Consecutive frames of one person: identity evidence accumulates, β seeds the QP.
        return fitter.fit(landmarks + rng.normal(0.0, 0.3, landmarks.shape))

    timings = {
        "photo_fit_ms": time_ms(lambda: MorphableFitter(sparse_model).fit(landmarks, accumulate=False), 30),
        "video_fit_ms": time_ms(video_frame, 100),
        "pose_ms": time_ms(lambda: estimate_pose(used, shape[rows], weights), 300),
        "landmark_rows_ms": time_ms(lambda: fitter.landmark_rows(fit.pose, shape), 300),
        "gauss_newton_step_ms": time_ms(lambda: fitter.method.step(FitRound(used, weights, fit.pose, rows, shape[rows],
                                                                            fit.identity, fit.expression)), 100),
        # A new identity each call (as while it settles) and the same one (the cached neutral + B α).
        "dense_model_ms": time_ms(lambda: builder.from_model(fit.identity + rng.normal(0, 0.1, fit.identity.shape),
                                                            fit.expression), 50),
        "dense_model_cached_identity_ms": time_ms(lambda: builder.from_model(fit.identity, fit.expression), 50),
        "dense_tps_ms": time_ms(lambda: builder.from_sparse(fit.sparse60), 100),
        "iterations": FitConfig().iterations, "video_iterations": FitConfig().video_iterations,
    }
    for iterations in (1, 2, 3, 4):
        quick = MorphableFitter(sparse_model, FitConfig(video_iterations=iterations))
        timings[f"video_fit_{iterations}_iterations_ms"] = time_ms(
            lambda: quick.fit(landmarks + rng.normal(0.0, 0.3, landmarks.shape)), 100)
    return timings


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=60, help="synthetic faces per noise level")
    args = parser.parse_args()
    face_model = load_face_model()
    sparse_model = SparseModel.from_face_model(face_model)
    builder = DenseFaceBuilder(face_model)
    region = face_region_vertices(face_model)
    # As the pipeline runs: BLAS on one thread (see pyproject.toml).
    with threadpool_limits(limits=1, user_api="blas"):
        report = {"cases": args.cases, "scale_px_per_cm": SCALE_PX_PER_CM, "region_vertices": int(region.size),
                  "accuracy": fit_accuracy(face_model, sparse_model, builder, region, args.cases),
                  "map_sigma_sweep_1px_model_mm": sigma_sweep(sparse_model, builder, region, args.cases),
                  "tps": tps_speed(face_model, builder),
                  "frame_tps": tps_speed(face_model, DenseFaceBuilder(face_model, rows=frame_rows(face_model))),
                  "stages": stage_times(sparse_model, builder)}
        report["stages"]["video_fit_plus_frame_tps_ms"] = (report["stages"]["video_fit_ms"]
                                                           + report["frame_tps"]["cached_ms"])
    print(f"(a) synthetic fit, {args.cases} faces per noise level, errors after similarity alignment")
    print(f"{'noise':>6} {'method':>12} {'model mm':>9} {'tps mm':>7} {'sparse mm':>9} {'rot deg':>8} {'reproj px':>9}")
    for noise, methods in report["accuracy"].items():
        for method, row in methods.items():
            print(f"{noise:>6} {method:>12} {row['model_mm']:9.2f} {row['tps_mm']:7.2f} {row['sparse_mm']:9.2f} "
                  f"{row['rotation_deg']:8.2f} {row['reprojection_px']:9.2f}")
    print("MAP dense error at 1 px by face-mesh point sigma (cm):", {k: round(v, 3) for k, v in
                                                              report["map_sigma_sweep_1px_model_mm"].items()})
    for label, tps in (("every", report["tps"]), ("the drawn", report["frame_tps"])):
        print(f"(b) TPS over {label} {tps['vertices']} vertices: cached {tps['cached_ms']:.3f} ms, "
              f"naive {tps['naive_ms']:.2f} ms ({tps['naive_over_cached']:.1f}x), scipy RBF {tps['scipy_rbf_ms']:.2f} ms "
              f"({tps['scipy_rbf_over_cached']:.1f}x); max difference {tps['max_difference_cm']:.2e} cm "
              f"(scipy {tps['max_difference_scipy_cm']:.2e}); anchors {tps['max_anchor_error_cm']:.2e} cm")
    print("(c) stage ms:", {k: round(v, 3) for k, v in report["stages"].items()})
    print(f"wrote {write_json('fit_synthetic.json', report)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
