"""No command destroys a user's files; bad numbers, sizes, damaged files and full disks are clear errors.

Each test names the row of the bad-input table it pins. The property test at
the end points every command and output option at every kind of path in a
tree of the user's files and checks that nothing it was not asked to write
has changed.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from media import read_back, synthetic_frames, write_h264
from stream_cari.cli import main
from stream_cari.errors import InputError, OutputError
from stream_cari.io.atomic import FRAME_FOLDER_RECORD, Output, Publication, check_paths, frame_folder_frames
from stream_cari.io.sources import open_source
from stream_cari.warp.caricature import CaricatureParams


def checksums(root: Path) -> dict[str, str]:
    """Every entry under ``root`` (hidden ones too): a file's SHA-256, a link's target, a folder's mark."""
    entries = {}
    for path in sorted(root.rglob("*")):
        name = str(path.relative_to(root))
        if path.is_symlink():
            entries[name] = "-> " + os.readlink(path)
        elif path.is_dir():
            entries[name] = "folder"
        else:
            entries[name] = hashlib.sha256(path.read_bytes()).hexdigest()
    return entries


def run(arguments: list[str], cwd: Path | None = None) -> int:
    """``stream-cari ARGUMENTS`` in-process (in ``cwd``): its exit status, argparse's included."""
    before = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        return main(arguments)
    except SystemExit as exit_info:
        return exit_info.code
    finally:
        os.chdir(before)


def one_error_line(capsys) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


@pytest.fixture
def user_folder(tmp_path) -> Path:
    """A folder of the user's: a clip, a picture, notes and a subfolder with more of them."""
    folder = tmp_path / "work"
    (folder / "sub").mkdir(parents=True)
    write_h264(folder / "clip.mp4", synthetic_frames(4, (64, 48)))
    cv2.imwrite(str(folder / "face.png"), synthetic_frames(1, (64, 48))[0])
    (folder / "notes.txt").write_text("the user's notes\n")
    (folder / "sub" / "data.bin").write_bytes(os.urandom(256))
    write_h264(folder / "sub" / "clip.mp4", synthetic_frames(3, (64, 48)))
    return folder


# Row 1: `-o .` removed everything in the current folder.
@pytest.mark.parametrize("command", [["process", "clip.mp4", "-o", "."], ["landmarks", "clip.mp4", "--draw", "."],
                                     ["process", "clip.mp4", "-o", "./"], ["live", "--input", "clip.mp4", "-o", "."]])
def test_the_current_folder_as_output_is_refused_and_kept(user_folder, capsys, command):
    before = checksums(user_folder)
    assert run(command, cwd=user_folder) == 2
    role = "--draw" if "--draw" in command else "-o"
    assert f"({role}): is a folder that holds the input clip.mp4; frames go into a new folder" in \
        one_error_line(capsys)
    assert checksums(user_folder) == before


def test_an_empty_output_name_is_refused(user_folder, capsys):
    before = checksums(user_folder)
    assert run(["process", "clip.mp4", "-o", ""], cwd=user_folder) == 2
    assert "argument -o/--output: an output needs a name" in capsys.readouterr().err
    assert checksums(user_folder) == before


# Row 2: an existing folder as a PNG-sequence output was removed with the input in it.
@pytest.mark.parametrize("command", [["process", "sub/clip.mp4", "-o", "sub"], ["photo", "face.png", "-o", "sub"],
                                     ["landmarks", "sub/clip.mp4", "--json", "x.json", "--draw", "sub"],
                                     ["process", "clip.mp4", "-o", "sub", "--replace"]])
def test_an_existing_folder_is_never_replaced(user_folder, capsys, command):
    before = checksums(user_folder)
    assert run(command, cwd=user_folder) == 2
    line = one_error_line(capsys)
    if command[1].startswith("sub/"):
        assert f"output sub ({command[-2]}): is a folder that holds the input sub/clip.mp4" in line
    else:
        assert "output sub: is an existing folder that stream-cari did not write" in line
    assert checksums(user_folder) == before


def test_a_frame_folder_of_its_own_is_replaced_only_when_asked_and_untouched(user_folder, capsys,
                                                                           face_model_available):
    frames = user_folder / "frames"
    assert run(["process", "clip.mp4", "-o", "frames"], cwd=user_folder) == 0
    assert frame_folder_frames(frames) == 4 and (frames / FRAME_FOLDER_RECORD).is_file()
    first = checksums(user_folder)
    capsys.readouterr()
    # Without --replace: refused, saying how.
    assert run(["process", "clip.mp4", "-o", "frames", "--max-frames", "2"], cwd=user_folder) == 2
    assert "holds frames stream-cari wrote before; pass --replace" in one_error_line(capsys)
    assert checksums(user_folder) == first
    # With it: replaced whole (two frames now), nothing left beside it.
    assert run(["process", "clip.mp4", "-o", "frames", "--max-frames", "2", "--replace"], cwd=user_folder) == 0
    assert frame_folder_frames(frames) == 2
    assert sorted(p.name for p in user_folder.iterdir()) == ["clip.mp4", "face.png", "frames", "notes.txt", "sub"]
    capsys.readouterr()
    # A file the user put in it makes it theirs: refused even with --replace.
    (frames / "mine.txt").write_text("keep me")
    changed = checksums(user_folder)
    assert run(["process", "clip.mp4", "-o", "frames", "--replace"], cwd=user_folder) == 2
    assert "did not write" in one_error_line(capsys)
    assert checksums(user_folder) == changed


# Row 3: `--report` named as the input replaced it.
@pytest.mark.parametrize("command", [["process", "clip.mp4", "-o", "r.mp4", "--report", "clip.mp4"],
                                     ["live", "--input", "clip.mp4", "--report", "clip.mp4"],
                                     ["bench", "clip.mp4", "--json", "clip.mp4"],
                                     ["process", "clip.mp4", "-o", "r.mp4", "--report", "sub/../clip.mp4"]])
def test_a_report_named_as_the_input_is_refused(user_folder, capsys, command):
    before = checksums(user_folder)
    assert run(command, cwd=user_folder) == 2
    assert "is the input itself" in one_error_line(capsys)
    assert checksums(user_folder) == before


def test_links_to_the_input_are_the_input(user_folder, capsys):
    os.symlink("clip.mp4", user_folder / "soft.mp4")
    os.link(user_folder / "clip.mp4", user_folder / "hard.mp4")
    before = checksums(user_folder)
    for name in ("soft.mp4", "hard.mp4"):
        assert run(["process", "clip.mp4", "-o", name], cwd=user_folder) == 2
        assert f"output {name} (-o): is the input itself" in one_error_line(capsys)
    assert checksums(user_folder) == before


# Row 4: the mesh's texture file overwrote the input.
def test_a_mesh_side_file_named_as_the_input_is_refused(tmp_path, capsys):
    picture = tmp_path / "X_texture.png"
    cv2.imwrite(str(picture), synthetic_frames(1, (64, 48))[0])
    (tmp_path / "X.mtl").write_text("the user's material")
    before = checksums(tmp_path)
    assert run(["photo", str(picture), "--mesh", str(tmp_path / "X.obj")]) == 2
    assert "(--mesh's texture): is the input itself" in one_error_line(capsys)
    assert checksums(tmp_path) == before


# Row 5: two outputs on one path.
@pytest.mark.parametrize("command, roles", [
    (["process", "clip.mp4", "-o", "X.mp4", "--report", "X.mp4"], ("--report", "-o")),
    (["photo", "face.png", "-o", "b.png", "--json", "b.png"], ("-o", "--json")),
    (["landmarks", "clip.mp4", "--json", "c.mp4", "--draw", "c.mp4"], ("--draw", "--json")),
    (["live", "--input", "clip.mp4", "-o", "r.mp4", "--report", "./sub/../r.mp4"], ("--report", "-o")),
    (["photo", "face.png", "--mesh", "m.obj", "-o", "m_texture.png"], ("--mesh's texture", "-o")),
])
def test_two_outputs_on_one_path_are_refused(user_folder, capsys, command, roles):
    before = checksums(user_folder)
    assert run(command, cwd=user_folder) == 2
    line = one_error_line(capsys)
    assert f"({roles[0]}): is also the {roles[1]} output" in line and "give each its own name" in line
    assert checksums(user_folder) == before


def test_an_output_that_is_a_device_or_a_folder_is_refused(user_folder, capsys):
    for command, message in ((["process", "clip.mp4", "-o", "r.mp4", "--report", "/dev/null"], "is a character device"),
                             (["process", "clip.mp4", "-o", "r.mp4", "--report", "sub"], "is a folder")):
        assert run(command, cwd=user_folder) == 2
        assert message in one_error_line(capsys)
    assert Path("/dev/null").is_char_device()


def test_check_paths_catches_outputs_inside_a_folder_output(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / FRAME_FOLDER_RECORD).write_text(json.dumps({"written_by": "stream-cari", "frames": 0}))
    assert frame_folder_frames(frames) == 0
    with pytest.raises(OutputError, match="lies inside the -o folder"):
        check_paths([], [Output("-o", frames, folder=True), Output("--report", frames / "r.json")],
                    replace_folder=True)
    picture = frames / "frame_000000.png"
    with pytest.raises(OutputError, match="is a folder that holds the input"):
        check_paths([("input", picture)], [Output("-o", frames, folder=True)], replace_folder=True)


def _damaged_clip(path: Path, packets: range, frames: int = 60) -> Path:
    """A 60-frame H.264 clip with a keyframe every 10 frames whose ``packets`` are overwritten with noise."""
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        stream.options = {"g": "10", "keyint_min": "10", "sc_threshold": "0", "bframes": "0"}
        for index, image in enumerate(synthetic_frames(frames, (64, 48))):
            picture = av.VideoFrame.from_ndarray(image, format="bgr24")
            picture.pts = index
            for packet in stream.encode(picture):
                container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)
    with av.open(str(path)) as container:
        spans = [(packet.pos, packet.size) for packet in container.demux(video=0) if packet.size]
    data = bytearray(path.read_bytes())
    noise = np.random.default_rng(0)
    for index in packets:
        position, size = spans[index]
        data[position:position + size] = noise.integers(0, 256, size, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))
    return path


def _decodable_frames(path: Path) -> int:
    """How many frames FFmpeg decodes from ``path``, going past every packet it refuses."""
    count = 0
    with av.open(str(path)) as container:
        for packet in container.demux(video=0):
            try:
                count += len(packet.decode())
            except av.FFmpegError:
                continue
    return count


# Rows 6 and 7: damage at the start ended the job with "no frame", damage in the middle lost the rest.
@pytest.mark.parametrize("damaged", [range(0, 10), range(23, 28)], ids=["at-the-start", "in-the-middle"])
def test_every_decodable_frame_is_processed_around_damage(tmp_path, capsys, damaged, face_model_available):
    clip = _damaged_clip(tmp_path / "damaged.mp4", damaged)
    decodable = _decodable_frames(clip)
    assert 0 < decodable < 60
    with open_source(clip) as source:
        # Every frame is either delivered or counted as lost.
        assert sum(1 for _ in source) == decodable and source.frames_skipped == 60 - decodable
    out, report = tmp_path / "out.mp4", tmp_path / "report.json"
    assert main(["process", str(clip), "-o", str(out), "--report", str(report)]) == 0
    summary = json.loads(report.read_text())
    assert summary["frames_in"] == summary["frames_out"] == decodable
    assert summary["frames_skipped"] == 60 - decodable >= len(damaged)
    assert read_back(out)["frames"] == decodable
    assert f"{60 - decodable} damaged frames could not be decoded and were skipped" in capsys.readouterr().err


def test_a_file_whose_damage_ends_its_frames_early_says_so(tmp_path, capsys, face_model_available):
    """Matroska keeps no frame count: the duration it gives is what tells a lost end."""
    clip = _damaged_clip(tmp_path / "damaged.mkv", range(20, 32))
    decodable = _decodable_frames(clip)
    assert 0 < decodable < 40
    assert main(["landmarks", str(clip), "--json", str(tmp_path / "out.json")]) == 0
    assert len(json.loads((tmp_path / "out.json").read_text())["frames"]) == decodable
    assert f"the frames stop at {decodable / 25:.2f} s of the 2.40 s the file says it lasts" in capsys.readouterr().err


# Row 8: a failing live input left an empty recording under the final name, replacing an existing one.
def test_a_live_run_that_fails_leaves_the_existing_recording(tmp_path, capsys, face_model_available):
    clip = _damaged_clip(tmp_path / "broken.mp4", range(0, 60))
    record, report = tmp_path / "rec.mp4", tmp_path / "report.json"
    record.write_bytes(b"an earlier recording")
    assert main(["live", "--input", str(clip), "-o", str(record), "--report", str(report)]) == 2
    assert "no frame could be processed" in one_error_line(capsys)
    assert record.read_bytes() == b"an earlier recording" and not report.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.mp4", "rec.mp4"]


# Row 9: huge numbers became NaN inside the pipeline.
def test_numbers_past_their_range_are_refused_by_the_api_too():
    for arguments in ({"strength": 1e308}, {"strength": float("nan")}, {"organ_weights": {"mouth": 1e300}}):
        with pytest.raises(ValueError, match="must be"):
            CaricatureParams(**arguments)
    assert CaricatureParams(strength=10.0).strength == 10.0


def test_the_strongest_caricature_is_finite(tmp_path, astronaut_clip, face_model_available):
    with open_source(astronaut_clip) as source:
        cv2.imwrite(str(tmp_path / "face.png"), next(iter(source)).image)
    out = tmp_path / "out.json"
    assert main(["photo", str(tmp_path / "face.png"), "--json", str(out), "--strength", "10",
                 "--organ", "mouth=10", "-o", str(tmp_path / "out.png")]) == 0
    assert np.isfinite(json.loads(out.read_text())["sparse60_3d_cm"]).all()


def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A PNG whose header claims ``width`` × ``height`` and that holds no pixels."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IEND", b""))
    return path


# Row 10: huge pictures were tracebacks (OpenCV's pixel limit, a 27.9 GiB allocation).
@pytest.mark.parametrize("size", [(60000, 60000), (16400, 480)])
def test_pictures_past_the_size_limit_are_refused_before_decoding(tmp_path, capsys, size):
    picture = _png_header_only(tmp_path / "huge.png", *size)
    for command in (["photo", str(picture), "-o", str(tmp_path / "o.png")],
                    ["process", str(picture), "-o", str(tmp_path / "o.png")]):
        assert main(command) == 2
        line = one_error_line(capsys)
        assert f"input {picture}:" in line and "larger than stream-cari takes" in line
        assert "at most 8192 pixels a side" in line
    assert sorted(tmp_path.iterdir()) == [picture]


def test_a_video_past_the_size_limit_is_refused(tmp_path):
    video = tmp_path / "wide.mkv"
    with av.open(str(video), "w") as container:
        stream = container.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = 8208, 16, "yuv420p"
        picture = av.VideoFrame.from_ndarray(np.zeros((16, 8208, 3), np.uint8), format="bgr24")
        for packet in [*stream.encode(picture), *stream.encode(None)]:
            container.mux(packet)
    with pytest.raises(InputError, match="8208x16 are larger than stream-cari takes"):
        open_source(video)


def test_sizes_asked_for_are_bounded(tmp_path, capsys):
    assert run(["bench", "--size", "99999x99999"]) == 2
    assert "argument --size: each side must be 16-8192 pixels, got 99999x99999" in capsys.readouterr().err


@pytest.fixture
def full_disk(tmp_path) -> Path:
    """A folder on a small file system that is full, or a skip where one cannot be mounted."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs to fill needs root")
    mount = tmp_path / "full"
    mount.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)], capture_output=True,
                             text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        filler = os.open(mount / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(filler, b"\0" * 4096)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
        finally:
            os.close(filler)
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# Row 11: a full disk under `photo -o` or an image output was a traceback; under `--report` it left the video.
def test_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, capsys, full_disk, astronaut_clip, face_model_available):
    with open_source(astronaut_clip) as source:
        face = tmp_path / "face.png"
        cv2.imwrite(str(face), next(iter(source)).image)
    for command, output in ((["photo", str(face), "-o"], full_disk / "out.png"),
                            (["photo", str(face), "--json", str(tmp_path / "fit.json"), "--mesh"],
                             full_disk / "mesh.obj"),
                            (["process", str(face), "-o"], full_disk / "out.png"),
                            (["process", str(astronaut_clip), "--max-frames", "3", "-o"], full_disk / "out.mp4")):
        assert main([*command, str(output)]) == 2
        line = one_error_line(capsys)
        assert "No space left on device" in line and f"output {full_disk}" in line
        assert _entries(full_disk) == ["filler"] and _entries(tmp_path) == ["face.png", "full"]
    # The report on the full disk takes the finished video with it.
    video = tmp_path / "out.mp4"
    assert main(["process", str(astronaut_clip), "--max-frames", "3", "-o", str(video),
                 "--report", str(full_disk / "report.json")]) == 2
    assert f"output {full_disk / 'report.json'}: could not be written" in one_error_line(capsys)
    assert _entries(tmp_path) == ["face.png", "full"] and _entries(full_disk) == ["filler"]


def test_a_publication_that_cannot_finish_one_output_publishes_none(tmp_path):
    class Unfinishable(Publication):
        pass

    written = tmp_path / "first.json"
    with pytest.raises(OutputError, match="no frame was written"):
        with Unfinishable() as outputs:
            outputs.add_bytes(written, b"{}")
            from stream_cari.io.image_sinks import ImageFileSink
            outputs.add(ImageFileSink(tmp_path / "never.png", (8, 8)))
    assert list(tmp_path.iterdir()) == []


# Row 17: messages that named the wrong cause, and OpenCV's own lines before the error.
def test_inputs_that_are_no_files_say_what_they_are(tmp_path, capsys):
    os.symlink("loop_b", tmp_path / "loop_a")
    os.symlink("loop_a", tmp_path / "loop_b")
    os.symlink("gone.mp4", tmp_path / "dangling.mp4")
    os.mkfifo(tmp_path / "pipe.mp4")
    for name, message in (("loop_a", "is a loop of symbolic links"), ("dangling.mp4", "is a link to gone.mp4"),
                          ("pipe.mp4", "is a named pipe, not a video or image file")):
        assert main(["process", str(tmp_path / name), "-o", str(tmp_path / "o.mp4")]) == 2
        assert message in one_error_line(capsys)
    assert main(["process", "/dev/urandom", "-o", str(tmp_path / "o.mp4")]) == 2
    assert "is a character device" in one_error_line(capsys)


def test_opencv_says_nothing_before_the_error(tmp_path, capfd):
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    assert main(["process", str(broken), "-o", str(tmp_path / "o.png")]) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert lines == [f"stream-cari: error: input {broken}: not a readable image"]


def test_fetch_assets_never_replaces_a_model_folder(tmp_path, capsys):
    model = tmp_path / "ict-facekit" / "FaceXModel"
    model.mkdir(parents=True)
    (model / "mine.obj").write_text("the user's own copy")
    assert main(["fetch-assets", "--dest", str(tmp_path)]) == 2
    assert "already exists; remove it first" in one_error_line(capsys)
    assert (model / "mine.obj").read_text() == "the user's own copy"


# The general rule, by property: every command and output option pointed at every kind of path
# in a tree of the user's files changes nothing but what it was asked to write.
OUTPUT_OPTIONS = [
    (["process", "clip.mp4", "--max-frames", "2", "-o"], ".mp4"),
    (["process", "clip.mp4", "--max-frames", "2", "-o", "fresh.mp4", "--report"], ".json"),
    (["landmarks", "clip.mp4", "--max-frames", "2", "--json"], ".json"),
    (["landmarks", "clip.mp4", "--max-frames", "2", "--json", "fresh.json", "--draw"], ".mp4"),
    (["photo", "face.png", "-o"], ".png"),
    (["photo", "face.png", "--json"], ".json"),
    (["photo", "face.png", "--mesh"], ".obj"),
    (["live", "--input", "clip.mp4", "-o"], ".mp4"),
    (["live", "--input", "clip.mp4", "--report"], ".json"),
    (["bench", "clip.mp4", "--frames", "2", "--size", "64x48", "--json"], ".json"),
]
TARGETS = [".", "..", "clip.mp4", "face.png", "sub/../clip.mp4", "./face.png", "soft.mp4", "hard.mp4", "sub",
           "sub/data.bin", "notes.txt", "empty", "fresh", "new_folder", "loop"]


def _user_tree(root: Path) -> Path:
    tree = root / "tree"
    (tree / "sub").mkdir(parents=True)
    (tree / "empty").mkdir()
    write_h264(tree / "clip.mp4", synthetic_frames(4, (64, 48)))
    cv2.imwrite(str(tree / "face.png"), synthetic_frames(1, (64, 48))[0])
    (tree / "notes.txt").write_text("notes\n")
    (tree / "sub" / "data.bin").write_bytes(os.urandom(128))
    os.symlink("clip.mp4", tree / "soft.mp4")
    os.link(tree / "clip.mp4", tree / "hard.mp4")
    os.symlink("loop", tree / "loop")
    (root / "beside.txt").write_text("a file beside the tree\n")
    return tree


OUTPUT_FLAGS = {"-o", "--report", "--json", "--draw", "--mesh"}


def _asked_outputs(arguments: list[str], tree: Path, root: Path) -> set[str]:
    """The entries of ``root`` the command was asked to write (a link's target where a name is a link)."""
    names = [arguments[index + 1] for index, flag in enumerate(arguments[:-1]) if flag in OUTPUT_FLAGS]
    mesh = Path(arguments[arguments.index("--mesh") + 1]) if "--mesh" in arguments else None
    if mesh is not None and mesh.suffix == ".obj":
        names += [str(mesh.with_name(f"{mesh.stem}_texture.png")), str(mesh.with_name(f"{mesh.stem}.mtl"))]
    return {os.path.relpath(os.path.realpath(tree / name), os.path.realpath(root)) for name in names}


@pytest.mark.parametrize("target", TARGETS)
@pytest.mark.parametrize("command, suffix", OUTPUT_OPTIONS, ids=[" ".join(c[:1] + c[-1:]) for c, _ in OUTPUT_OPTIONS])
def test_nothing_but_the_outputs_asked_for_changes(tmp_path, command, suffix, target, face_model_available):
    tree = _user_tree(tmp_path)
    arguments = [*command, target + suffix if target == "fresh" else target]
    before = checksums(tmp_path)
    code = run(arguments, cwd=tree)
    after = checksums(tmp_path)
    assert code in (0, 2), arguments
    asked = _asked_outputs(arguments, tree, tmp_path)
    changed = {key for key in set(before) | set(after) if before.get(key) != after.get(key)}
    unasked = {key for key in changed if not any(key == name or key.startswith(name + "/") for name in asked)}
    assert not unasked, (arguments, unasked)
    if code == 2:
        assert not changed, (arguments, changed)
    assert not [key for key in after if ".part" in key or ".replaced." in key], arguments


def test_a_cache_on_a_full_disk_is_warned_about_and_left_clean(tmp_path, full_disk, face_model_available):
    clip = write_h264(tmp_path / "clip.mp4", synthetic_frames(2, (64, 48)))
    environment = os.environ | {"STREAM_CARI_CACHE": str(full_disk / "cache")}
    finished = subprocess.run([sys.executable, "-m", "stream_cari", "landmarks", str(clip), "--json",
                               str(tmp_path / "out.json")], env=environment, capture_output=True, text=True,
                              timeout=300)
    assert finished.returncode == 0, finished.stderr
    assert "could not cache the face model" in finished.stderr and "Traceback" not in finished.stderr
    assert json.loads((tmp_path / "out.json").read_text())["frames"]
    assert [p.name for p in full_disk.rglob("*") if p.is_file()] == ["filler"]


def test_an_output_that_is_a_link_is_written_through_to_its_target(tmp_path, face_model_available):
    clip = write_h264(tmp_path / "clip.mp4", synthetic_frames(2, (64, 48)))
    (tmp_path / "reports").mkdir()
    target = tmp_path / "reports" / "latest.json"
    target.write_text("{}")
    os.symlink(target, tmp_path / "report.json")
    assert main(["landmarks", str(clip), "--json", str(tmp_path / "report.json")]) == 0
    assert (tmp_path / "report.json").is_symlink() and len(json.loads(target.read_text())["frames"]) == 2
    assert sorted(p.name for p in (tmp_path / "reports").iterdir()) == ["latest.json"]


def test_the_pictures_of_a_folder_input_are_inputs(user_folder, capsys):
    pictures = user_folder / "pictures"
    pictures.mkdir()
    cv2.imwrite(str(pictures / "001.png"), synthetic_frames(1, (64, 48))[0])
    before = checksums(user_folder)
    for command in (["process", "pictures", "-o", "out.mp4", "--report", "pictures/001.png"],
                    ["landmarks", "pictures", "--json", "pictures/001.png"],
                    ["live", "--input", "pictures", "--report", "pictures/001.png"]):
        assert run(command, cwd=user_folder) == 2
        assert "output pictures/001.png (" in (line := one_error_line(capsys)) and "is the input itself" in line
    assert checksums(user_folder) == before


@pytest.mark.parametrize("record", ["[]", '"x"', "not json", '{"written_by": "stream-cari", "frames": 100000000000}',
                                    '{"written_by": "stream-cari", "frames": true}'])
def test_a_strange_frame_folder_record_makes_the_folder_the_users(tmp_path, capsys, record):
    folder = tmp_path / "d"
    folder.mkdir()
    (folder / FRAME_FOLDER_RECORD).write_text(record)
    (folder / "x").write_text("mine")
    assert frame_folder_frames(folder) is None
    clip = write_h264(tmp_path / "clip.mp4", synthetic_frames(2, (64, 48)))
    assert main(["process", str(clip), "-o", str(folder), "--replace"]) == 2
    assert "stream-cari did not write" in one_error_line(capsys)
    assert (folder / "x").read_text() == "mine"


def test_outputs_with_the_longest_names_can_be_written(tmp_path, face_model_available):
    clip = write_h264(tmp_path / "clip.mp4", synthetic_frames(2, (64, 48)))
    name = "n" * 246
    assert main(["process", str(clip), "-o", str(tmp_path / f"{name}.mp4"), "--report",
                 str(tmp_path / f"{name}.json")]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["clip.mp4", f"{name}.mp4", f"{name}.json"])


def test_argument_errors_are_one_line(capsys):
    assert run(["process", "x.mp4", "-o", "new.mp4/"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "ends in a slash" in lines[0] and "--help" in lines[0]
