"""``stream-cari batch``: many clips through ``process`` on a local pool or a real local Ray cluster;
resumable, each failure its clip's alone, bad inputs refused before anything is written, a long clip
processed as segments at once and joined into a file that plays as one."""

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import av
import numpy as np
import pytest

from media import frame_times_s, read_back, synthetic_frames, top_level_atoms, write_h264, write_wav
from stream_cari import batch_segments
from stream_cari.batch import (MANIFEST_SUFFIX, BatchClip, BatchOptions, claim_output, complete_output, find_clips,
                               manifest_path, part_path, remove_parts, up_to_date)
from stream_cari.batch_engines import _gpu_share
from stream_cari.batch_segments import plan_tasks, segment_count
from stream_cari.cli import main
from stream_cari.errors import InputError, OutputError
from stream_cari.io.atomic import AtomicOutput, remove_temporaries
from stream_cari.io.video_join import JoinedVideo
from stream_cari.io.video_sink import VideoFileSink
from stream_cari.io.video_source import VideoFileSource, media_span_s
from stream_cari.jobs import run_process

#: Generous: a clip's worker starts a fresh interpreter and loads the networks and the face model.
JOB_DEADLINE_S = 300


@pytest.fixture
def clips(tmp_path, frames):
    """An input folder of three short clips with faces (8, 12 and 16 frames, one in a subfolder) and a
    broken one."""
    folder = tmp_path / "in"
    (folder / "more").mkdir(parents=True)
    images = [frame.image for frame in frames]
    write_h264(folder / "eight.mp4", images[:8])
    write_h264(folder / "more" / "twelve.mov", images[:12])
    write_h264(folder / "sixteen.mkv", images)
    (folder / "broken.mp4").write_bytes(b"not a video at all")
    return folder


def temporaries(folder: Path) -> list[Path]:
    return [path for path in folder.rglob(".*") if path.is_file()]


def read_report(path: Path) -> dict:
    report = json.loads(path.read_text())
    report["by_name"] = {Path(clip["input"]).name: clip for clip in report["clips"]}
    return report


def test_a_folder_keeps_its_layout_and_each_output_has_its_format(tmp_path):
    folder = tmp_path / "in"
    (folder / "a" / "b").mkdir(parents=True)
    (folder / ".hidden").mkdir()
    for name in ("a/b/talk.webm", "a/face.jpg", "scan.tif", "notes.txt", ".hidden/x.mp4", "a/.tmp.mp4"):
        (folder / name).write_bytes(b"x")
    clips = find_clips(folder, tmp_path / "out")
    assert [clip.name for clip in clips] == ["a/b/talk.webm", "a/face.jpg", "scan.tif"]
    assert [clip.output.relative_to(tmp_path / "out").as_posix() for clip in clips] == [
        "a/b/talk.mp4", "a/face.jpg", "scan.png"]
    assert all(clip.input.is_absolute() and clip.output.is_absolute() for clip in clips)


def test_a_list_names_files_from_its_own_folder_and_keeps_their_common_layout(tmp_path):
    for name in ("data/x/one.mp4", "data/y/two.mp4"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    listing = tmp_path / "lists" / "clips.txt"
    listing.parent.mkdir()
    listing.write_text("# the course\n\n../data/x/one.mp4\n" + str(tmp_path / "data/y/two.mp4") + "\n")
    clips = find_clips(listing, tmp_path / "out")
    assert [clip.output for clip in clips] == [tmp_path / "out/x/one.mp4", tmp_path / "out/y/two.mp4"]


@pytest.mark.parametrize("make, message", [
    (lambda d: d / "missing", "no such folder or list file"),
    (lambda d: (d / "list.txt").write_text("gone.mp4\n") and d / "list.txt", "line 1: gone.mp4 does not exist"),
    (lambda d: (d / "a.mp4").write_bytes(b"x") and (d / "list.txt").write_text("a.mp4\n# again\n./a.mp4\n")
     and d / "list.txt", "lines 1 and 3 name the same file"),
    (lambda d: (d / "empty").mkdir() or d / "empty", "no videos or pictures found"),
    (lambda d: (d / "list.txt").write_text("# nothing yet\n\n") and d / "list.txt", "the list names no file"),
    (lambda d: (d / "list.bin").write_bytes(b"\xff\xfe\x00") and d / "list.bin", "not UTF-8 text"),
])
def test_an_input_that_names_no_clip_is_refused(tmp_path, make, message):
    with pytest.raises(InputError, match=message):
        find_clips(make(tmp_path), tmp_path / "out")


def test_a_list_may_start_with_a_byte_order_mark_and_a_pipe_in_a_folder_is_no_input(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "talk.mp4").write_bytes(b"x")
    os.mkfifo(tmp_path / "in" / "pipe.mp4")
    assert [clip.name for clip in find_clips(tmp_path / "in", tmp_path / "out")] == ["talk.mp4"]
    (tmp_path / "list.txt").write_text("\ufeffin/talk.mp4\n", encoding="utf-8")
    assert [clip.name for clip in find_clips(tmp_path / "list.txt", tmp_path / "out")] == ["talk.mp4"]


def test_the_manifest_keeps_the_input_as_it_was_when_the_clip_began(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "talk.mp4").write_bytes(b"x")
    clip, options = find_clips(tmp_path / "in", tmp_path / "out")[0], BatchOptions()
    pending = claim_output(clip, options)
    clip.output.write_bytes(b"made from the first version")
    (tmp_path / "in" / "talk.mp4").write_bytes(b"a second version, copied in while the clip ran")
    complete_output(clip, pending)
    assert not up_to_date(clip, options)
    (tmp_path / "in" / "talk.mp4").unlink()
    with pytest.raises(InputError, match="talk.mp4: cannot be read"):
        claim_output(clip, options)


def test_two_inputs_that_would_share_an_output_are_refused(tmp_path):
    (tmp_path / "in").mkdir()
    for name in ("talk.mov", "talk.avi"):
        (tmp_path / "in" / name).write_bytes(b"x")
    with pytest.raises(InputError, match="would both be written to"):
        find_clips(tmp_path / "in", tmp_path / "out")


def test_an_output_folder_that_is_a_file_is_refused(tmp_path, clips):
    (tmp_path / "taken").write_text("mine")
    with pytest.raises(OutputError, match="is a file"):
        find_clips(clips, tmp_path / "taken")


def closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def listing(folder: Path) -> Path:
    """A list naming ``folder``/in/clip.mp4."""
    (folder / "list.txt").write_text("in/clip.mp4\n")
    return folder / "list.txt"


def linked_input(folder: Path) -> Path:
    """A link, outside the input folder, to ``folder``/in/clip.mp4."""
    link = folder / "link.mp4"
    if not link.is_symlink():
        link.symlink_to(folder / "in" / "clip.mp4")
    return link


@pytest.mark.parametrize("arguments, message", [
    (lambda d: ["batch", str(d / "missing"), "-o", str(d / "out")], "no such folder or list file"),
    (lambda d: ["batch", str((d / "list.txt").write_text("\n") and d / "list.txt"), "-o", str(d / "out")],
     "the list names no file"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "in" / "out")], "is inside the input folder"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "in")], "is inside the input folder"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "out"), "--workers", "0"], "--workers: must be in 1-"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "out"), "--ray", f"127.0.0.1:{closed_port()}"],
     "no Ray cluster answers there"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "out"), "--ray", "nowhere"], "expected HOST:PORT"),
    (lambda d: ["batch", str(listing(d)), "-o", str(d / "out"), "--report", str(listing(d))], "is the list input itself"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "out"), "--report", str(d / "in" / "clip.mp4")],
     "is the input itself"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "out"), "--report", str(linked_input(d))], "is the input itself"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "out"), "--report", str(d / "nowhere" / "r.json")],
     "does not exist"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "out"), "--report", str(d / "in")],
     "is a folder, not a file it could replace"),
    (lambda d: ["batch", str(d / "in"), "-o", str(d / "out"), "--report", str(d / "out" / "clip.mp4")],
     "is one of the batch's outputs"),
    (lambda d: ["batch", str(listing(d)), "-o", str(d / "in")], "which is inside the output folder"),
])
def test_bad_batch_arguments_are_one_line_exit_2_and_nothing_written(tmp_path, capsys, arguments, message):
    (tmp_path / "in").mkdir(exist_ok=True)
    (tmp_path / "in" / "clip.mp4").write_bytes(b"x")
    argv = arguments(tmp_path)
    if "--ray" in argv:
        pytest.importorskip("ray", reason="the address is checked once Ray is there (pip install 'stream-cari[ray]')")
    before = {path: path.read_bytes() for path in tmp_path.rglob("*") if path.is_file()}
    started = time.monotonic()
    try:
        code = main(argv)
    except SystemExit as refused:  # argparse's own refusal of a value
        code = refused.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert {path: path.read_bytes() for path in tmp_path.rglob("*") if path.is_file()} == before
    assert not (tmp_path / "out").exists()
    assert time.monotonic() - started < 30


def test_without_ray_installed_ray_is_asked_for_by_name(tmp_path, capsys, monkeypatch, clips):
    monkeypatch.setitem(sys.modules, "ray", None)
    assert main(["batch", str(clips), "-o", str(tmp_path / "out"), "--ray"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["stream-cari: error: --ray needs Ray, an optional extra: pip install 'stream-cari[ray]'"]
    assert not (tmp_path / "out").exists()


def test_a_batch_matches_process_resumes_and_redoes_only_what_changed(tmp_path, capsys, clips, face_model_available):
    out, report_path = tmp_path / "out", tmp_path / "report.json"
    arguments = ["-v", "batch", str(clips), "-o", str(out), "--report", str(report_path), "--workers", "2"]
    assert main(arguments) == 1
    report = read_report(report_path)
    assert report["engine"] == "local" and report["workers"] == 2
    statuses = {name: clip["status"] for name, clip in report["by_name"].items()}
    assert statuses == {"eight.mp4": "done", "twelve.mov": "done", "sixteen.mkv": "done", "broken.mp4": "failed"}
    assert "not a readable video" in report["by_name"]["broken.mp4"]["error"]
    assert [report["by_name"][name]["frames_in"] for name in ("eight.mp4", "twelve.mov", "sixteen.mkv")] == [8, 12, 16]
    assert report["totals"] | {"fps": 0, "wall_s": 0} == {
        "clips": 4, "done": 3, "skipped": 0, "failed": 1, "interrupted": 0, "frames_in": 36, "frames_out": 36,
        "frames_with_face": 36, "fps": 0, "wall_s": 0}
    err = capsys.readouterr().err
    assert "failed: broken.mp4: input" in err and "done: more/twelve.mov: 12 frames" in err
    written = sorted(path.relative_to(out).as_posix() for path in out.rglob("*") if path.is_file())
    assert written == sorted(f"{name}{suffix}" for name in ("eight.mp4", "more/twelve.mp4", "sixteen.mp4")
                             for suffix in ("", MANIFEST_SUFFIX))
    # The same file as `process` writes.
    alone = tmp_path / "alone.mp4"
    run_process(clips / "more" / "twelve.mov", output_path=alone)
    assert (out / "more" / "twelve.mp4").read_bytes() == alone.read_bytes()

    assert main(arguments) == 1
    statuses = {name: clip["status"] for name, clip in read_report(report_path)["by_name"].items()}
    assert statuses == {"eight.mp4": "skipped", "twelve.mov": "skipped", "sixteen.mkv": "skipped",
                        "broken.mp4": "failed"}

    # A changed input, other options, an output cut short: each redone; the rest stay skipped.
    os.utime(clips / "eight.mp4", ns=(time.time_ns(), time.time_ns()))
    with open(out / "sixteen.mp4", "r+b") as cut:
        cut.truncate(1000)
    (clips / "broken.mp4").unlink()
    assert main(arguments) == 0
    statuses = {name: clip["status"] for name, clip in read_report(report_path)["by_name"].items()}
    assert statuses == {"eight.mp4": "done", "twelve.mov": "skipped", "sixteen.mkv": "done"}
    assert main([*arguments, "--strength", "2"]) == 0
    assert {clip["status"] for clip in read_report(report_path)["clips"]} == {"done"}
    assert temporaries(out) == []


def test_a_file_no_batch_made_is_never_replaced(tmp_path, clips, face_model_available):
    out = tmp_path / "out"
    out.mkdir()
    (out / "eight.mp4").write_text("the user's own")
    (clips / "broken.mp4").unlink()
    assert main(["batch", str(clips), "-o", str(out), "--report", str(tmp_path / "report.json")]) == 1
    report = read_report(tmp_path / "report.json")
    assert report["by_name"]["eight.mp4"]["status"] == "failed"
    assert "no batch made it" in report["by_name"]["eight.mp4"]["error"]
    assert (out / "eight.mp4").read_text() == "the user's own"
    assert not manifest_path(out / "eight.mp4").exists()
    assert report["by_name"]["sixteen.mkv"]["status"] == "done"


def test_the_longest_clip_starts_first(tmp_path, capsys, clips, face_model_available):
    (clips / "broken.mp4").unlink()
    assert main(["-v", "batch", str(clips), "-o", str(tmp_path / "out"), "--workers", "1"]) == 0
    done = [line.split(":")[1].strip() for line in capsys.readouterr().err.splitlines() if line.startswith("done:")]
    assert done == ["sixteen.mkv", "more/twelve.mov", "eight.mp4"]


def started_batch(arguments: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "stream_cari", *arguments], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for(condition, job: subprocess.Popen) -> None:
    deadline = time.monotonic() + JOB_DEADLINE_S
    while not condition():
        assert job.poll() is None, job.communicate()
        assert time.monotonic() < deadline, "the batch did not get there in time"
        time.sleep(0.05)


def complete(output: Path) -> bool:
    try:
        return json.loads(manifest_path(output).read_text())["complete"]
    except (OSError, ValueError):
        return False


def long_clip_beside(clips: Path, astronaut_clip: Path) -> Path:
    """The embedded clip (150 frames, with sound) added to ``clips``, without the broken one."""
    (clips / "broken.mp4").unlink()
    shutil.copy(astronaut_clip, clips / "long.mp4")
    return clips / "long.mp4"


def writing(out: Path, name: str) -> bool:
    """Whether the output ``name``'s temporary file has frames in it."""
    return any(path.stat().st_size > 0 for path in out.glob(f".{name}.*") if path.is_file())


def test_an_interrupted_batch_leaves_only_complete_files_and_a_rerun_finishes_it(
        tmp_path, clips, astronaut_clip, face_model_available):
    long_clip_beside(clips, astronaut_clip)
    out = tmp_path / "out"
    job = started_batch(["batch", str(clips), "-o", str(out), "--workers", "2"])
    # The long clip starts first, on one worker, while the others go through on the second.
    wait_for(lambda: complete(out / "sixteen.mp4") and writing(out, "long.mp4"), job)
    job.send_signal(signal.SIGINT)
    _, err = job.communicate(timeout=JOB_DEADLINE_S)
    assert job.returncode == 130, err
    assert err.strip().splitlines()[-1] == "stream-cari: interrupted"
    assert temporaries(out) == []
    assert not (out / "long.mp4").exists() and not manifest_path(out / "long.mp4").exists()
    assert all(complete(path) for path in out.rglob("*.mp4"))

    report_path = tmp_path / "report.json"
    assert main(["batch", str(clips), "-o", str(out), "--report", str(report_path)]) == 0
    statuses = {name: clip["status"] for name, clip in read_report(report_path)["by_name"].items()}
    assert statuses["long.mp4"] == "done" and statuses["sixteen.mkv"] == "skipped"
    assert read_report(report_path)["by_name"]["long.mp4"]["frames_in"] == 150


def _writer_of(folder: Path, name: str) -> int:
    """The process that has the temporary file of the output ``name`` in ``folder`` open."""
    for entry in Path("/proc").iterdir():
        try:
            targets = [os.readlink(fd) for fd in (entry / "fd").iterdir()]
        except (OSError, ValueError):
            continue
        if any(Path(target).parent == folder and Path(target).name.startswith(f".{name}.") for target in targets):
            return int(entry.name)
    raise AssertionError(f"no process writes {name} in {folder}")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="finds the worker through /proc (Linux)")
@pytest.mark.parametrize("signum, why", [(signal.SIGKILL, "its worker was killed by SIGKILL"),
                                         (signal.SIGTERM, "its worker was stopped by a signal")])
def test_a_killed_worker_fails_its_clip_alone_and_leaves_nothing_half_written(
        tmp_path, clips, astronaut_clip, face_model_available, signum, why):
    long_clip_beside(clips, astronaut_clip)
    out, report_path = tmp_path / "out", tmp_path / "report.json"
    job = started_batch(["batch", str(clips), "-o", str(out), "--workers", "2", "--report", str(report_path)])
    wait_for(lambda: complete(out / "sixteen.mp4") and writing(out, "long.mp4"), job)
    os.kill(_writer_of(out, "long.mp4"), signum)
    _, err = job.communicate(timeout=JOB_DEADLINE_S)
    assert job.returncode == 1, err
    long = read_report(report_path)["by_name"]["long.mp4"]
    assert long["status"] == "failed" and why in long["error"]
    assert f"failed: long.mp4: {why}" in err and "Traceback" not in err
    assert temporaries(out) == [] and not (out / "long.mp4").exists()
    assert not manifest_path(out / "long.mp4").exists()

    assert main(["batch", str(clips), "-o", str(out), "--report", str(report_path)]) == 0
    statuses = {clip["status"] for name, clip in read_report(report_path)["by_name"].items() if name != "long.mp4"}
    assert statuses == {"skipped"} and read_report(report_path)["by_name"]["long.mp4"]["status"] == "done"


def test_a_real_local_ray_cluster_gives_the_local_pools_files(tmp_path, clips, face_model_available):
    pytest.importorskip("ray", reason="Ray is an optional extra (pip install 'stream-cari[ray]'; make test has it)")
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    report_path = tmp_path / "report.json"
    assert main(["batch", str(clips), "-o", str(local), "--max-frames", "10"]) == 1
    # --workers 2 starts the cluster as ray.init(num_cpus=2).
    arguments = ["batch", str(clips), "-o", str(on_ray), "--ray", "--workers", "2", "--max-frames", "10",
                 "--report", str(report_path)]
    assert main(arguments) == 1
    report = read_report(report_path)
    assert report["engine"] == "ray" and report["workers"] == 2
    assert {name: clip["status"] for name, clip in report["by_name"].items()} == {
        "eight.mp4": "done", "twelve.mov": "done", "sixteen.mkv": "done", "broken.mp4": "failed"}
    assert "not a readable video" in report["by_name"]["broken.mp4"]["error"]
    assert report["by_name"]["sixteen.mkv"]["frames_in"] == 10
    for name in ("eight.mp4", "more/twelve.mp4", "sixteen.mp4"):
        assert (on_ray / name).read_bytes() == (local / name).read_bytes(), name
    # Up to date whichever engine made it.
    assert main([*arguments[:4], "--workers", "2", "--max-frames", "10", "--report", str(report_path)]) == 1
    assert {clip["status"] for clip in read_report(report_path)["clips"]} == {"skipped", "failed"}
    assert temporaries(on_ray) == []


def test_a_clip_asks_for_a_gpu_share_only_where_every_node_has_one():
    gpu_node = {"Alive": True, "Resources": {"CPU": 16.0, "GPU": 2.0}}
    small_gpu_node = {"Alive": True, "Resources": {"CPU": 8.0, "GPU": 0.5}}
    cpu_node = {"Alive": True, "Resources": {"CPU": 32.0}}
    gone = {"Alive": False, "Resources": {"CPU": 64.0}}
    assert _gpu_share([gpu_node, small_gpu_node, gone]) == pytest.approx(0.5 / 8)
    assert _gpu_share([gpu_node, cpu_node]) == 0.0
    assert _gpu_share([cpu_node]) == 0.0


def test_what_a_killed_writer_left_is_removed_and_nothing_else(tmp_path):
    target = tmp_path / "clip.mp4"
    left = [AtomicOutput(target, ".mp4"), AtomicOutput(target)]  # a video's, a report's (".part")
    for output in left:
        output.temp_path.write_bytes(b"half written")
    others = [tmp_path / name for name in ("clip.mp4", ".clip.mp4.notes", "clip.mp4.stream-cari.json", ".other.mp4.x",
                                           ".clip.mp4.original", ".clip.mp4.abcdefgh.mp4.bak", ".clip.mp4.abcdefgh")]
    for path in others:
        path.write_text("keep")
    assert sorted(remove_temporaries(target)) == sorted(output.temp_path for output in left)
    assert sorted(tmp_path.iterdir()) == sorted(others)


def test_a_video_segment_takes_the_frames_shown_in_its_times(tmp_path, frames):
    clip = write_h264(tmp_path / "clip.mp4", [frame.image for frame in frames])  # 16 frames, one keyframe
    with VideoFileSource(clip) as whole:
        everything = [frame.timestamp_s for frame in whole]
    bounds = [0.0, 0.2, 0.35, math.inf]
    pieces = []
    for start_s, end_s in zip(bounds, bounds[1:]):
        with VideoFileSource(clip).segment(start_s, end_s) as source:
            assert (source.frames_in_header, source.duration_s, source.audio_path) == (0, None, None)
            pieces.append([frame.timestamp_s for frame in source])
    assert [len(piece) for piece in pieces] == [6, 5, 5]
    assert sum(pieces, []) == everything
    with pytest.raises(InputError, match="a segment must start at a time and end after it"):
        VideoFileSource(clip).segment(0.5, 0.5)


def test_joined_segments_play_as_the_whole_clip_with_its_sound(tmp_path, astronaut_clip):
    with VideoFileSource(astronaut_clip) as source:
        size, fps = source.size, source.fps
        with VideoFileSink(tmp_path / "whole.mp4", size, fps, audio_from=astronaut_clip) as whole:
            for frame in source:
                whole.write(frame.image, frame.timestamp_s)
    parts, firsts = [], []
    for number, (start_s, end_s) in enumerate(((0.0, 1.5), (1.5, 3.2), (3.2, math.inf))):
        with VideoFileSource(astronaut_clip).segment(start_s, end_s) as source:
            with VideoFileSink(tmp_path / f"part{number}.mp4", size, fps) as part:
                for index, frame in enumerate(source):
                    firsts.append(frame.timestamp_s) if index == 0 else None
                    part.write(frame.image, frame.timestamp_s)
        parts.append(tmp_path / f"part{number}.mp4")
    joined = tmp_path / "joined.mp4"
    with JoinedVideo(joined, parts, [first - firsts[0] for first in firsts], audio_from=astronaut_clip,
                     origin_s=firsts[0]) as output:
        pass
    assert output.frames_written == 150
    assert read_back(joined) == read_back(tmp_path / "whole.mp4") == {"frames": 150, "size": size, "audio": ["aac"]}
    assert frame_times_s(joined) == pytest.approx(frame_times_s(tmp_path / "whole.mp4"), abs=1e-4)
    assert sound_packets(joined) == sound_packets(tmp_path / "whole.mp4")
    atoms = top_level_atoms(joined)
    assert atoms.index("moov") < atoms.index("mdat")
    with av.open(str(joined)) as a, av.open(str(tmp_path / "whole.mp4")) as b:
        for mine, theirs in zip(a.decode(video=0), b.decode(video=0)):
            difference = mine.to_ndarray(format="bgr24").astype(float) - theirs.to_ndarray(format="bgr24")
            assert 10 * math.log10(255 ** 2 / max(np.mean(difference ** 2), 1e-9)) > 40
    assert [path.name for path in tmp_path.glob(".*")] == []


def sound_packets(path: Path) -> list[tuple[int, int]]:
    """(pts, size) of each packet of a file's sound."""
    with av.open(str(path)) as container:
        return [(packet.pts, packet.size) for packet in container.demux(audio=0) if packet.size]


@pytest.mark.parametrize("duration_s, share_s, options, parts", [
    (60.0, 100.0, BatchOptions(), 1),                    # within a worker's share: whole
    (119.0, 10.0, BatchOptions(), 1),                    # too short for two segments of MIN_SEGMENT_S
    (3600.0, 1750.0, BatchOptions(), 5),                 # an hour among 70 minutes on two workers: parts of 875 s
    (3600.0, 200.0, BatchOptions(), 36),                 # parts of half a share
    (3600.0, 60.0, BatchOptions(), 60),                  # none shorter than MIN_SEGMENT_S
    (3600.0, 60.0, BatchOptions(max_frames=100), 1),     # each clip's first frames only: whole
    (3600.0, 60.0, BatchOptions(whole_clips=True), 1),   # told so: whole
])
def test_a_clip_is_cut_only_where_it_is_longer_than_a_workers_share(duration_s, share_s, options, parts):
    clip = BatchClip(0, Path("/in/talk.mp4"), Path("/out/talk.mp4"), "talk.mp4", duration_s)
    assert segment_count(clip, share_s, options) == parts


def test_one_worker_cuts_no_clip():
    long = BatchClip(0, Path("/in/long.mp4"), Path("/out/long.mp4"), "long.mp4", 3600.0)
    short = BatchClip(1, Path("/in/short.mp4"), Path("/out/short.mp4"), "short.mp4", 60.0)
    tasks, splits, refused = plan_tasks([short, long], BatchOptions(), workers=1)
    assert [task.clip.name for task in tasks] == ["long.mp4", "short.mp4"]
    assert all(task.segment is None for task in tasks) and splits == {} and refused == []


def test_a_long_clip_is_processed_as_segments_at_once_and_plays_as_one(
        tmp_path, capsys, monkeypatch, clips, astronaut_clip, face_model_available):
    monkeypatch.setattr(batch_segments, "MIN_SEGMENT_S", 1.0)
    long_clip_beside(clips, astronaut_clip)
    out, report_path = tmp_path / "out", tmp_path / "report.json"
    arguments = ["-v", "batch", str(clips), "-o", str(out), "--workers", "2", "--report", str(report_path)]
    assert main(arguments) == 0
    long = read_report(report_path)["by_name"]["long.mp4"]
    assert long["status"] == "done" and long["segments"] >= 2 and long["frames_in"] == long["frames_out"] == 150
    assert f"in {long['segments']} segments at once" in capsys.readouterr().err
    alone = tmp_path / "alone.mp4"
    run_process(astronaut_clip, output_path=alone)
    assert read_back(out / "long.mp4") == read_back(alone)
    assert frame_times_s(out / "long.mp4") == pytest.approx(frame_times_s(alone), abs=1e-4)
    assert sound_packets(out / "long.mp4") == sound_packets(alone)
    assert temporaries(out) == [] and complete(out / "long.mp4")
    assert main(arguments) == 0
    assert {clip["status"] for clip in read_report(report_path)["clips"]} == {"skipped"}
    # Told to keep clips whole, a batch redoes them (other options): the long one is then process's very file.
    assert main([*arguments, "--whole-clips"]) == 0
    long = read_report(report_path)["by_name"]["long.mp4"]
    assert long["status"] == "done" and long["segments"] == 1
    assert (out / "long.mp4").read_bytes() == alone.read_bytes()


def test_a_clips_segments_are_found_by_their_exact_names(tmp_path):
    output = tmp_path / "a[1].mp4"
    parts = [part_path(output, number) for number in range(3)]
    for part in parts:
        part.write_bytes(b"a segment")
    half = AtomicOutput(part_path(output, 3), ".mp4")  # a segment's writer killed midway
    half.temp_path.write_bytes(b"half a segment")
    others = [tmp_path / name for name in (".a1.mp4.segment-0000.mp4", ".a[1].mp4.segment-notes.mp4", "a[1].mp4")]
    for path in others:
        path.write_text("keep")
    remove_parts(output)
    assert sorted(tmp_path.iterdir()) == sorted(others)


def test_a_clips_span_is_its_pictures_though_its_sound_lasts_longer(tmp_path):
    clip = tmp_path / "talk.mp4"
    with VideoFileSink(clip, (32, 32), 10.0, audio_from=write_wav(tmp_path / "tone.wav", 5.0)) as sink:
        for image in synthetic_frames(20, (32, 32)):
            sink.write(image)
    with av.open(str(clip)) as container:
        assert container.duration / av.time_base > 4.5
    start_s, duration_s = media_span_s(clip)
    assert start_s == pytest.approx(0.0, abs=0.05) and duration_s == pytest.approx(2.0, abs=0.15)
