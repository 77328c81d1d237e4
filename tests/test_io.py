"""Sources: videos (turned, non-square, damaged, rewound), images and folders; the clock of a restarted input."""

import logging
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from media import (synthetic_frames, write_h264, write_joined_segments, write_rotated_video,
                   write_with_a_still_stream_first)
from stream_cari.errors import InputError
from stream_cari.io.clock import RestartingClock
from stream_cari.io.sources import open_source
from stream_cari.io.video_sink import VideoFileSink
from stream_cari.io.video_source import VideoFileSource


def test_bad_inputs_give_specific_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_source(tmp_path / "missing.mp4")
    text = tmp_path / "notes.mp4"
    text.write_text("this is not a video\n")
    with pytest.raises(InputError, match="not a readable video"):
        open_source(text)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        open_source(empty)
    gray = tmp_path / "gray.png"
    cv2.imwrite(str(gray), np.zeros((8, 8), np.uint8))
    with pytest.raises(InputError, match="grayscale"):
        open_source(gray)
    rgba = tmp_path / "rgba.png"
    cv2.imwrite(str(rgba), np.zeros((8, 8, 4), np.uint8))
    with pytest.raises(InputError, match="4-channel"):
        open_source(rgba)
    (tmp_path / "no_images").mkdir()
    with pytest.raises(InputError, match="no images"):
        open_source(tmp_path / "no_images")
    with pytest.raises(InputError, match="camera 97"):
        open_source(camera=97)


def test_truncated_video_is_refused(tmp_path, astronaut_clip):
    data = astronaut_clip.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 3])
    try:
        source = VideoFileSource(cut)
    except InputError as exc:
        assert "cut.mp4" in str(exc)
        return
    with source:
        frames = sum(1 for _ in source)
    assert frames < source.frames_in_header


def test_sources_deliver_frames_at_the_size_asked_for(tmp_path):
    """A video scales while decoding, other sources afterwards; either way the picture is the same one."""
    frames = synthetic_frames(4, (96, 64))
    video = tmp_path / "big.mp4"
    with VideoFileSink(video, (96, 64), 25.0) as sink:
        for frame in frames:
            sink.write(frame)
    with open_source(video) as source:
        full = [frame.image for frame in source]
    # Shrunk by area averaging, enlarged by bilinear interpolation.
    for size, interpolation in (((48, 40), cv2.INTER_AREA), ((128, 80), cv2.INTER_LINEAR)):
        with open_source(video).scaled(size) as source:
            assert source.size == size
            scaled = list(source)
        assert [frame.index for frame in scaled] == [0, 1, 2, 3]
        for image, full_image in zip((frame.image for frame in scaled), full):
            assert image.shape == (size[1], size[0], 3) and image.dtype == np.uint8
            expected = cv2.resize(full_image, size, interpolation=interpolation).astype(int)
            assert np.abs(image.astype(int) - expected).mean() < 2
    # The red quarter stays where it was: the scaling ignores the aspect ratio rather than cropping.
    assert scaled[0].image[5, 5, 2] > 180 and scaled[0].image[75, 120, 2] < 20
    still = tmp_path / "still.png"
    cv2.imwrite(str(still), frames[0])
    with open_source(still).scaled((48, 40)) as source:
        assert source.size == (48, 40) and source.is_still
        assert next(iter(source)).image.shape == (40, 48, 3)
    with open_source(video) as source, pytest.raises(InputError, match="16-8192 pixels a side, got 8x40"):
        source.scaled((8, 40))


@pytest.mark.parametrize(("degrees", "size", "red_corner"), [
    (90, (48, 64), (-4, 4)),     # a quarter turn counter-clockwise: the top-left corner goes to the bottom left
    (-90, (48, 64), (4, -4)),    # clockwise: to the top right
    (180, (64, 48), (-4, -4)),
    (0, (64, 48), (4, 4)),
])
def test_a_turned_video_comes_out_as_a_player_shows_it(tmp_path, degrees, size, red_corner):
    video = write_rotated_video(tmp_path / f"turned{degrees}.mp4", degrees)
    with open_source(video) as source:
        assert source.size == size
        frames = list(source)
    assert len(frames) == 3
    image = frames[0].image
    assert image.shape == (size[1], size[0], 3)
    row, column = red_corner
    assert image[row, column, 2] > 200 and image[-1 - row, column, 2] < 50, "red in that corner alone"
    # Scaled, it is scaled as stored and then turned: the same picture, smaller.
    half = (size[0] // 2, size[1] // 2)
    with open_source(video).scaled(half) as source:
        small = next(iter(source)).image
    assert small.shape == (half[1], half[0], 3) and small[row // 2, column // 2, 2] > 200


def test_frames_an_edit_list_hides_are_not_shown_and_the_rest_are_decoded_whole(tmp_path):
    # B-frames nothing refers to are skipped among the hidden ones; skipped among the shown ones,
    # frames would go missing.
    images = synthetic_frames(40, (64, 48))
    video = write_h264(tmp_path / "cut.mp4", images, fps=25, hidden=25)
    with av.open(str(video)) as container:
        assert sum(packet.is_discard for packet in container.demux(video=0)) == 25, "an edit list hides 25"
    with av.open(str(video)) as container:
        shown = [frame.to_ndarray(format="bgr24") for frame in container.decode(video=0)]
    with open_source(video) as source:
        frames = list(source)
    assert len(shown) == 15 and len(frames) == 15
    assert all(np.array_equal(frame.image, image) for frame, image in zip(frames, shown))
    assert frames[0].timestamp_s == pytest.approx(0.0)
    assert np.abs(frames[0].image.astype(int) - images[25]).max() < 12, "the first frame shown is the 26th"


def test_a_video_closed_while_its_first_frame_decodes_waits_for_it(tmp_path):
    # The first frame decodes beside the caller from the opening on, here behind 100 hidden ones:
    # a container closed under FFmpeg's decoding would crash the process.
    video = write_h264(tmp_path / "cut.mp4", synthetic_frames(120, (320, 240)), fps=25, hidden=100)
    for _ in range(5):
        open_source(video).close()
    with open_source(video) as source:
        assert source.size == (320, 240)
        assert len(list(source)) == 20


def test_segments_joined_end_to_end_carry_on_their_time(tmp_path):
    # Each segment's clock starts at 0 again: its frames go on one frame after the last.
    video = write_joined_segments(tmp_path / "joined.ts", segments=3, frames=25)
    with open_source(video) as source:
        stamps = [frame.timestamp_s for frame in source]
    assert len(stamps) == 75
    assert np.diff(stamps) == pytest.approx(np.full(74, 1 / 25), abs=1e-6)


def test_a_stream_that_changes_picture_size_is_delivered_at_its_first_size(tmp_path, caplog):
    # An adaptive stream's download: 64x48, then 32x24 (same shape), then 48x48 (squarer).
    video = write_joined_segments(tmp_path / "adaptive.ts", frames=10, sizes=[(64, 48), (32, 24), (48, 48)])
    with caplog.at_level(logging.WARNING), open_source(video) as source:
        frames = list(source)
    assert len(frames) == 30 and {frame.image.shape for frame in frames} == {(48, 64, 3)}
    smaller, square = frames[15].image.astype(int), frames[25].image.astype(int)
    # Each picture's red top-left quarter at its place in the first size.
    assert smaller[2:22, 2:30, 2].mean() > 150 and smaller[26:, :, 2].max() < 60
    # The square one is not squeezed: 48x48 in the middle, black bars 8 wide either side.
    assert square[:, :8].max() == 0 and square[:, 56:].max() == 0
    assert square[2:22, 10:30, 2].mean() > 150 and square[2:22, 34:54, 2].max() < 60
    told = [record.getMessage() for record in caplog.records if "changes size" in record.getMessage()]
    assert len(told) == 2 and "from 64x48 to 32x24 at frame 10" in told[0] and "48x48 at frame 20" in told[1]
    with open_source(video).scaled((128, 96)) as source:
        square = [frame.image for frame in source][25]
    assert square.shape == (96, 128, 3) and square[:, :16].max() == 0 and square[:, 112:].max() == 0


def test_non_square_pixels_are_stretched_to_square_ones_as_a_player_shows_them(tmp_path):
    # 48x48 stored pixels each 4/3 as wide as high: shown 64x48, the red stored square a 32x24 block.
    image = np.zeros((48, 48, 3), np.uint8)
    image[:24, :24, 2] = 255
    video = write_h264(tmp_path / "dv.mp4", [image] * 3, pixel_aspect=Fraction(4, 3))
    with open_source(video) as source:
        assert source.size == (64, 48)
        shown = [frame.image for frame in source][0].astype(int)
    assert shown.shape == (48, 64, 3)
    assert shown[2:22, 2:30, 2].min() > 200 and shown[2:22, 34:62, 2].max() < 50
    with open_source(video).scaled((128, 96)) as source:
        assert [frame.image for frame in source][0].shape == (96, 128, 3)


def test_the_video_is_read_rather_than_a_cover_picture_stored_before_it(tmp_path):
    video = write_with_a_still_stream_first(tmp_path / "cover_first.mkv", synthetic_frames(12, (64, 48)))
    with open_source(video) as source:
        assert source.size == (64, 48) and len(list(source)) == 12


def test_a_restarted_clock_carries_on_one_step_after_the_last_stamp():
    clock = RestartingClock()
    assert [clock(stamp, 1.0) for stamp in (5.0, 6.0, 7.0, 0.0, 1.0)] == [5.0, 6.0, 7.0, 8.0, 9.0]
    # A small step back is no restart: it is passed on for the caller to order.
    assert clock(0.8, 1.0) == pytest.approx(8.8) and clock(2.0, 1.0) == pytest.approx(10.0)


def test_a_clock_told_of_a_restart_carries_on_however_short_the_run_before_it():
    # A looped clip of two frames goes back 0.04 s: too little to be seen as a restart.
    clock = RestartingClock()
    clock.restart()  # before any stamp: nothing to carry on from
    assert [clock(stamp, 0.04) for stamp in (0.0, 0.04)] == [0.0, 0.04]
    clock.restart()
    assert [clock(stamp, 0.04) for stamp in (0.0, 0.04)] == pytest.approx([0.08, 0.12])


@pytest.mark.parametrize("hidden", [0, 4])
def test_a_rewound_video_gives_the_same_frames_again_and_ends_the_pass_under_way(tmp_path, hidden):
    # With hidden frames, the keyframe the seek lands on is before the first frame shown.
    clip = write_h264(tmp_path / "clip.mp4", synthetic_frames(20, (64, 48)), fps=25, hidden=hidden)
    with open_source(clip) as source:
        first = [(frame.index, frame.timestamp_s, frame.image) for frame in source]
        source.rewind()
        under_way = iter(source)
        assert [next(under_way).index for _ in range(3)] == [0, 1, 2]
        source.rewind()
        assert list(under_way) == []
        again = [(frame.index, frame.timestamp_s, frame.image) for frame in source]
    assert len(first) == 20 - hidden and len(again) == len(first)
    for (index, stamp, image), (index_again, stamp_again, image_again) in zip(first, again):
        assert index == index_again and stamp == pytest.approx(stamp_again)
        assert np.array_equal(image, image_again)


def test_image_folder_source(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i, frame in enumerate(synthetic_frames(3, (16, 8))):
        cv2.imwrite(str(folder / f"{i:03d}.png"), frame)
    with open_source(folder) as source:
        frames = list(source)
    assert [f.index for f in frames] == [0, 1, 2] and frames[2].timestamp_s == pytest.approx(2 / 25)
    assert Path(source.path) == folder
