"""The scan comparison benchmark's parts: reading a scan's 3D landmarks, the aligned errors, a render, a head turn."""

import json

import numpy as np
import pytest

from benchmarks.scan_landmarks import (compare, landmark_errors, mean_face_landmarks, read_landmarks_3d, rendered_cases,
                                      rendered_turns)
from stream_cari.errors import InputError
from stream_cari.types import rotation_from_euler
from stream_cari.jobs import run_photo


def scan_points(seed=0):
    return np.random.default_rng(seed).normal(0.0, 40.0, (68, 3))


@pytest.mark.parametrize("kind", ["npy", "json_list", "json_object", "csv", "pts"])
def test_reads_each_landmark_format(kind, tmp_path):
    points = scan_points()
    if kind == "npy":
        path = tmp_path / "scan.npy"
        np.save(path, points)
    elif kind.startswith("json"):
        path = tmp_path / "scan.json"
        data = points.tolist() if kind == "json_list" else {"name": "scan", "ibug68_3d": points.tolist()}
        path.write_text(json.dumps(data))
    elif kind == "csv":
        path = tmp_path / "scan.csv"
        path.write_text("# x, y, z in mm\n" + "\n".join(",".join(repr(v) for v in row) for row in points.tolist()) + "\n")
    else:
        path = tmp_path / "scan.pts"
        path.write_text("version: 1\nn_points: 68\n{\n" + "\n".join(" ".join(repr(v) for v in row) for row in points.tolist())
                        + "\n}\n")
    np.testing.assert_array_equal(read_landmarks_3d(path), points)


def test_bad_landmark_files_name_the_problem(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_landmarks_3d(tmp_path / "missing.txt")
    short = tmp_path / "short.txt"
    short.write_text("\n".join("1 2 3" for _ in range(60)))
    with pytest.raises(InputError, match=r"need 68 points of x y z, got an array of shape \(60, 3\)"):
        read_landmarks_3d(short)
    flat = tmp_path / "flat.txt"
    flat.write_text("\n".join("1 2" for _ in range(68)))
    with pytest.raises(InputError, match="need 68 points"):
        read_landmarks_3d(flat)
    words = tmp_path / "words.txt"
    words.write_text("left eye 1 2 3\n")
    with pytest.raises(InputError, match="cannot read 3D points"):
        read_landmarks_3d(words)
    keyless = tmp_path / "keyless.json"
    keyless.write_text(json.dumps({"points": []}))
    with pytest.raises(InputError, match="one of the keys"):
        read_landmarks_3d(keyless)


def test_errors_ignore_a_similarity_and_measure_the_rest():
    scan = scan_points(1) / 10.0
    moved = 0.37 * scan @ rotation_from_euler(30, -20, 10).T + np.array([5.0, -2.0, 9.0])
    exact = landmark_errors(moved, scan)
    assert exact["all68_mm"] < 1e-9 and exact["max_mm"] < 1e-9
    # One point off by 1 cm: about 10 mm / 68 on the mean, part of it spread over the others by the
    # least-squares alignment, most of it left on that point.
    off = scan.copy()
    off[30] += [1.0, 0.0, 0.0]
    errors = landmark_errors(off, scan)
    assert 10.0 / 68 < errors["all68_mm"] < 3 * 10.0 / 68
    assert errors["max_mm"] > 8.0


def test_the_fit_of_a_render_beats_the_mean_face(tmp_path, face_model_available):
    (photo, truth), = rendered_cases(tmp_path, clips=("grace_hopper",), frames=(40,))
    fit = landmark_errors(np.array(run_photo(photo)["ibug68_3d_cm"]), truth)
    mean_face = landmark_errors(mean_face_landmarks(), truth)
    assert fit["all68_mm"] < 3.5
    assert fit["all68_mm"] < 0.6 * mean_face["all68_mm"]


def test_a_rendered_head_turn_is_fitted_as_a_clip_and_beats_the_mean_face(tmp_path, face_model_available):
    (clip, truth), = rendered_turns(tmp_path, clips=("astronaut",))
    row = compare(clip, truth, mean_face_landmarks(), as_fitted=False)
    assert row["frames_used"] == 120 and "fit" not in row
    assert row["fit_identity"]["all68_mm"] < 0.6 * row["mean_face"]["all68_mm"]
