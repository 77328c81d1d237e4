"""Sinks: video with its sound, pictures, frame folders, the JSON list, the writer thread; nothing half-written left."""

import json
import os
import shutil
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from media import DiskFillingUp, frame_times_s, read_back, synthetic_frames, top_level_atoms, write_wav
from stream_cari.errors import OutputError
from stream_cari.io.atomic import frame_folder_frames
from stream_cari.io.background_sink import BACKGROUND_QUEUE_FRAMES, BackgroundSink
from stream_cari.io.json_list import JsonListFile
from stream_cari.io.sinks import open_sink
from stream_cari.io.sources import open_source
from stream_cari.io.video_sink import VideoFileSink


def test_video_written_and_read_back_keeps_count_size_and_audio(tmp_path):
    wav = write_wav(tmp_path / "tone.wav", 1.0)
    frames = synthetic_frames(25, (64, 48))
    out = tmp_path / "out.mp4"
    with VideoFileSink(out, (64, 48), 25.0, audio_from=wav) as sink:
        for frame in frames:
            sink.write(frame)
    info = read_back(out)
    assert info == {"frames": 25, "size": (64, 48), "audio": ["aac"]}
    assert frame_times_s(out) == pytest.approx([index / 25 for index in range(25)], abs=1e-4)
    with open_source(out) as source:
        decoded = list(source)
    assert [f.index for f in decoded] == list(range(25))
    times = [f.timestamp_s for f in decoded]
    assert times == sorted(times) and times[1] == pytest.approx(1 / 25)
    assert abs(int(decoded[10].image[40, 60, 1]) - (10 * 37) % 256) <= 3


@pytest.mark.parametrize("suffix", [".mp4", ".mov"])
def test_mp4_and_mov_have_their_index_before_the_frames_for_the_web(tmp_path, suffix):
    out = tmp_path / f"out{suffix}"
    with VideoFileSink(out, (64, 48), 25.0, audio_from=write_wav(tmp_path / "tone.wav", 1.0)) as sink:
        for frame in synthetic_frames(30, (64, 48)):
            sink.write(frame)
    atoms = top_level_atoms(out)
    assert atoms[0] == "ftyp" and "moov" in atoms and "mdat" in atoms, atoms
    assert atoms.index("moov") < atoms.index("mdat"), atoms
    assert read_back(out)["frames"] == 30


def test_audio_stream_is_copied_without_reencoding(tmp_path):
    wav = write_wav(tmp_path / "tone.wav", 1.0)
    first = tmp_path / "first.mp4"
    with VideoFileSink(first, (32, 32), 10.0, audio_from=wav) as sink:
        for frame in synthetic_frames(10, (32, 32)):
            sink.write(frame)
    second = tmp_path / "second.mp4"
    with VideoFileSink(second, (32, 32), 10.0, audio_from=first) as sink:
        for frame in synthetic_frames(10, (32, 32)):
            sink.write(frame)
    assert read_back(second)["audio"] == ["aac"]


def test_sound_that_cannot_be_read_is_an_output_error_naming_it_and_leaves_nothing(tmp_path):
    # The sound's input is opened at the first frame (on a BackgroundSink's own thread).
    gone = tmp_path / "gone.wav"
    out = tmp_path / "out.mp4"
    sink = VideoFileSink(out, (32, 32), 10.0, audio_from=gone)
    with pytest.raises(OutputError, match=f"cannot read the sound of {gone}"):
        sink.write(synthetic_frames(1, (32, 32))[0])
    sink.abort()
    assert list(tmp_path.iterdir()) == []


def test_mp3_sound_is_copied_though_its_decoder_has_another_name(tmp_path):
    # FFmpeg reads mp3 with its "mp3float" decoder; the copy is decided by the codec, not that name.
    try:
        av.codec.Codec("libmp3lame", "w")
    except av.FFmpegError:
        pytest.skip("this FFmpeg has no MP3 encoder to make the input")
    source = tmp_path / "with_mp3.mkv"
    with av.open(str(source), "w") as container:
        stream = container.add_stream("libmp3lame", rate=16000, layout="mono")
        samples = np.zeros((1, 16000), np.int16)
        frame = av.AudioFrame.from_ndarray(samples, format="s16", layout="mono")
        frame.sample_rate = 16000
        for packet in [*stream.encode(frame), *stream.encode(None)]:
            container.mux(packet)
    with av.open(str(source)) as container:
        source_packets = [bytes(packet) for packet in container.demux(audio=0) if packet.size]
    out = tmp_path / "out.mp4"
    with VideoFileSink(out, (32, 32), 10.0, audio_from=source) as sink:
        for frame in synthetic_frames(10, (32, 32)):
            sink.write(frame)
    with av.open(str(out)) as container:
        assert container.streams.audio[0].codec_context.codec.id == av.codec.Codec("mp3", "r").id
        assert [bytes(packet) for packet in container.demux(audio=0) if packet.size] == source_packets


def test_odd_sizes_are_padded_to_even(tmp_path):
    out = tmp_path / "odd.mp4"
    with VideoFileSink(out, (33, 17), 10.0) as sink:
        for frame in synthetic_frames(3, (33, 17)):
            sink.write(frame)
    assert read_back(out) == {"frames": 3, "size": (34, 18), "audio": []}


@pytest.mark.parametrize(("cores", "threads"), [(1, 1), (2, 1), (8, 6)])
def test_the_encoder_gets_the_cores_the_pipeline_leaves(tmp_path, monkeypatch, cores, threads):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)), raising=False)
    with VideoFileSink(tmp_path / "out.mp4", (64, 48), 10.0) as sink:
        for frame in synthetic_frames(2, (64, 48)):
            sink.write(frame)
        assert sink._video.codec_context.thread_count == threads
    assert read_back(tmp_path / "out.mp4")["frames"] == 2


def test_each_frame_is_encoded_and_in_the_file_when_its_write_ends(tmp_path):
    # No frame held back by the encoder: what the bench's arrival_to_written times is the frame encoded.
    with VideoFileSink(tmp_path / "out.mp4", (64, 48), 10.0) as sink:
        sink._container = DiskFillingUp(sink._container, packets_that_fit=100)
        for written, frame in enumerate(synthetic_frames(5, (64, 48)), start=1):
            sink.write(frame)
            assert sink._container.packets == written
    assert read_back(tmp_path / "out.mp4")["frames"] == 5


def test_failure_inside_the_block_leaves_nothing(tmp_path):
    out = tmp_path / "broken.mp4"
    with pytest.raises(RuntimeError):
        with VideoFileSink(out, (32, 32), 10.0) as sink:
            sink.write(synthetic_frames(1, (32, 32))[0])
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_wrong_frame_is_rejected_by_the_sink(tmp_path):
    with VideoFileSink(tmp_path / "x.mp4", (32, 32), 10.0) as sink:
        with pytest.raises(ValueError, match="32x32"):
            sink.write(np.zeros((16, 16, 3), np.uint8))
        with pytest.raises(ValueError, match="timestamp_s must be a finite number of seconds, got nan"):
            sink.write(np.zeros((32, 32, 3), np.uint8), float("nan"))
        sink.abort()
    assert list(tmp_path.iterdir()) == []


def test_a_json_list_written_item_by_item_reads_as_the_whole_object_would(tmp_path):
    head, items = {"input": "clip.mp4", "fps": 25.0}, [{"index": index, "faces": []} for index in range(3)]
    out = tmp_path / "frames.json"
    with JsonListFile(out, head, "frames") as records:
        for item in items:
            records.write(item)
        assert not out.exists(), "under a temporary name until complete"
    assert out.read_text() == json.dumps(head | {"frames": items}) and records.frames_written == 3
    with JsonListFile(tmp_path / "empty.json", {}, "frames"):
        pass
    assert json.loads((tmp_path / "empty.json").read_text()) == {"frames": []}


def test_a_json_list_abandoned_midway_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError), JsonListFile(tmp_path / "frames.json", {"fps": 25.0}, "frames") as records:
        records.write({"index": 0})
        raise RuntimeError("the job failed")
    assert list(tmp_path.iterdir()) == []


def test_a_publication_drops_every_output_though_one_cannot_be_dropped(tmp_path):
    from stream_cari.io.atomic import AtomicOutput, Publication

    class Stuck(AtomicOutput):
        def _abort_writer(self) -> None:
            raise OSError("the writer would not close")

    with pytest.raises(OSError, match="would not close"):
        with Publication() as outputs:
            outputs.add(Stuck(tmp_path / "first.bin"))
            outputs.add(JsonListFile(tmp_path / "second.json", {}, "frames"))
            raise RuntimeError("the job failed")
    assert list(tmp_path.iterdir()) == []


def test_background_sink_writes_every_frame_in_order(tmp_path):
    frames = synthetic_frames(3 * BACKGROUND_QUEUE_FRAMES, (64, 48))
    out = tmp_path / "background.mp4"
    with BackgroundSink(VideoFileSink(out, (64, 48), 25.0)) as sink:
        for frame in frames:
            sink.write(frame)
        with pytest.raises(ValueError, match="64x48"):
            sink.write(np.zeros((16, 16, 3), np.uint8))
    assert len(sink.write_ms) == len(frames) and sink.frames_written == len(frames)
    with open_source(out) as source:
        decoded = list(source)
    assert len(decoded) == len(frames)
    for index, frame in enumerate(decoded):
        assert abs(int(frame.image[40, 60, 1]) - (index * 37) % 256) <= 3, f"frame {index} out of order"


@pytest.mark.parametrize("in_background", [False, True])
def test_frames_are_shown_at_their_timestamps_after_the_first_and_none_is_lost(tmp_path, in_background):
    # A variable rate, then a repeated stamp: that frame is kept, one 90 kHz tick later.
    stamps = [2.0, 2.04, 2.1, 2.1, 2.5, 2.533]
    out = tmp_path / "timed.mp4"
    sink = VideoFileSink(out, (32, 32), 25.0)
    with BackgroundSink(sink) if in_background else sink as writer:
        for frame, stamp in zip(synthetic_frames(len(stamps), (32, 32)), stamps):
            writer.write(frame, stamp)
    assert frame_times_s(out) == pytest.approx([0.0, 0.04, 0.1, 0.1 + 1 / 90000, 0.5, 0.533], abs=1e-6)


def first_sound_s(path: Path) -> float:
    """When a file's first audio packet is played, seconds."""
    with av.open(str(path)) as container:
        packet = next(packet for packet in container.demux(audio=0) if packet.pts is not None)
        return float(packet.pts * packet.time_base)


def two_seconds_of_sound(folder: Path, audio_kind: str) -> Path:
    """A file with two seconds of sound that a video sink re-encodes (PCM) or copies (AAC)."""
    sound = write_wav(folder / "tone.wav", 2.0)
    if audio_kind == "re-encoded":
        return sound
    with VideoFileSink(folder / "with_aac.mp4", (32, 32), 10.0, audio_from=sound) as sink:
        for frame in synthetic_frames(20, (32, 32)):
            sink.write(frame)
    return sink.path


@pytest.mark.parametrize("audio_kind", ["re-encoded", "copied"])
def test_the_sound_moves_with_the_first_frame(tmp_path, audio_kind):
    # The input's first frame came 0.5 s into it: the output shows it at 0, so its sound must come
    # 0.5 s earlier than where a first frame at 0 leaves it, for PCM (re-encoded) and AAC (copied).
    sound = two_seconds_of_sound(tmp_path, audio_kind)
    outputs = {}
    for start_s in (0.0, 0.5):
        outputs[start_s] = tmp_path / f"start_{start_s}.mp4"
        with VideoFileSink(outputs[start_s], (32, 32), 10.0, audio_from=sound) as sink:
            for index, frame in enumerate(synthetic_frames(10, (32, 32))):
                sink.write(frame, start_s + index / 10)
        assert frame_times_s(outputs[start_s])[0] == pytest.approx(0.0)
    assert first_sound_s(outputs[0.5]) == pytest.approx(first_sound_s(outputs[0.0]) - 0.5, abs=0.002)


def sound_span_s(path: Path) -> float:
    """From the first audio packet's start to the last one's end, seconds."""
    with av.open(str(path)) as container:
        packets = [packet for packet in container.demux(audio=0) if packet.pts is not None]
    return float((packets[-1].pts + packets[-1].duration - packets[0].pts) * packets[0].time_base)


@pytest.mark.parametrize("audio_kind", ["re-encoded", "copied"])
def test_the_sound_can_end_with_the_last_frame(tmp_path, audio_kind):
    # Two seconds of sound, one second of frames: all of it, or up to the last frame's end.
    sound = two_seconds_of_sound(tmp_path, audio_kind)
    spans = {}
    for ends_with_picture in (False, True):
        out = tmp_path / f"cut_{ends_with_picture}.mp4"
        with VideoFileSink(out, (32, 32), 10.0, audio_from=sound, sound_ends_with_picture=ends_with_picture) as sink:
            for index, frame in enumerate(synthetic_frames(10, (32, 32))):
                sink.write(frame, index / 10)
        spans[ends_with_picture] = sound_span_s(out)
    aac_packet_s = 1024 / 16000
    assert spans[False] > 2.0 - aac_packet_s
    assert 1.0 - aac_packet_s < spans[True] <= 1.0 + 2 * aac_packet_s


def test_an_interrupt_while_a_sink_opens_leaves_no_temporary_file(tmp_path, monkeypatch):
    # Ctrl-C or SIGTERM can land after the temporary file is made and before anyone holds the sink.
    import threading

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(av, "open", interrupted)
        with pytest.raises(KeyboardInterrupt):
            open_sink(tmp_path / "out.mp4", (64, 48), 25.0)
    with monkeypatch.context() as patch:
        patch.setattr(json, "dumps", interrupted)
        with pytest.raises(KeyboardInterrupt):
            JsonListFile(tmp_path / "out.json", {"input": "x"}, "frames")
    sink = open_sink(tmp_path / "kept.mp4", (64, 48), 25.0)
    with monkeypatch.context() as patch:
        patch.setattr(threading.Thread, "start", interrupted)
        with pytest.raises(KeyboardInterrupt):
            BackgroundSink(sink)
    assert list(tmp_path.iterdir()) == [], "the wrapped sink was dropped with the writer that never started"


def test_background_sink_abort_and_writer_errors_leave_nothing(tmp_path):
    out = tmp_path / "dropped.mp4"
    sink = BackgroundSink(VideoFileSink(out, (32, 32), 10.0))
    for frame in synthetic_frames(5, (32, 32)):
        sink.write(frame)
    sink.abort()
    assert list(tmp_path.iterdir()) == []
    # A writer that fails (its folder removed under it): close() raises its error and nothing is left.
    sink = BackgroundSink(open_sink(tmp_path / "frames", (32, 32), 10.0))
    shutil.rmtree(sink.sink.temp_path)
    for frame in synthetic_frames(3, (32, 32)):
        sink.write(frame)
    with pytest.raises(OutputError, match="could not write frame_000000.png"):
        sink.close()
    assert list(tmp_path.iterdir()) == []


def test_png_sequence_and_single_image(tmp_path):
    frames = synthetic_frames(3, (20, 10))
    with open_sink(tmp_path / "frames", (20, 10), 10.0) as sink:
        for frame in frames:
            sink.write(frame)
    # The frames, and the record that marks the folder as stream-cari's own.
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        ".stream-cari-frames.json", "frame_000000.png", "frame_000001.png", "frame_000002.png"]
    assert frame_folder_frames(tmp_path / "frames") == 3
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "frames" / "frame_000002.png")), frames[2])
    with open_sink(tmp_path / "one.png", (20, 10), 10.0, single_frame=True) as sink:
        sink.write(frames[1])
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "one.png")), frames[1])
    with pytest.raises(OutputError, match="single image"):
        open_sink(tmp_path / "two.png", (20, 10), 10.0, single_frame=False)


def test_unwritable_or_missing_output_folder(tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        open_sink(tmp_path / "nope" / "x.mp4", (16, 16), 10.0)
    with pytest.raises(OutputError, match="unknown suffix"):
        open_sink(tmp_path / "x.avi2", (16, 16), 10.0)
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(OutputError, match="not writable"):
            open_sink(locked / "x.mp4", (16, 16), 10.0)
