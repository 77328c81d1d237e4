"""Every source and sink is what io/protocols.py declares, with its base's defaults where its input has none."""

import cv2
import numpy as np
import pytest

from media import synthetic_frames, write_h264
from stream_cari.errors import InputError
from stream_cari.io import camera_source
from stream_cari.io.background_sink import BackgroundSink
from stream_cari.io.camera_source import CameraSource
from stream_cari.io.image_sinks import ImageFileSink, PngSequenceSink
from stream_cari.io.image_sources import ImageFolderSource, ImageSource
from stream_cari.io.protocols import FrameSink, FrameSource, TimedFrameSink
from stream_cari.io.sinks import open_sink
from stream_cari.io.source_base import ResizedSource, SourceBase
from stream_cari.io.sources import open_source
from stream_cari.io.video_sink import VideoFileSink
from stream_cari.io.video_source import VideoFileSource

#: What each kind of source says of itself: (is_still, is_camera, can_rewind).
KINDS = {VideoFileSource: (False, False, True), ImageSource: (True, False, False),
         ImageFolderSource: (False, False, False), CameraSource: (False, True, False)}


class FakeCapture:
    """cv2.VideoCapture of a camera that delivers two frames: there is no camera on the test machines."""

    def __init__(self, index: int) -> None:
        self.frames = synthetic_frames(2, (32, 24))

    def isOpened(self) -> bool:
        return True

    def read(self):
        return (True, self.frames.pop(0)) if self.frames else (False, None)

    def get(self, prop: int) -> float:
        return 0.0

    def release(self) -> None:
        pass


@pytest.fixture
def inputs(tmp_path, monkeypatch):
    """One opened source of each kind, and the same scaled by a ResizedSource (the video's scales itself)."""
    images = synthetic_frames(3, (32, 24))
    clip = write_h264(tmp_path / "clip.mp4", images, fps=25)
    folder = tmp_path / "frames"
    folder.mkdir()
    for index, image in enumerate(images):
        cv2.imwrite(str(folder / f"{index:03d}.png"), image)
    monkeypatch.setattr(camera_source.cv2, "VideoCapture", FakeCapture)
    sources = [open_source(clip), open_source(folder / "000.png"), open_source(folder), open_source(camera=0)]
    yield sources
    for source in sources:
        source.close()


def test_every_source_is_a_frame_source_with_the_base_defaults_where_its_input_has_none(inputs):
    for source in inputs:
        assert isinstance(source, SourceBase) and isinstance(source, FrameSource), type(source)
        is_still, is_camera, can_rewind = KINDS[type(source)]
        assert (source.is_still, source.is_camera, source.can_rewind) == (is_still, is_camera, can_rewind)
        assert source.decode_error is None and source.frames_skipped == 0
        assert source.first_decode_s >= 0.0 and source.first_frame_wait_s >= 0.0
        frames = list(source)
        assert frames and all(frame.image.shape == (source.size[1], source.size[0], 3) for frame in frames)
    video, still, folder, camera = inputs
    assert video.frames_in_header == 3 and video.duration_s is not None
    for source in (still, folder, camera):
        assert source.frames_in_header == 0 and source.duration_s is None and source.audio_path is None
    assert camera.fps == camera_source.DEFAULT_CAMERA_FPS and str(camera.path) == "camera:0"


def test_a_scaled_source_says_what_its_source_says(inputs):
    for source in inputs:
        scaled = source.scaled((16, 16))
        assert isinstance(scaled, FrameSource) and scaled.size == (16, 16)
        assert isinstance(scaled, VideoFileSource if source.can_rewind else ResizedSource)
        for name in ("path", "fps", "is_still", "is_camera", "audio_path", "frames_in_header", "decode_error",
                     "frames_skipped", "duration_s"):
            assert getattr(scaled, name) == getattr(source, name), name


def test_a_source_that_cannot_rewind_says_so_and_its_rewind_names_it(inputs):
    for source in inputs[1:]:
        assert not source.can_rewind
        with pytest.raises(InputError, match=f"input {source.path}: cannot start over"):
            source.rewind()
    with pytest.raises(InputError, match="cannot start over"):
        inputs[1].scaled((16, 16)).rewind()


def test_every_sink_of_open_sink_is_a_frame_sink_and_the_background_one_times_its_writes(tmp_path):
    images = synthetic_frames(2, (32, 24))
    sinks = [open_sink(tmp_path / "out.mp4", [32, 24], 25.0), open_sink(tmp_path / "out.png", [32, 24], 25.0,
                                                                         single_frame=True),
             open_sink(tmp_path / "frames", [32, 24], 25.0)]
    assert [type(sink) for sink in sinks] == [VideoFileSink, ImageFileSink, PngSequenceSink]
    for sink in sinks:
        assert isinstance(sink, FrameSink) and not isinstance(sink, TimedFrameSink)
        # The base's constructor keeps the size as a tuple, whatever sequence it was given.
        assert sink.size == (32, 24) and sink.temp_path.exists() and not sink.target.exists()
        with sink:
            sink.write(images[0], 0.0)
        assert sink.frames_written == 1 and sink.target.exists()
    background = BackgroundSink(open_sink(tmp_path / "background.mp4", (32, 24), 25.0))
    assert isinstance(background, TimedFrameSink) and background.size == (32, 24)
    with background:
        for index, image in enumerate(images):
            background.write(image, index / 25.0, latency_from=0.0)
    assert background.frames_written == 2 and len(background.write_ms) == 2 and len(background.latency_ms) == 2
    assert (tmp_path / "background.mp4").exists()


def test_a_frame_of_the_wrong_size_or_kind_is_refused_by_every_sink_naming_both(tmp_path):
    for sink in (open_sink(tmp_path / "out.mp4", (32, 24), 25.0), open_sink(tmp_path / "frames", (32, 24), 25.0)):
        with pytest.raises(ValueError, match="must be 32x24, got 24x32"), sink:
            sink.write(np.zeros((32, 24, 3), np.uint8))
        assert not sink.target.exists() and not sink.temp_path.exists()
    with pytest.raises(ValueError, match="uint8 .* got float32"), \
            BackgroundSink(open_sink(tmp_path / "bg.mp4", (32, 24), 25.0)) as sink:
        sink.write(np.zeros((24, 32, 3), np.float32))
