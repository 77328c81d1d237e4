import json
import os
import signal
import subprocess
import sys

import av
import cv2
import numpy as np
import pytest

from media import frame_times_s, read_back, synthetic_frames, write_h264, write_joined_segments
from stream_cari.cli import main


def test_landmarks_json_layout(tmp_path, astronaut_clip, face_model_available):
    out = tmp_path / "lm.json"
    assert main(["landmarks", str(astronaut_clip), "--json", str(out), "--max-frames", "8"]) == 0
    data = json.loads(out.read_text())
    assert len(data["frames"]) == 8
    first = data["frames"][0]
    assert first["index"] == 0 and first["timestamp_s"] == 0.0
    face = first["faces"][0]
    assert set(face) == {"box", "score", "ibug68", "sparse60", "mesh468", "pose", "expression", "reprojection_px"}
    rotation = np.array(face["pose"]["rotation"])
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-5)
    assert len(face["pose"]["translation"]) == 2 and face["pose"]["scale"] > 0
    assert len(face["expression"]) == 53 and all(0 <= w <= 1 for w in face["expression"].values())
    assert np.array(face["ibug68"]).shape == (68, 2)
    assert np.array(face["sparse60"]).shape == (60, 2)
    assert np.array(face["mesh468"]).shape == (468, 3)
    assert len(face["box"]) == 4 and 0.5 < face["score"] <= 1.0
    np.testing.assert_allclose(face["sparse60"], face["ibug68"][:60])


def test_landmarks_on_an_image_and_a_blank_image(tmp_path, astronaut_clip, face_model_available):
    with av.open(str(astronaut_clip)) as container:
        image = next(container.decode(video=0)).to_ndarray(format="bgr24")
    cv2.imwrite(str(tmp_path / "face.png"), image)
    cv2.imwrite(str(tmp_path / "blank.png"), np.zeros((120, 160, 3), np.uint8))
    for name, faces in (("face", 1), ("blank", 0)):
        out = tmp_path / f"{name}.json"
        assert main(["landmarks", str(tmp_path / f"{name}.png"), "--json", str(out), "--no-smooth"]) == 0
        data = json.loads(out.read_text())
        assert len(data["frames"]) == 1 and len(data["frames"][0]["faces"]) == faces


@pytest.mark.parametrize("make_input, message", [
    (lambda d: d / "missing.mp4", "no such file"),
    (lambda d: (d / "text.mp4").write_text("hello") and d / "text.mp4", "not a readable video"),
    (lambda d: cv2.imwrite(str(d / "g.png"), np.zeros((9, 9), np.uint8)) and d / "g.png", "grayscale"),
])
def test_bad_input_is_one_line_exit_2_and_no_output(tmp_path, capsys, make_input, message):
    source = make_input(tmp_path)
    out = tmp_path / "out" / "result.mp4"
    out.parent.mkdir()
    assert main(["process", str(source), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and str(source) in err[0]
    assert list(out.parent.iterdir()) == []


@pytest.mark.parametrize("arguments", [
    lambda clip: ["process", str(clip), "-o", str(clip)],
    lambda clip: ["landmarks", str(clip), "--json", str(clip)],
    lambda clip: ["landmarks", str(clip), "--draw", str(clip)],
    lambda clip: ["live", "--input", str(clip), "-o", str(clip)],
    lambda clip: ["photo", str(clip), "--mesh", str(clip.with_suffix(".obj")), "-o", str(clip)],
], ids=["process", "landmarks-json", "landmarks-draw", "live", "photo"])
def test_an_output_named_as_the_input_is_refused_and_the_input_kept(tmp_path, capsys, arguments):
    clip = write_h264(tmp_path / "keep.mp4", synthetic_frames(5, (64, 48)))
    kept = clip.read_bytes()
    assert main(arguments(clip)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"output {clip}" in err[0] and "is the input itself" in err[0]
    assert clip.read_bytes() == kept and sorted(tmp_path.iterdir()) == [clip]


def test_zero_frame_video_fails_without_output(tmp_path, capsys):
    empty = tmp_path / "zero.mp4"
    with av.open(str(empty), "w") as container:
        stream = container.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = 32, 32, "yuv420p"
        container.start_encoding()
    assert empty.stat().st_size > 0
    out = tmp_path / "out.mp4"
    assert main(["process", str(empty), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "zero.mp4" in err and "no video stream" in err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["zero.mp4"]


def test_missing_camera_is_an_error(tmp_path, capsys):
    assert main(["process", "--camera", "97", "-o", str(tmp_path / "cam.mp4")]) == 2
    assert "camera 97" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_broken_file_processes_what_decodes(shared, tmp_path, capsys, face_model_available):
    out = tmp_path / "obama.mp4"
    assert main(["process", str(shared / "recordings" / "obama.mp4"), "-o", str(out)]) == 0
    assert read_back(out)["frames"] == 55 and read_back(out)["audio"] == ["aac"]
    assert "claims 158 frames; 55 decoded" in capsys.readouterr().err


def test_a_variable_frame_rate_video_comes_out_with_its_timing(tmp_path):
    # As a phone records in low light: the rate halves for a while. Spread evenly, the frames
    # would drift up to 150 ms from the sound copied beside them.
    times_ms = [0, 33, 67, 100, 133, 233, 333, 433, 533, 567, 600, 633, 667, 700]
    clip = write_h264(tmp_path / "vfr.mp4", synthetic_frames(len(times_ms), (64, 48)), times_ms=times_ms)
    out = tmp_path / "drawn.mp4"
    assert main(["landmarks", str(clip), "--draw", str(out)]) == 0
    assert frame_times_s(out) == pytest.approx([t / 1000 for t in times_ms], abs=1e-4)


def test_joined_segments_with_sound_come_out_whole_and_in_step(tmp_path):
    # Their sound's clock goes back at each join too: copied as it was, no MP4 would take it.
    clip = write_joined_segments(tmp_path / "joined.ts", segments=2, frames=25)
    out = tmp_path / "joined.mp4"
    assert main(["landmarks", str(clip), "--draw", str(out)]) == 0
    assert frame_times_s(out) == pytest.approx([index / 25 for index in range(50)], abs=1e-4)
    with av.open(str(out)) as container:
        sound = [packet for packet in container.demux(audio=0) if packet.dts is not None]
    sound_s = [float(packet.dts * packet.time_base) for packet in sound]
    assert np.all(np.diff(sound_s) > 0) and sound_s[-1] > 1.9, "two seconds of sound, in order"


def test_a_video_that_changes_picture_size_is_written_whole_at_its_first_size(tmp_path, caplog):
    clip = write_joined_segments(tmp_path / "adaptive.ts", frames=10, sizes=[(64, 48), (32, 24)])
    out = tmp_path / "adaptive.mp4"
    assert main(["landmarks", str(clip), "--draw", str(out)]) == 0
    assert read_back(out) | {"audio": None} == {"frames": 20, "size": (64, 48), "audio": None}
    assert "changes size from 64x48 to 32x24 at frame 10" in caplog.text


def test_a_job_stopped_after_some_frames_keeps_their_sound_only(tmp_path):
    clip = write_joined_segments(tmp_path / "with_sound.ts", segments=1, frames=25)
    out = tmp_path / "first_ten.mp4"
    assert main(["landmarks", str(clip), "--draw", str(out), "--max-frames", "10"]) == 0
    assert read_back(out)["frames"] == 10
    with av.open(str(out)) as container:
        sound = [packet for packet in container.demux(audio=0) if packet.pts is not None]
    assert float((sound[-1].pts + sound[-1].duration) * sound[-1].time_base) < 0.4 + 0.13, "10 frames: 0.4 s"


@pytest.mark.parametrize("job, limit", [("jobs.run_process", "max_frames"), ("jobs.run_landmarks", "max_frames"),
                                        ("bench.run_bench", "frames"), ("live.run_live", "max_frames")])
def test_a_job_asked_for_no_frames_names_the_limit(tmp_path, job, limit):
    import importlib

    module, name = job.split(".")
    run = getattr(importlib.import_module(f"stream_cari.{module}"), name)
    arguments = {"output_path": tmp_path / "out.mp4"} if name == "run_process" else {}
    with pytest.raises(ValueError, match=f"{limit} must be >= 1"):
        run(tmp_path / "never_opened.mp4", **arguments, **{limit: 0})


def test_python_dash_m_entry_point():
    done = subprocess.run([sys.executable, "-m", "stream_cari", "--version"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith("stream-cari ")


def test_a_reader_that_left_ends_the_command_quietly(tmp_path):
    # `stream-cari where | head -0`: the pipe's reader is gone before anything is printed.
    read_end, write_end = os.pipe()
    os.close(read_end)
    with open(tmp_path / "stderr", "w+") as stderr:
        done = subprocess.run([sys.executable, "-m", "stream_cari", "where"], stdout=write_end, stderr=stderr)
        os.close(write_end)
        stderr.seek(0)
        message = stderr.read()
    assert done.returncode == 128 + signal.SIGPIPE
    assert "Traceback" not in message and "Exception ignored" not in message, message


@pytest.mark.parametrize("arguments, norm, local_weight", [([], "population", 0.5), (["--norm", "ict"], "ict", 0.5),
                                                          (["--norm", "ict", "--local-weight", "0.2"], "ict", 0.2)])
def test_caricature_options_reach_the_configuration(arguments, norm, local_weight):
    from stream_cari.arguments import pipeline_config
    from stream_cari.cli import build_parser

    args = build_parser().parse_args(["process", "in.mp4", "-o", "out.mp4", "--strength", "2", *arguments])
    caricature = pipeline_config(args).caricature
    assert (caricature.norm, caricature.local_weight, caricature.strength) == (norm, local_weight, 2.0)


@pytest.mark.parametrize("command", ["process", "photo", "fit", "landmarks"])
def test_the_fit_depth_and_the_threshold_reach_the_configuration(command):
    from stream_cari.arguments import fit_config, pipeline_config
    from stream_cari.cli import build_parser

    outputs = {"fit": ["--json", "out.json"], "landmarks": ["--json", "out.json"]}.get(command, ["-o", "out.png"])
    args = build_parser().parse_args([command, "in.mp4", *outputs, "--fit-depth-sigma", "0.5"])
    assert fit_config(args).depth_sigma_cm == 0.5
    assert fit_config(build_parser().parse_args([command, "in.mp4", *outputs])).depth_sigma_cm == 0.0
    if command in ("process", "photo"):
        args = build_parser().parse_args([command, "in.mp4", *outputs, "--threshold", "symmetric"])
        assert pipeline_config(args).caricature.threshold == "symmetric"
        assert pipeline_config(build_parser().parse_args([command, "in.mp4", *outputs])).caricature.threshold == "none"


@pytest.mark.parametrize("value", ["-1", "0.001", "nan", "inf", "101", "deep"])
def test_a_bad_fit_depth_sigma_is_refused_in_one_line(capsys, value):
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "in.mp4", "--json", "out.json", "--fit-depth-sigma", value])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert "--fit-depth-sigma: must be 0 (no depth) or a number in [0.01, 100]" in error
    assert len(error.strip().splitlines()) == 1


def test_an_unknown_norm_is_refused_in_one_line(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["process", "in.mp4", "-o", "out.mp4", "--norm", "mine"])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert "--norm: invalid choice: 'mine'" in error and len(error.strip().splitlines()) == 1
