"""The frame loop's parts on their own: the outputs fan-out, its latency record, the texture keeper, the
avatar's camera."""

import numpy as np
import pytest

from stream_cari.config import RenderConfig
from stream_cari.loop import Latency, Outputs, run_frames
from stream_cari.render.avatar import AVATAR_HEAD_FRACTION, TURNTABLE_HZ, HeadFraming, centred_pose, draw_pose
from stream_cari.texture.keeper import BAKE_MAX_INTERVAL, TextureKeeper
from stream_cari.types import Frame, Pose, rotation_from_euler


class Recording:
    """Stands in for an encoder's writer thread: what it was given, in order."""

    def __init__(self) -> None:
        self.written: list[tuple[int, float, float]] = []

    def write(self, image, timestamp_s=None, latency_from=None):
        self.written.append((int(image[0, 0, 0]), timestamp_s, latency_from))


class Screen:
    def __init__(self) -> None:
        self.shown: list[int] = []

    def write(self, image):
        self.shown.append(int(image[0, 0, 0]))


def _frame(index: int) -> Frame:
    return Frame(np.full((2, 2, 3), index, np.uint8), index, index / 25)


def test_every_frame_reaches_every_output_in_order_with_its_arrival_time():
    latencies = []
    recording, screen = Recording(), Screen()
    outputs = Outputs(Latency(), recording, [screen], on_output=latencies.append)
    frames = [_frame(index) for index in range(3)]
    for at, frame in enumerate(frames):
        outputs.arrived(frame, float(at))
    for frame in frames:
        outputs.deliver(frame.index, frame.timestamp_s, frame.image)
    assert recording.written == [(0, 0.0, 0.0), (1, 0.04, 1.0), (2, 0.08, 2.0)]
    assert screen.shown == [0, 1, 2] and outputs.frames_written == 3
    assert len(latencies) == 3 and len(outputs.latency.arrival_to_output) == 3
    assert len(outputs.latency.frame_interval) == 2, "an interval between each two frames out"
    assert (outputs.first_timestamp_s, outputs.last_timestamp_s) == (0.0, 0.08)


def test_a_frame_that_never_came_out_is_forgotten_and_one_not_drawn_is_written_nowhere():
    recording, screen = Recording(), Screen()
    outputs = Outputs(Latency(), recording, [screen])
    for index in range(3):
        outputs.arrived(_frame(index), 10.0 + index)
    # Frame 0 failed in the pipeline; frame 1 had nothing to draw.
    outputs.deliver(1, 0.04, None)
    outputs.deliver(2, 0.08, _frame(2).image)
    assert recording.written == [(2, 0.08, 12.0)] and screen.shown == [2]
    assert outputs.frames_written == 1 and len(outputs.latency.arrival_to_output) == 2


def test_run_frames_counts_what_the_stream_yields_and_closes_it_on_an_error():
    closed = []

    def stream(frames, deliver):
        try:
            for frame in frames:
                if frame.index == 2:
                    raise RuntimeError("frame 2 failed")
                deliver(frame.index, frame.timestamp_s, frame.image)
                yield
        finally:
            closed.append(True)

    screen = Screen()
    outputs = Outputs(Latency(), screens=[screen])
    frames = [_frame(index) for index in range(2)]
    for frame in frames:
        outputs.arrived(frame, 0.0)
    seen = []
    assert run_frames(iter(frames), stream, outputs, lambda: seen.append(1)) == 2 and len(seen) == 2
    with pytest.raises(RuntimeError, match="frame 2 failed"):
        run_frames(iter([_frame(2)]), stream, outputs)
    assert closed == [True, True] and screen.shown == [0, 1]


def test_a_recording_less_run_has_no_written_latency():
    outputs = Outputs(Latency())
    assert len(outputs.finish_recording()) == 0
    assert outputs.latency.summary()["arrival_to_written"] == {}


def _observed(rgb, frontality, shape=(8, 8)):
    observed = np.zeros((*shape, 4), np.uint8)
    observed[..., :3] = rgb
    observed[..., 3] = round(frontality * 255)
    return observed


def test_the_keeper_takes_a_first_view_at_once_and_uploads_only_changes():
    keeper = TextureKeeper(np.ones((8, 8), bool))
    try:
        still, neutral = np.eye(3), np.zeros(53)
        assert keeper.bake_due(still, neutral), "a new person's first frame is baked"
        keeper.take_in(_observed((224, 172, 105), 0.9))
        first = keeper.changed_atlas()
        assert first is not None and tuple(first[0, 0]) == (224, 172, 105), "taken in at once, filled at once"
        assert keeper.changed_atlas() is None, "nothing new to upload"
        assert not keeper.bake_due(still, neutral), "not the very next frame"
        # A later bake lands through the update worker: not uploaded while pending, then taken in.
        for _ in range(BAKE_MAX_INTERVAL):
            if keeper.bake_due(rotation_from_euler(30.0, 0.0, 0.0), neutral):
                break
        else:
            pytest.fail("a new view of the head was never baked")
        keeper.take_in(_observed((150, 100, 60), 1.0))
        assert keeper.changed_atlas() is None, "the update is the worker's until the next frame"
        keeper.bake_due(still, neutral)
        np.testing.assert_array_equal(keeper.texture_image()[0, 0], (150, 100, 60))
        keeper.reset()
        assert not keeper.texture_image().any()
    finally:
        keeper.close()


def test_the_avatar_camera_follows_the_person_or_centres_a_frontal_head():
    framing = HeadFraming.of(np.array([[0.0, -10.0, 0.0], [1.0, 14.0, 2.0]]))
    assert (framing.centre_y, framing.height) == (2.0, 24.0)
    fit = Pose(rotation_from_euler(20.0, 5.0, 0.0), np.array([300.0, 200.0]), 9.0)
    assert draw_pose(fit, 1.0, (640, 480), RenderConfig(turntable_deg=30.0), framing) is fit, "overlay: as fitted"
    follow = RenderConfig(mode="avatar", camera="follow")
    assert draw_pose(fit, 1.0, (640, 480), follow, framing).rotation == pytest.approx(fit.rotation)
    fixed = draw_pose(fit, 0.0, (640, 480), RenderConfig(mode="avatar", camera="fixed"), framing)
    assert fixed.scale == pytest.approx(AVATAR_HEAD_FRACTION * 480 / 24.0)
    np.testing.assert_allclose(fixed.rotation, np.eye(3))
    # The head's middle (y = 2 cm) lands in the frame's middle.
    np.testing.assert_allclose(fixed.project(np.array([[0.0, 2.0, 0.0]])), [[320.0, 240.0]])
    # A quarter turn of the turntable later, the head is swung by its full angle about y.
    swung = draw_pose(fit, 1.0 / (4 * TURNTABLE_HZ), (640, 480),
                      RenderConfig(mode="avatar", camera="fixed", turntable_deg=30.0), framing)
    np.testing.assert_allclose(swung.rotation, rotation_from_euler(30.0, 0.0, 0.0), atol=1e-12)
    assert swung.scale == centred_pose(np.eye(3), (640, 480), framing).scale
