"""Live mode: the one-frame slot, a file standing in for a camera, errors inside frames."""

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import av
import numpy as np
import pytest

from media import fill_the_disk_of_every_video_output, frame_times_s, read_back, synthetic_frames, write_h264
from stream_cari.cli import main
from stream_cari.errors import InputError, OutputError
from stream_cari.io.capture import CaptureThread, FrameSlot
from stream_cari.io.source_base import SourceBase
from stream_cari.io.sources import open_source
from stream_cari.live import run_live
from stream_cari.types import Frame


def frame(index):
    return Frame(np.zeros((2, 2, 3), np.uint8), index, index / 30)


def test_slot_keeps_the_newest_and_counts_the_dropped():
    slot = FrameSlot()
    for index in range(3):
        slot.put(frame(index), float(index))
    taken, captured_at = slot.take()
    assert taken.index == 2 and captured_at == 2.0
    assert slot.captured == 3 and slot.dropped == 2
    slot.end("the input ended")
    assert slot.take(timeout_s=0.01) is None and slot.ended == "the input ended"


def test_slot_gives_a_pending_frame_before_reporting_the_end():
    slot = FrameSlot()
    slot.put(frame(7), 1.0)
    slot.end("stopped")
    assert slot.take()[0].index == 7 and slot.take() is None


def test_a_stop_ends_the_wait_for_a_camera_that_delivers_nothing():
    slot, stop = FrameSlot(), threading.Event()
    stop.set()
    assert slot.take(stop, timeout_s=0.01) is None and slot.ended is None


def _started_job(arguments: list[str], folder: Path) -> subprocess.Popen:
    """``stream-cari ARGUMENTS`` in a process of its own, once something is written into its output's
    temporary file in ``folder`` (a frame went through the pipeline into the encoder), however long this
    machine takes for that."""
    job = subprocess.Popen([sys.executable, "-m", "stream_cari", *arguments], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)

    def ready() -> bool:
        sizes = []
        for path in folder.glob(".*"):
            try:
                sizes.append(path.stat().st_size if path.is_file() else 0)
            except FileNotFoundError:  # published or removed meanwhile
                pass
        return any(sizes)

    deadline = time.monotonic() + 120
    while not ready() and job.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    return job


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_live_run_stopped_by_a_signal_keeps_its_recording(tmp_path, astronaut_clip, face_model_available, signum):
    record, report = tmp_path / "call.mp4", tmp_path / "call.json"
    job = _started_job(["live", "--input", str(astronaut_clip), "--realtime", "--loop", "-o", str(record),
                        "--report", str(report)], tmp_path)
    job.send_signal(signum)
    out, err = job.communicate(timeout=60)
    assert job.returncode == 0, err
    assert "stopping" in err and out.strip().endswith("; stopped")
    # However many frames this machine got through before the signal: all of them, in a valid file.
    processed = json.loads(report.read_text())["frames_processed"]
    assert read_back(record)["frames"] == processed >= 1 and sorted(tmp_path.iterdir()) == [report, record]


def test_a_file_job_ended_by_sigterm_leaves_nothing(tmp_path, astronaut_clip, face_model_available):
    # Signalled once its first frames are written, long before its 150: the job is still running (it
    # exits 0 once done).
    job = _started_job(["process", str(astronaut_clip), "-o", str(tmp_path / "out.mp4")], tmp_path)
    job.send_signal(signal.SIGTERM)
    _, err = job.communicate(timeout=60)
    assert job.returncode == 130 and "interrupted" in err, err
    assert list(tmp_path.iterdir()) == []


def test_realtime_file_run_counts_add_up_and_the_recording_is_valid(tmp_path, astronaut_clip, face_model_available):
    record, report_path = tmp_path / "live.mp4", tmp_path / "live.json"
    assert main(["live", "--input", str(astronaut_clip), "--realtime", "--max-frames", "40", "-o", str(record),
                 "--report", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    # Paced at the clip's 30 fps, a slower machine drops frames and may reach the clip's end before 40:
    # what holds on any machine is that every frame captured is accounted for, and every one processed recorded.
    processed = report["frames_processed"]
    assert 1 <= processed <= 40 and report["frame_errors"] == 0
    accounted = report["frames_processed"] + report["frames_dropped"] + report["frame_errors"]
    assert report["frames_captured"] - accounted in (0, 1)
    for latency in (report["arrival_to_output"], report["arrival_to_written"]):
        assert 0 < latency["median_ms"] <= latency["p95_ms"]
    assert read_back(record)["frames"] == processed


def test_a_file_not_paced_like_a_camera_has_every_frame_processed(astronaut_clip, face_model_available):
    # Without --realtime a file is no camera: each frame waits until the last one was taken.
    report = run_live(astronaut_clip)
    assert report.frames_processed == report.frames_captured == len(frame_times_s(astronaut_clip))
    assert report.frames_dropped == 0 and report.ended_because == "the input ended"
    assert report.summary()["arrival_to_written"] == {}  # nothing recorded


def test_a_file_shown_to_others_without_realtime_is_warned_of(astronaut_clip, face_model_available, capsys):
    assert main(["live", "--input", str(astronaut_clip), "--preview", "127.0.0.1:0", "--max-frames", "2"]) == 0
    assert "add --realtime to play it at its own rate" in capsys.readouterr().err
    assert main(["live", "--input", str(astronaut_clip), "--realtime", "--preview", "127.0.0.1:0",
                 "--max-frames", "2"]) == 0
    assert "--realtime" not in capsys.readouterr().err


def test_a_capture_waiting_to_hand_over_a_frame_drops_none_and_stops_when_asked(astronaut_clip):
    slot = FrameSlot()
    capture = CaptureThread(open_source(astronaut_clip), slot, realtime=False, every_frame=True)
    capture.start()
    assert slot.take(timeout_s=5.0) is not None
    deadline = time.monotonic() + 5.0
    while slot.captured < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)  # long enough to decode many more frames: the third waits for the second's taking
    assert slot.captured == 2 and slot.dropped == 0
    capture.stopping.set()
    capture.join(2.0)
    assert not capture.is_alive() and slot.ended == "stopped"


def test_a_recording_of_a_file_keeps_its_sound_up_to_the_last_frame_unless_looped(tmp_path, astronaut_clip,
                                                                                   face_model_available):
    record = tmp_path / "with_sound.mp4"
    run_live(astronaut_clip, realtime=True, max_frames=30, record_path=record)
    assert read_back(record)["audio"] == ["aac"] and read_back(astronaut_clip)["audio"] == ["aac"]
    with av.open(str(record)) as container:
        sound = [packet for packet in container.demux(audio=0) if packet.pts is not None]
        sound_end_s = float((sound[-1].pts + sound[-1].duration) * sound[-1].time_base)
    pictures_end_s = frame_times_s(record)[-1] + 1 / 30
    assert abs(sound_end_s - pictures_end_s) < 0.1
    looped = tmp_path / "looped.mp4"
    run_live(astronaut_clip, loop=True, max_frames=160, record_path=looped)
    assert read_back(looped)["audio"] == []


def test_an_exception_inside_a_frame_is_counted_and_the_loop_goes_on(monkeypatch, astronaut_clip, caplog, tmp_path,
                                                                       face_model_available):
    from stream_cari.pipeline import Pipeline

    original, calls = Pipeline._front, []

    def flaky(self, frame):
        calls.append(frame.index)
        if len(calls) == 3:
            raise RuntimeError("injected failure")
        return original(self, frame)

    monkeypatch.setattr(Pipeline, "_front", flaky)
    record = tmp_path / "gap.mp4"
    report = run_live(astronaut_clip, realtime=True, max_frames=10, record_path=record)
    # Every frame taken was processed but the failed one (a machine slower than the clip may see it end first).
    assert report.frame_errors == 1 and report.frames_processed == len(calls) - 1 <= 10
    assert "injected failure" in caplog.text and "Traceback" in caplog.text
    # The recording keeps real time: where the failed frame (or one dropped as stale) was, a gap.
    processed = [index for index in calls if index != calls[2]]
    clip_times = frame_times_s(astronaut_clip)
    expected = [clip_times[index] - clip_times[processed[0]] for index in processed]
    assert frame_times_s(record) == pytest.approx(expected, abs=1e-4)


def test_a_full_disk_ends_a_looped_recording_at_once_and_leaves_nothing(tmp_path, astronaut_clip, monkeypatch,
                                                                      caplog, face_model_available):
    # Looped, the run has no end of its own: each frame after the disk filled would fail the same way
    # (the stop only bounds the test should it not end).
    fill_the_disk_of_every_video_output(monkeypatch)
    stop = threading.Event()
    deadline = threading.Timer(30.0, stop.set)
    deadline.start()
    try:
        with pytest.raises(OutputError, match="No space left on device"):
            run_live(astronaut_clip, loop=True, record_path=tmp_path / "call.mp4", stop=stop)
    finally:
        deadline.cancel()
    assert not stop.is_set() and "a frame failed" not in caplog.text
    assert list(tmp_path.iterdir()) == []


def test_a_missing_camera_is_one_line_and_exit_2(capsys):
    assert main(["live", "--camera", "97"]) == 2
    assert "camera 97: cannot be opened" in capsys.readouterr().err


def test_loop_runs_a_file_past_its_end_with_one_monotonic_clock(tmp_path, astronaut_clip, face_model_available):
    record = tmp_path / "looped.mp4"
    report = run_live(astronaut_clip, loop=True, max_frames=170, record_path=record)
    assert report.frames_processed == 170 and report.reopened >= 1 and report.frame_errors == 0
    assert read_back(record)["frames"] == 170


class UnpluggedCamera(SourceBase):
    """Real frames of a recording, then the device fails, as an unplugged USB camera does.

    There is no camera on the test machines: this stands in for the device
    only, so the capture thread's own retry logic is what runs.
    """

    is_camera = True

    def __init__(self, frames: list[Frame], failure: Exception) -> None:
        self.frames, self.failure = frames, failure
        self.path, self.fps, self.closed = "camera:0", 30.0, False

    def __iter__(self):
        yield from self.frames
        raise self.failure

    def close(self) -> None:
        self.closed = True


def _recording_frames(clip, count):
    from stream_cari.io.sources import open_source

    with open_source(clip) as source:
        return [frame for _, frame in zip(range(count), source)]


def _drain(slot):
    frames = []
    while (item := slot.take(timeout_s=5.0)) is not None:
        frames.append(item[0])
    return frames


def test_a_lost_camera_is_reopened_as_configured_then_the_run_ends(astronaut_clip):
    frames = _recording_frames(astronaut_clip, 3)
    opened = []

    def reopen():
        if len(opened) == 2:
            raise InputError("camera 0: cannot be opened (no such device, or it is busy)")
        opened.append(UnpluggedCamera(frames, OSError("device unplugged")))
        return opened[-1]

    slot = FrameSlot()
    first = UnpluggedCamera(frames, OSError("device unplugged"))
    capture = CaptureThread(first, slot, realtime=True, reopen=reopen, retries=2, retry_delay_s=0.01)
    capture.start()
    taken = []
    while (item := slot.take(timeout_s=5.0)) is not None:
        taken.append(item[0])
        time.sleep(0.05)  # slower than capture would drop frames; realtime pacing keeps up here
    capture.join(5.0)
    # Each reopening delivered frames, so retries start over: both reopenings, then the failed open.
    assert capture.reopened == 2 and first.closed and all(source.closed for source in opened)
    assert "cannot be opened" in slot.ended and "gave up after 2 retries" in slot.ended
    indices = [frame.index for frame in taken]
    stamps = [frame.timestamp_s for frame in taken]
    assert indices == sorted(indices) and len(set(indices)) == len(indices)
    assert all(later > earlier for earlier, later in zip(stamps, stamps[1:]))
    assert slot.captured == 9


@pytest.mark.parametrize("suffix, rewinds", [(".mp4", True), (".h264", False)])
def test_a_looped_video_is_rewound_and_one_that_cannot_seek_is_opened_again(tmp_path, suffix, rewinds):
    # Rewinding spares FFmpeg's decoding threads a new start each pass; raw H.264 cannot seek.
    images = synthetic_frames(5, (64, 48))
    clip = write_h264(tmp_path / f"clip{suffix}", images, fps=50)
    opened = []

    def reopen():
        opened.append(open_source(clip))
        return opened[-1]

    slot = FrameSlot()
    capture = CaptureThread(open_source(clip), slot, realtime=True, reopen=reopen, loop=True)
    capture.start()
    taken = []
    while len(taken) < 13 and (item := slot.take(timeout_s=5.0)) is not None:
        taken.append(item[0])
    capture.stopping.set()
    capture.join(5.0)
    assert capture.reopened >= 2 and (opened == []) == rewinds
    # Indices and times run on across the passes (a frame the test was too slow for is dropped).
    for earlier, later in zip(taken, taken[1:]):
        assert later.index > earlier.index and later.timestamp_s > earlier.timestamp_s
    assert taken[-1].index >= 12
    with open_source(clip) as source:
        decoded = [frame.image for frame in source]
    assert all(np.array_equal(frame.image, decoded[frame.index % 5]) for frame in taken)


class EmptyPass(SourceBase):
    """A file that opens and then gives no frame (every real one that opens gives one: this stands in
    for the input only, so the capture thread's own loop is what runs)."""

    def __init__(self) -> None:
        self.path, self.fps, self.closed = "clip.mp4", 25.0, False

    def __iter__(self):
        return iter(())

    def close(self) -> None:
        self.closed = True


def test_looping_an_input_that_gives_no_frame_ends_instead_of_spinning():
    slot = FrameSlot()
    capture = CaptureThread(EmptyPass(), slot, realtime=True, reopen=EmptyPass, loop=True)
    capture.start()
    capture.join(5.0)
    assert not capture.is_alive() and slot.ended == "the input ended" and capture.reopened == 0


def test_without_retries_a_lost_camera_ends_the_run_saying_why(astronaut_clip):
    slot = FrameSlot()
    capture = CaptureThread(UnpluggedCamera(_recording_frames(astronaut_clip, 2), OSError("device unplugged")),
                            slot, realtime=False)
    capture.start()
    assert len(_drain(slot)) >= 1
    capture.join(5.0)
    assert slot.ended == "capture failed: device unplugged"


@pytest.mark.parametrize("flags", [["--strength", "-2"], ["--mode", "hologram"], ["--retry", "-1"],
                                   ["--preview", "http"], ["--preview", "70000"], ["--max-frames", "0"],
                                   ["--vc-fps", "0"]])
def test_live_rejects_bad_flags(flags):
    with pytest.raises(SystemExit) as exit_info:
        main(["live", "--input", "x.mp4", *flags])
    assert exit_info.value.code == 2


def test_virtual_camera_without_pyvirtualcam_names_the_extra(monkeypatch):
    import sys

    from stream_cari.errors import OutputError
    from stream_cari.io.virtualcam import VirtualCameraSink

    monkeypatch.setitem(sys.modules, "pyvirtualcam", None)
    with pytest.raises(OutputError, match=r"pip install 'stream-cari\[virtualcam\]'"):
        VirtualCameraSink((64, 48), 30.0)


def test_virtual_camera_without_a_backend_names_what_to_set_up():
    pytest.importorskip("pyvirtualcam", reason="the virtualcam extra is not installed")
    import glob

    from stream_cari.errors import OutputError
    from stream_cari.io.virtualcam import VirtualCameraSink

    if glob.glob("/dev/video*"):
        pytest.skip("a video device exists here; this checks the message when there is none")
    with pytest.raises(OutputError, match="v4l2loopback"):
        VirtualCameraSink((64, 48), 30.0)


def test_frames_captured_while_the_outputs_close_are_not_counted_as_dropped(astronaut_clip, face_model_available,
                                                                            monkeypatch):
    # The panel's server takes a while to close; the capture stops before the outputs close, so none of
    # the frames the clip (played as a camera, looped: it never ends first) goes on giving meanwhile is
    # captured, to be counted as dropped. However slow this machine: at most the one frame the capture
    # was pacing when told to stop.
    from stream_cari.io.preview import PreviewServer

    placed, closing = [], []
    place, close = FrameSlot._place, PreviewServer.close

    def placing(slot, frame, captured_at):
        placed.append(time.perf_counter())
        place(slot, frame, captured_at)

    def slow_close(server):
        closing.append(time.perf_counter())
        time.sleep(10 / 30)  # ten of the clip's frames
        close(server)

    monkeypatch.setattr(FrameSlot, "_place", placing)
    monkeypatch.setattr(PreviewServer, "close", slow_close)
    report = run_live(astronaut_clip, realtime=True, loop=True, preview=("127.0.0.1", 0), max_frames=5)
    assert report.frames_processed == 5 and report.frame_errors == 0
    assert closing and sum(at > closing[0] for at in placed) <= 1, report.summary()
    accounted = report.frames_processed + report.frames_dropped + report.frame_errors
    assert report.frames_captured == len(placed) and report.frames_captured - accounted in (0, 1), report.summary()
