"""Landmark accuracy on the annotated photos in ``../shared/faces``.

NME: mean point-to-point error in % of the ground truth's outer-eye-corner
distance (iBUG 36–45), over all 68 points, the 17 jaw points and the inner 51.
Reported for the raw mesh→iBUG correspondence, for the corrected mapping
(fitted on the dlib-annotated faces only, so the manual faces are unseen), and
for the fitted face model's own 68 landmark vertices, projected (``fitted``:
each photo fitted alone, as ``stream-cari photo`` fits it; a check of the fit
that favours neither its landmarks nor its network).

    python -m benchmarks.landmark_accuracy [--fit-depth-sigma CM]
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict

import numpy as np

from benchmarks.common import annotated_faces, shared_dir, track_annotated, write_json
from stream_cari.arguments import depth_sigma
from stream_cari.config import FitConfig
from stream_cari.model.layouts import IBUG_INNER, IBUG_JAW, LandmarkLayout
from stream_cari.stages import FitStage
from stream_cari.vision.tracking import FaceTracker


def errors(predicted: np.ndarray, truth: np.ndarray, eye_distance: float) -> dict[str, float]:
    per_point = np.linalg.norm(predicted - truth, axis=1) / eye_distance * 100
    return {"all68": float(per_point.mean()), "jaw17": float(per_point[IBUG_JAW].mean()),
            "inner51": float(per_point[IBUG_INNER].mean())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fit-depth-sigma", type=depth_sigma, default=FitConfig().depth_sigma_cm, metavar="CM",
                        help="the fit takes the network's depth at this expected error (default 0: not at all)")
    args = parser.parse_args(argv)
    faces = annotated_faces()
    if not faces:
        print(f"no annotated faces under {shared_dir()}", file=sys.stderr)
        return 1
    tracker = FaceTracker()
    fit_stage = FitStage(FitConfig(depth_sigma_cm=args.fit_depth_sigma))
    layouts = {"raw": LandmarkLayout.load(corrected=False), "corrected": tracker.layout}
    labels = (*layouts, "fitted")
    rows = []
    for face in faces:
        result = track_annotated(face, tracker)
        fit = fit_stage(result.face, accumulate=False) if result else None
        fit_stage.reset()
        row = {"name": face.name, "manual": face.manual, "source": face.source, "found": bool(result and fit)}
        if row["found"]:
            for label, layout in layouts.items():
                row[label] = errors(layout.ibug68(result.face.mesh468), face.points, face.eye_distance)
            row["fitted"] = errors(fit.pose.project(fit.ibug68), face.points, face.eye_distance)
        rows.append(row)

    def table(selected: list[dict], title: str) -> dict:
        found = [r for r in selected if r["found"]]
        summary = {"faces": len(selected), "found": len(found)}
        print(f"\n{title}: {len(found)}/{len(selected)} faces found")
        print(f"{'mapping':<10} {'all 68':>8} {'jaw 17':>8} {'inner 51':>9} {'inner 51 median':>16}")
        for label in labels:
            means = {k: float(np.mean([r[label][k] for r in found])) if found else float("nan")
                     for k in ("all68", "jaw17", "inner51")}
            means["inner51_median"] = float(np.median([r[label]["inner51"] for r in found])) if found else float("nan")
            summary[label] = means
            print(f"{label:<10} {means['all68']:8.2f} {means['jaw17']:8.2f} {means['inner51']:9.2f} "
                  f"{means['inner51_median']:16.2f}")
        return summary

    report = {"faces": rows}
    manual = [r for r in rows if r["manual"]]
    report["manual"] = table(manual, "Manual ground truth (NME %, unseen by the fit)")
    by_source = defaultdict(list)
    for r in manual:
        by_source[r["source"]].append(r)
    report["manual_by_source"] = {s: table(rs, f"  source {s}") for s, rs in sorted(by_source.items())}
    report["dlib"] = table([r for r in rows if not r["manual"]],
                           "dlib-predicted points (regression check only; the fit's training set)")
    print("\nPer manual face (corrected):")
    for r in manual:
        if r["found"]:
            c = r["corrected"]
            print(f"  {r['name']:<24} all {c['all68']:6.2f}  jaw {c['jaw17']:6.2f}  inner {c['inner51']:6.2f}")
        else:
            print(f"  {r['name']:<24} NOT FOUND")
    print(f"\nwrote {write_json('landmark_accuracy.json', report)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
