"""Whole jobs through the CLI: process and its options looked at in the pixels, bench, and the inputs a
job must take (4K, sideways phone video, other pixel formats, no face, several faces, a stop, a full disk)."""

import json
import threading
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from media import fill_the_disk_of_every_video_output, read_back, write_h264
from stream_cari.cli import main
from stream_cari.config import RenderConfig
from stream_cari.io.sources import open_source


def test_process_writes_every_frame_with_audio_and_a_changed_face(tmp_path, astronaut_clip, face_model_available):
    out, report = tmp_path / "caricature.mp4", tmp_path / "report.json"
    assert main(["process", str(astronaut_clip), "-o", str(out), "--report", str(report)]) == 0
    assert read_back(out) == {"frames": 150, "size": (640, 480), "audio": ["aac"]}
    summary = json.loads(report.read_text())
    assert summary["frames_in"] == summary["frames_out"] == summary["frames_with_face"] == 150
    assert summary["detections"] == 1, "detection runs once, then the face is tracked"
    for stage in ("decode", "landmarks", "fit", "dense", "texture", "render", "readback", "encode"):
        assert summary["stages"][stage]["median_ms"] > 0 and summary["stages"][stage]["p95_ms"] > 0
    with av.open(str(astronaut_clip)) as original, av.open(str(out)) as written:
        source = next(original.decode(video=0)).to_ndarray(format="bgr24").astype(int)
        result = next(written.decode(video=0)).to_ndarray(format="bgr24").astype(int)
    face_change = np.abs(result[100:300, 220:420] - source[100:300, 220:420]).mean()
    top_change = np.abs(result[:40] - source[:40]).mean()  # the encoder's noise, twice over
    assert top_change < 4 and face_change > 3 * top_change, "the face region changed, the rest did not"


#: Largest difference the encoder makes to a flat colour, per channel.
FLAT_COLOUR_TOLERANCE = 6
#: A pixel differing from the avatar's background by more than this is the drawn head.
DRAWN_THRESHOLD = 12
#: A pixel whose channels are all under this is dark (the cartoon outline is 5 % grey).
DARK_THRESHOLD = 40


def _last_frame_processed(folder: Path, clip: Path, flags: list[str], frames: int = 3) -> np.ndarray:
    """``stream-cari process CLIP FLAGS`` on its first ``frames`` frames: the last one written, BGR int."""
    out = folder / f"out{len(list(folder.iterdir()))}.mp4"
    assert main(["process", str(clip), "-o", str(out), "--max-frames", str(frames), *flags]) == 0
    assert read_back(out)["frames"] == frames
    with av.open(str(out)) as container:
        return [picture.to_ndarray(format="bgr24") for picture in container.decode(video=0)][-1].astype(int)


def _corners(image: np.ndarray, side: int = 8) -> list[np.ndarray]:
    """The mean colour of each corner's ``side``-pixel square: top left, top right, bottom left, bottom right."""
    return [image[rows, columns].reshape(-1, 3).mean(axis=0)
            for rows in (slice(0, side), slice(-side, None)) for columns in (slice(0, side), slice(-side, None))]


def _drawn(image: np.ndarray, background_bgr) -> np.ndarray:
    return np.abs(image - np.asarray(background_bgr)).max(axis=-1) > DRAWN_THRESHOLD


def test_process_options_avatar_and_cartoon(tmp_path, astronaut_clip, face_model_available):
    background = RenderConfig().background_bgr
    overlay = _last_frame_processed(tmp_path, astronaut_clip, [])
    avatar = _last_frame_processed(tmp_path, astronaut_clip, ["--mode", "avatar"])
    cartoon = _last_frame_processed(tmp_path, astronaut_clip, ["--mode", "avatar", "--cartoon"])
    # The avatar is the head alone: the background colour wherever it is not, where the overlay shows the frame.
    for avatar_corner, overlay_corner in zip(_corners(avatar), _corners(overlay)):
        np.testing.assert_allclose(avatar_corner, background, atol=FLAT_COLOUR_TOLERANCE)
        assert np.abs(overlay_corner - background).max() > DRAWN_THRESHOLD
    head = _drawn(avatar, background)
    assert 0.02 < head.mean() < 0.5, "a head is drawn, and not over the whole frame"
    # The cartoon recolours the head (cel bands, flattened colours) and leaves the background alone.
    assert np.abs(cartoon - avatar)[head].mean() > FLAT_COLOUR_TOLERANCE
    assert np.abs(cartoon - avatar)[~head].mean() < 1
    # And rings it with a dark outline: beside nearly every pixel of its silhouette a dark one, which the
    # plain avatar has only where its own colours are dark.
    def ringed(image):
        drawn = _drawn(image, background).astype(np.uint8)
        silhouette = drawn.astype(bool) & ~cv2.erode(drawn, np.ones((3, 3), np.uint8)).astype(bool)
        dark = (image.max(axis=-1) < DARK_THRESHOLD).astype(np.uint8)
        return cv2.dilate(dark, np.ones((5, 5), np.uint8)).astype(bool)[silhouette].mean()

    assert ringed(cartoon) > 0.75 and ringed(cartoon) > 2 * ringed(avatar), (ringed(cartoon), ringed(avatar))


def test_process_options_background_and_fixed_camera(tmp_path, astronaut_clip, face_model_available):
    # #102030 is (B, G, R) = (48, 32, 16); with a fixed camera the head is centred across the frame.
    coloured = _last_frame_processed(tmp_path, astronaut_clip, ["--mode", "avatar", "--style", "local",
                                                                "--avatar-camera", "fixed", "--turntable", "30",
                                                                "--background", "#102030"])
    for corner in _corners(coloured):
        np.testing.assert_allclose(corner, (48, 32, 16), atol=FLAT_COLOUR_TOLERANCE)
    followed = _last_frame_processed(tmp_path, astronaut_clip, ["--mode", "avatar", "--background", "#102030"])
    width = coloured.shape[1]
    centre_x = [np.nonzero(_drawn(image, (48, 32, 16)))[1].mean() for image in (coloured, followed)]
    assert abs(centre_x[0] - width / 2) < 0.02 * width, centre_x
    assert abs(centre_x[1] - width / 2) > 0.05 * width, "the person stands off the middle of this clip"
    # A picture, scaled to the frame, shows in each corner: one colour to each quarter.
    quarters = np.zeros((240, 320, 3), np.uint8)
    quarters[:120, :160], quarters[:120, 160:] = (0, 0, 255), (0, 255, 0)
    quarters[120:, :160], quarters[120:, 160:] = (255, 0, 0), (255, 255, 255)
    cv2.imwrite(str(tmp_path / "quarters.png"), quarters)
    pictured = _last_frame_processed(tmp_path, astronaut_clip, ["--mode", "avatar", "--background",
                                                                str(tmp_path / "quarters.png")])
    for corner, expected in zip(_corners(pictured), [(0, 0, 255), (0, 255, 0), (255, 0, 0), (255, 255, 255)]):
        np.testing.assert_allclose(corner, expected, atol=FLAT_COLOUR_TOLERANCE)


@pytest.mark.parametrize("flags, message", [(["--strength", "-1"], "--strength"), (["--style", "cubist"], "--style"),
                                            (["--local-weight", "2"], "--local-weight"),
                                            (["--organ", "ear=2"], "--organ"),
                                            (["--max-frames", "0"], "--max-frames: must be in 1-10000000000, got 0"),
                                            (["--max-frames", "ten"], "must be a whole number in 1-10000000000, got 'ten'"),
                                            (["--strength", "1e308"], "--strength: must be a number in [0, 10], got 1e308"),
                                            (["--organ", "mouth=1e300"], "must be a number in [0, 10], got 1e300"),
                                            (["--turntable", "400"], "--turntable: must be a number in [0, 180]"),
                                            (["--face", "99999999999999999999"], "--face: must be in 0-999"),
                                            (["--camera", "4096"], "--camera: must be in 0-1023"),
                                            (["-o", ""], "-o/--output: an output needs a name"),
                                            (["--report", ""], "--report: an output needs a name")])
def test_invalid_flag_values(tmp_path, astronaut_clip, capsys, flags, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["process", str(astronaut_clip), "-o", str(tmp_path / "x.mp4"), *flags])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_the_api_example_runs(tmp_path, astronaut_clip, face_model_available):
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).resolve().parent.parent / "examples" / "caricature_video.py"
    out = tmp_path / "example.mp4"
    done = subprocess.run([sys.executable, str(example), str(astronaut_clip), str(out), "--frames", "6"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert read_back(out) == {"frames": 6, "size": (640, 480), "audio": ["aac"]}


def test_bench_reports_every_stage_and_the_tps_ratio(tmp_path, astronaut_clip, face_model_available):
    out = tmp_path / "bench.json"
    assert main(["bench", str(astronaut_clip), "--frames", "12", "--size", "320x240", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["size"] == [320, 240] and result["frames"] == 12 and result["fps"] > 0
    for stage in ("decode", "landmarks", "fit", "dense", "exaggerate", "tps", "texture", "render", "readback",
                  "encode"):
        assert result["stages"][stage]["median_ms"] > 0, stage
    assert result["tps"]["naive_over_cached"] > 1 and result["tps"]["max_difference_cm"] < 1e-9
    # Each frame waits behind at most the frames the pipeline works ahead on (two) and its own.
    processed, encoded = result["arrival_to_output"], result["arrival_to_written"]
    for latency in (processed, encoded):
        assert 0 < latency["median_ms"] <= latency["p95_ms"]
        assert latency["median_frames"] == pytest.approx(latency["median_ms"] * result["fps"] / 1e3)
    assert processed["median_ms"] < encoded["median_ms"], "encoding comes after the frame leaves the pipeline"
    assert encoded["median_frames"] < 4
    # Eleven gaps between twelve output frames; the mean gap is the wall time's share per frame.
    interval = result["frame_interval"]
    assert 0 < interval["median_ms"] <= interval["p95_ms"]
    assert interval["median_ms"] < 3 * 1e3 / result["fps"]
    assert 60 <= result["tps"]["vertices"] < 16434
    first = result["first_frame"]
    assert first["decode_ms"] > 0 and 0 <= first["waited_ms"] <= first["decode_ms"]


def test_bench_turns_its_size_upright_for_a_portrait_video(tmp_path, astronaut_clip, face_model_available):
    from stream_cari.io.sinks import open_sink
    from stream_cari.bench import turned_upright

    assert turned_upright((640, 480), (1080, 1920)) == (480, 640)
    assert turned_upright((480, 640), (1920, 1080)) == (640, 480)
    assert turned_upright((640, 480), (1920, 1080)) == (640, 480)
    assert turned_upright((640, 480), (512, 512)) == (640, 480)
    assert turned_upright((300, 300), (1080, 1920)) == (300, 300)
    # A phone held upright: the middle of the astronaut clip at 9:16, face and all.
    portrait = tmp_path / "portrait.mp4"
    with open_source(astronaut_clip) as source, open_sink(portrait, (270, 480), source.fps) as sink:
        for frame in source:
            if frame.index == 8:
                break
            sink.write(np.ascontiguousarray(frame.image[:, 185:455]))
    out = tmp_path / "bench.json"
    assert main(["bench", str(portrait), "--size", "320x240", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["size"] == [240, 320] and result["frames"] == 8
    assert result["frames_with_face"] == 8


def test_bench_rejects_a_bad_size(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", "--size", "640by480"])
    assert exit_info.value.code == 2 and "WIDTHxHEIGHT" in capsys.readouterr().err


def test_a_4k_input_is_processed(tmp_path, astronaut_clip, face_model_available):
    import cv2

    with open_source(astronaut_clip) as source:
        images = [cv2.resize(frame.image, (3840, 2160)) for frame, _ in zip(source, range(3))]
    source_clip = write_h264(tmp_path / "uhd.mp4", images)
    out = tmp_path / "uhd_out.mp4"
    assert main(["process", str(source_clip), "-o", str(out)]) == 0
    assert read_back(out)["frames"] == 3 and read_back(out)["size"] == (3840, 2160)


def test_a_phone_video_stored_sideways_is_processed_upright(tmp_path, astronaut_clip, face_model_available):
    import cv2

    # Stored turned a quarter clockwise, with the display rotation that turns it back.
    with open_source(astronaut_clip) as source:
        stored = [cv2.rotate(frame.image, cv2.ROTATE_90_CLOCKWISE) for frame, _ in zip(source, range(4))]
    sideways = write_h264(tmp_path / "phone.mp4", stored, display_rotation=90)
    out, report = tmp_path / "upright.mp4", tmp_path / "report.json"
    assert main(["process", str(sideways), "-o", str(out), "--report", str(report)]) == 0
    assert json.loads(report.read_text())["frames_with_face"] == 4
    assert read_back(out)["size"] == (640, 480)
    with av.open(str(out)) as written:
        assert next(written.decode(video=0)).rotation == 0, "written upright, without a rotation to apply"


def test_a_job_told_to_stop_keeps_what_came_so_far_with_its_sound(tmp_path, astronaut_clip, face_model_available):
    # As Ctrl-C ends a camera's job: here set by the progress callback after 20 frames of 150.
    from stream_cari.jobs import run_process

    stop, out = threading.Event(), tmp_path / "stopped.mp4"

    def progress(done: int, expected: int, elapsed_s: float) -> None:
        if done == 20:
            stop.set()

    report = run_process(astronaut_clip, output_path=out, progress=progress, stop=stop)
    written = read_back(out)
    assert 20 <= report.frames_in == written["frames"] <= 23 and report.warnings == []
    with av.open(str(out)) as container:
        sound = [packet for packet in container.demux(audio=0) if packet.pts is not None]
    end_s = float((sound[-1].pts + sound[-1].duration) * sound[-1].time_base)
    assert end_s < written["frames"] / 30 + 0.1, "the sound ends with the picture"


def test_a_full_disk_fails_cleanly_and_leaves_nothing(tmp_path, astronaut_clip, monkeypatch, capsys,
                                                     face_model_available):
    fill_the_disk_of_every_video_output(monkeypatch)
    out = tmp_path / "full.mp4"
    assert main(["process", str(astronaut_clip), "-o", str(out)]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def _encode(path: Path, images, pix_fmt: str, rate: int = 30) -> Path:
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=rate)
        stream.height, stream.width = images[0].shape[:2]
        stream.pix_fmt = pix_fmt
        for index, image in enumerate(images):
            picture = av.VideoFrame.from_ndarray(image, format="bgr24").reformat(format=pix_fmt)
            picture.pts = index
            for packet in stream.encode(picture):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


@pytest.mark.parametrize("pix_fmt", ["yuv444p", "gray", "yuv420p10le"])
def test_videos_in_other_pixel_formats_are_converted_and_processed(tmp_path, frames, pix_fmt,
                                                                   face_model_available):
    clip = _encode(tmp_path / f"{pix_fmt}.mp4", [frame.image for frame in frames[:4]], pix_fmt)
    out, report = tmp_path / "out.mp4", tmp_path / "report.json"
    assert main(["process", str(clip), "-o", str(out), "--report", str(report)]) == 0
    assert read_back(out)["frames"] == 4 and json.loads(report.read_text())["frames_with_face"] == 4


def test_minutes_without_a_face_write_every_frame(tmp_path, face_model_available):
    # 20 s of an empty room: the detector runs on every frame, finds nothing, and every frame is written.
    room = np.full((96, 128, 3), 70, np.uint8)
    clip = _encode(tmp_path / "empty_room.mp4", [room] * 600, "yuv420p")
    out, report = tmp_path / "out.mp4", tmp_path / "report.json"
    assert main(["process", str(clip), "-o", str(out), "--report", str(report)]) == 0
    figures = json.loads(report.read_text())
    assert figures["frames_in"] == figures["frames_out"] == 600 and figures["frames_with_face"] == 0
    assert figures["detections"] == 600 and read_back(out)["frames"] == 600


def test_with_several_faces_the_largest_or_the_chosen_one_is_tracked(tmp_path, frames, face_model_available):
    import cv2

    portrait = frames[0].image[60:380, 120:440]
    group = np.full((480, 960, 3), 90, np.uint8)
    group[80:400, 40:360] = portrait  # large, on the left
    group[200:400, 640:840] = cv2.resize(portrait, (200, 200), interpolation=cv2.INTER_AREA)
    image = tmp_path / "group.png"
    cv2.imwrite(str(image), group)

    def tracked_box(*flags):
        record = tmp_path / "faces.json"
        assert main(["landmarks", str(image), "--json", str(record), *flags]) == 0
        faces = json.loads(record.read_text())["frames"][0]["faces"]
        assert len(faces) == 1
        return faces[0]["box"]

    largest, second = tracked_box(), tracked_box("--face", "1")
    assert largest[0] + largest[2] < 480 and largest[2] > 120  # the big face on the left
    assert second[0] > 600 and second[2] < largest[2]  # --face 1: the second from the left
    assert main(["landmarks", str(image), "--json", str(tmp_path / "none.json"), "--face", "5"]) == 0
    assert json.loads((tmp_path / "none.json").read_text())["frames"][0]["faces"] == []
