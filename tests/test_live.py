"""Live mode: the one-frame slot, a file standing in for a camera, errors inside frames."""

import json

import numpy as np
import pytest

from media import read_back
from stream_cari.cli import main
from stream_cari.live import FrameSlot, run_live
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


def test_realtime_file_run_counts_add_up_and_the_recording_is_valid(tmp_path, astronaut_clip, face_model_available):
    record, report_path = tmp_path / "live.mp4", tmp_path / "live.json"
    assert main(["live", "--input", str(astronaut_clip), "--realtime", "--max-frames", "40", "-o", str(record),
                 "--report", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["frames_processed"] == 40 and report["frame_errors"] == 0
    accounted = report["frames_processed"] + report["frames_dropped"] + report["frame_errors"]
    assert report["frames_captured"] - accounted in (0, 1)
    assert 0 < report["capture_to_output"]["median_ms"] <= report["capture_to_output"]["p95_ms"]
    assert read_back(record)["frames"] == 40


def test_an_exception_inside_a_frame_is_counted_and_the_loop_goes_on(monkeypatch, astronaut_clip, caplog,
                                                                       face_model_available):
    from stream_cari.pipeline import Pipeline

    original, calls = Pipeline.process, []

    def flaky(self, frame):
        calls.append(frame.index)
        if len(calls) == 3:
            raise RuntimeError("injected failure")
        return original(self, frame)

    monkeypatch.setattr(Pipeline, "process", flaky)
    report = run_live(astronaut_clip, realtime=True, max_frames=10)
    assert report.frame_errors == 1 and report.frames_processed == 10
    assert "injected failure" in caplog.text and "Traceback" in caplog.text


def test_a_missing_camera_is_one_line_and_exit_2(capsys):
    assert main(["live", "--camera", "97"]) == 2
    assert "camera 97: cannot be opened" in capsys.readouterr().err


@pytest.mark.parametrize("flags", [["--strength", "-2"], ["--mode", "hologram"]])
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
