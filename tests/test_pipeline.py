"""The caricature pipeline through its Python API on the embedded clip: exaggeration, overlay, streams, bakes."""

import threading
from dataclasses import replace

import cv2
import numpy as np
import pytest

from stream_cari.config import RenderConfig
from stream_cari.model.geometry import part_triangles, turned_over
from stream_cari.model.population import PopulationNorm
from stream_cari.model.sparse import sparse_vertex_ids
from stream_cari.warp.caricature import DETAIL_GAIN, KEPT_GAP, CaricatureParams, caricature_sparse, neighbour_pairs
from stream_cari.warp.dense import DenseFaceBuilder


@pytest.fixture(scope="module")
def pipeline(face_model_available):
    from stream_cari.pipeline import Pipeline

    with Pipeline() as instance:
        yield instance


def test_caricature_sparse_points_equal_s_c(pipeline, frames):
    pipeline.reset()
    params = CaricatureParams(strength=1.5, identity_only=False)
    pipeline.set_caricature(params)
    rendered = pipeline.process(frames[0])
    assert rendered.has_face
    fit = pipeline.last_fit
    norm, person = pipeline.caricature.departure(fit)
    np.testing.assert_allclose(person, fit.sparse60 + DETAIL_GAIN * fit.detail60)
    expected = fit.sparse60 + caricature_sparse(norm, person, params, drawn=fit.sparse60) - person
    ids = sparse_vertex_ids(pipeline.fit.face_model)
    np.testing.assert_allclose(pipeline.last_caricature[ids], expected, atol=1e-4)
    # Frames build the drawn vertices only: those rows of the full mesh, exactly.
    fitted_rows, caricature_rows = pipeline.caricature(fit)
    builder = pipeline.caricature.builder
    assert builder.rows.size < 0.6 * pipeline.fit.face_model.vertex_count
    np.testing.assert_allclose(caricature_rows, pipeline.last_caricature[builder.rows], atol=1e-5)
    np.testing.assert_allclose(caricature_rows[builder.sparse_ids], expected, atol=1e-4)


def test_identity_only_keeps_the_expression(pipeline, frames):
    pipeline.reset()
    pipeline.set_caricature(CaricatureParams(strength=1.5))
    pipeline.process(frames[0])
    fit, stage = pipeline.last_fit, pipeline.caricature
    neutral = stage.mean_sparse + np.tensordot(fit.identity, pipeline.fit.sparse_model.identity[:, :60], axes=1)
    norm, detail = stage.norm_sparse["population"]
    person = neutral + DETAIL_GAIN * fit.detail60
    exaggerated = (caricature_sparse(norm + DETAIL_GAIN * detail, person, stage.params, drawn=fit.sparse60)
                   - person + neutral)
    ids = sparse_vertex_ids(pipeline.fit.face_model)
    # S_c of the neutral face plus this frame's expression offset, S_p − S_p(neutral).
    np.testing.assert_allclose(pipeline.last_caricature[ids], exaggerated + fit.sparse60 - neutral, atol=1e-4)


@pytest.mark.parametrize("norm", ["population", "ict"])
def test_a_face_at_the_norm_is_left_as_it_is(pipeline, frames, norm):
    """Exaggeration departs from the chosen average face: a person who is that face has nothing to exaggerate."""
    pipeline.reset()
    pipeline.process(frames[0])
    stage = pipeline.caricature
    population = PopulationNorm.load()
    at_norm = replace(pipeline.last_fit, identity=population.identity if norm == "population" else np.zeros(100),
                      detail60=population.detail)
    stage.params = CaricatureParams(strength=2.0, norm=norm)
    try:
        fitted, caricature = stage.full_meshes(at_norm)
        np.testing.assert_allclose(caricature, fitted, atol=1e-4)
        other = CaricatureParams(strength=2.0, norm="ict" if norm == "population" else "population")
        stage.params = other
        fitted, caricature = stage.full_meshes(at_norm)
        assert np.abs(caricature - fitted).max() > 0.3, "against the other norm the same face is exaggerated"
    finally:
        stage.params = CaricatureParams()


def test_a_strong_caricature_keeps_neighbouring_points_apart_and_does_not_fold_the_face(pipeline, frames):
    """Unheld, ``global`` 2 brings the astronaut's neighbouring sparse points past each other and the
    dense warp turns hundreds of the face's triangles over; held, each pair keeps half its gap in
    S_p, and in the face drawn (the fitted one, its expression and all) none pass each other."""
    pipeline.reset()
    pipeline.process(frames[0])
    fit, stage = pipeline.last_fit, pipeline.caricature
    triangles = part_triangles(pipeline.fit.face_model, "face")
    held_params = CaricatureParams.from_style("global", strength=2.0)
    folded = {}
    try:
        for params in (held_params, replace(held_params, kept_gap=0.0)):
            stage.params = params
            fitted, caricature = stage.full_meshes(fit)
            folded[params.kept_gap] = int(turned_over(triangles, fitted, caricature).sum())
        stage.params = held_params
        norm, person = stage.departure(fit)
        move = stage.exaggerated_sparse(fit) - fit.sparse60
    finally:
        stage.params = CaricatureParams()
    # (67 of 236 with the packaged norm; 45 of 219 with the norm of the fits before the sideways jaw and
    # mouth paid twice: the count is sensitive to the norm.)
    assert folded[0.0] > 100 and folded[KEPT_GAP] < folded[0.0] / 3, folded
    pairs = neighbour_pairs(norm)
    separation = person[pairs[:, 1], :2] - person[pairs[:, 0], :2]
    gap = np.linalg.norm(separation, axis=1)
    along = separation / gap[:, None]
    closing = -((move[pairs[:, 1], :2] - move[pairs[:, 0], :2]) * along).sum(axis=1)
    assert np.all(closing <= (1.0 - KEPT_GAP) * gap + 1e-6)
    drawn_gap = ((fit.sparse60[pairs[:, 1], :2] - fit.sparse60[pairs[:, 0], :2]) * along).sum(axis=1)
    assert np.all(closing <= np.maximum(drawn_gap, 0.0) + 1e-6), "no two neighbours of the face drawn pass"


def test_strength_zero_reproduces_the_fitted_face(pipeline, frames):
    pipeline.reset()
    pipeline.set_caricature(CaricatureParams(strength=0.0))
    pipeline.process(frames[0])
    fit = pipeline.last_fit
    fitted = DenseFaceBuilder(pipeline.fit.face_model).build("model", fit.identity, fit.expression, fit.sparse60)
    np.testing.assert_allclose(pipeline.last_caricature, fitted, atol=1e-5)
    pipeline.set_caricature(CaricatureParams())


def test_strength_zero_gives_back_the_frame(pipeline, frames):
    """The overlay moves the live frame's own pixels: unexaggerated, they stay where they are."""
    pipeline.reset()
    pipeline.set_caricature(CaricatureParams(strength=0.0))
    try:
        for frame in frames[:12]:
            rendered = pipeline.process(frame)
            assert rendered.has_face
            error = np.mean((rendered.image.astype(np.float64) - frame.image) ** 2)
            assert error == 0.0 or 10 * np.log10(255 ** 2 / error) >= 45.0, (frame.index, error)
    finally:
        pipeline.set_caricature(CaricatureParams())


def test_overlay_changes_the_face_and_nothing_far_from_it(pipeline, frames):
    pipeline.reset()
    for frame in frames[:3]:
        rendered = pipeline.process(frame)
    changed = np.any(rendered.image != frames[2].image, axis=2)
    box = pipeline.last_face.box
    x0, y0 = int(box.x - box.width), int(box.y - box.height)
    x1, y1 = int(box.x + 2 * box.width), int(box.y + 2 * box.height)
    inside = changed[max(y0, 0):y1, max(x0, 0):x1]
    assert inside.mean() > 0.05, "the face region is redrawn"
    outside = changed.copy()
    outside[max(y0, 0):y1, max(x0, 0):x1] = False
    assert not outside.any(), "pixels far from the face are untouched"


def test_frame_without_a_face_passes_through_or_holds_the_avatar(pipeline, frames):
    from stream_cari.types import Frame

    blank = Frame(np.full_like(frames[0].image, 90), 99, 3.3)
    pipeline.reset()
    assert np.array_equal(pipeline.process(blank).image, blank.image)
    pipeline.set_render(RenderConfig(mode="avatar"))
    try:
        avatar = pipeline.process(frames[0]).image
        held = pipeline.process(blank)
        assert not held.has_face and np.array_equal(held.image, avatar)
    finally:
        pipeline.set_render(RenderConfig())


def test_render_again_draws_the_last_frame_in_another_mode(pipeline, frames):
    pipeline.reset()
    pipeline.set_render(RenderConfig())
    overlay = pipeline.process(frames[0]).image
    avatar = pipeline.render_again(frames[0], RenderConfig(mode="avatar"))
    assert avatar.shape == overlay.shape and not np.array_equal(avatar, overlay)
    assert (avatar[0, 0] == RenderConfig().background_bgr).all()


def test_draw_person_draws_the_fitted_head_from_the_kept_texture_at_any_pose(pipeline, frames):
    from stream_cari.types import Pose, rotation_from_euler

    pipeline.reset()
    pipeline.set_caricature(CaricatureParams(strength=0.0))
    try:
        pipeline.process(frames[0])
        fit = pipeline.last_fit
        background = np.array(RenderConfig().background_bgr)
        # At the fitted pose with the fitted expression: the unexaggerated avatar's outline, coloured from
        # the kept texture rather than the frame (given overlay settings, it is still drawn as an avatar).
        avatar = pipeline.render_again(frames[0], RenderConfig(mode="avatar"))
        drawn = pipeline.draw_person(fit.pose, frames[0].size, RenderConfig(), expression=fit.expression)
        assert drawn.shape == frames[0].image.shape and drawn.dtype == np.uint8
        head, avatar_head = (np.any(image != background, axis=2) for image in (drawn, avatar))
        assert (head & avatar_head).sum() / (head | avatar_head).sum() > 0.97
        face = pipeline.last_face.box
        inner = (slice(int(face.y + 0.3 * face.height), int(face.y + 0.7 * face.height)),
                 slice(int(face.x + 0.3 * face.width), int(face.x + 0.7 * face.width)))
        assert np.abs(drawn[inner].astype(float) - avatar[inner]).mean() < 20.0
        # Turned 30° about the head's own vertical axis, the head's outline moves.
        turned = Pose(fit.pose.rotation @ rotation_from_euler(30.0, 0.0, 0.0), fit.pose.translation, fit.pose.scale)
        turned_head = np.any(pipeline.draw_person(turned, frames[0].size) != background, axis=2)
        assert (head ^ turned_head).sum() > 0.05 * head.sum()
        neutral = pipeline.draw_person(fit.pose, frames[0].size)
        with pytest.raises(ValueError, match="expression"):
            pipeline.draw_person(fit.pose, frames[0].size, expression=np.zeros(3))
        for weights in (np.full_like(fit.expression, np.nan), np.full_like(fit.expression, 5.0)):
            with pytest.raises(ValueError, match="expression"):
                pipeline.draw_person(fit.pose, frames[0].size, expression=weights)
        mirrored = fit.pose.rotation @ np.diag([-1.0, 1.0, 1.0])
        for pose, named in ((fit.pose.rotation, "pose must be a Pose"),
                            (Pose(2.0 * fit.pose.rotation, fit.pose.translation, fit.pose.scale), "pose.rotation"),
                            (Pose(mirrored, fit.pose.translation, fit.pose.scale), "pose.rotation"),
                            (Pose(fit.pose.rotation, np.array([np.nan, 0.0]), fit.pose.scale), "pose.translation"),
                            (Pose(fit.pose.rotation, fit.pose.translation, 0.0), "pose.scale")):
            with pytest.raises(ValueError, match=named):
                pipeline.draw_person(pose, frames[0].size)
        for size in ((0, 0), (640, -1), (640.0, 480.0), frames[0].image.shape, (20000, 20000)):
            with pytest.raises(ValueError, match="frame_size"):
                pipeline.draw_person(fit.pose, size)
        with pytest.raises(ValueError, match="settings"):
            pipeline.draw_person(fit.pose, frames[0].size, settings="avatar")
        # What it refused left it drawing as before.
        assert np.array_equal(pipeline.draw_person(fit.pose, frames[0].size), neutral)
        pipeline.reset()
        with pytest.raises(ValueError, match="no person"):
            pipeline.draw_person(fit.pose, frames[0].size)
    finally:
        pipeline.set_caricature(CaricatureParams())


def test_stream_gives_the_same_frames_in_order_as_one_by_one(pipeline, frames):
    pipeline.reset()
    pipeline.set_caricature(CaricatureParams())
    one_by_one = [pipeline.process(frame) for frame in frames[:8]]
    pipeline.reset()
    streamed = list(pipeline.process_stream(iter(frames[:8])))
    assert [r.index for r in streamed] == [f.index for f in frames[:8]]
    for a, b in zip(one_by_one, streamed):
        np.testing.assert_array_equal(a.image, b.image)


def test_a_warm_up_changes_no_frame_before_or_during_a_video(pipeline, frames):
    pipeline.reset()
    pipeline.set_caricature(CaricatureParams())
    cold = [pipeline.process(frame).image for frame in frames[:6]]
    pipeline.reset()
    pipeline.warm_up(frames[0].size)
    warmed = [pipeline.process(frame).image for frame in frames[:3]]
    # Mid-video and at another size: the person's texture and bakes go on as they were.
    pipeline.warm_up((320, 240))
    warmed += [pipeline.process(frame).image for frame in frames[3:6]]
    for index, (a, b) in enumerate(zip(cold, warmed)):
        np.testing.assert_array_equal(a, b, err_msg=f"frame {index}")


def test_a_stream_whose_next_frame_is_not_ready_gives_each_frame_back_first(pipeline, frames):
    pulled = []

    def counted():
        for frame in frames[:6]:
            pulled.append(frame.index)
            yield frame

    def seen_when_each_came_out(**options):
        pulled.clear()
        pipeline.reset()
        return [(rendered.index, len(pulled)) for rendered in pipeline.process_stream(counted(), depth=1, **options)]

    # Working ahead, frame i comes out once frame i + 1 was taken; a camera with nothing waiting gets it at once.
    assert seen_when_each_came_out() == [(i, min(i + 2, 6)) for i in range(6)]
    assert seen_when_each_came_out(next_ready=lambda: False) == [(i, i + 1) for i in range(6)]


def test_a_stream_hands_each_frame_over_from_the_gl_thread_once_drawn(pipeline, frames):
    handed: list[tuple[int, str, bool]] = []
    streamed: list[int] = []

    def on_drawn(rendered):
        handed.append((rendered.index, threading.current_thread().name, rendered.index in streamed))

    pipeline.reset()
    for rendered in pipeline.process_stream(iter(frames[:6]), on_drawn=on_drawn):
        streamed.append(rendered.index)
    assert [index for index, _, _ in handed] == streamed == [frame.index for frame in frames[:6]]
    assert all(name.startswith("stream-cari-gl") for _, name, _ in handed)
    assert not any(came_out_first for _, _, came_out_first in handed), "handed over before it comes out"


def test_what_the_hand_over_raises_is_raised_where_its_frame_would_come_out(pipeline, frames):
    def on_drawn(rendered):
        if rendered.index == frames[2].index:
            raise OSError("the output is gone")

    pipeline.reset()
    came_out = []
    with pytest.raises(OSError, match="the output is gone"):
        for rendered in pipeline.process_stream(iter(frames[:5]), on_drawn=on_drawn):
            came_out.append(rendered.index)
    assert came_out == [frames[0].index, frames[1].index]


def test_an_error_in_the_stream_reaches_the_caller(pipeline, frames):
    from stream_cari.types import Frame

    broken = Frame(np.zeros((4, 4), np.uint8), 0, 0.0)  # not a colour image
    # From the first frame on (a pipeline left at a later time refuses frames[0] before the broken one).
    # Nothing checks a frame's channels before the landmark network, which refuses it.
    pipeline.reset()
    with pytest.raises(cv2.error, match="input channels should be multiple of 3 but got 1"):
        list(pipeline.process_stream(iter([frames[0], broken, frames[1]])))
    pipeline.reset()
    assert pipeline.process(frames[0]).has_face, "the pipeline still works afterwards"


def test_bakes_come_for_new_views_not_for_a_head_swinging_between_old_ones():
    from stream_cari.types import rotation_from_euler
    from stream_cari.texture.keeper import BAKE_MAX_INTERVAL, BAKE_MIN_INTERVAL, BakeSchedule

    schedule, neutral = BakeSchedule(), np.zeros(53)

    def frame(yaw, expression=neutral):
        rotation = rotation_from_euler(yaw, 0.0, 0.0)
        baked = schedule.due(rotation, expression)
        schedule.record(baked, rotation, expression)
        return baked

    assert frame(0.0), "the first frame of a person"
    # A turn to 20° and back: new views on the way out (at most one frame in BAKE_MIN_INTERVAL), none back.
    out = [frame(yaw) for yaw in np.linspace(1.0, 20.0, 20)]
    back = [frame(yaw) for yaw in np.linspace(19.0, 0.0, 12)]
    assert 3 <= sum(out) <= 20 // BAKE_MIN_INTERVAL + 1 and not any(back)
    # A still head gets one every BAKE_MAX_INTERVAL frames; a changed expression one as soon as allowed.
    assert sum(frame(0.0) for _ in range(2 * BAKE_MAX_INTERVAL)) == 2
    smile = neutral.copy()
    smile[0] = 0.5
    assert any(frame(0.0, smile) for _ in range(BAKE_MIN_INTERVAL))
    schedule.reset()
    assert frame(10.0), "a new person starts over"


def test_later_bakes_are_taken_into_the_texture_beside_the_gl_thread_the_same_way_every_run(
        pipeline, frames, monkeypatch):
    import threading

    from stream_cari.texture.face_texture import FaceTexture

    update, updated_on = FaceTexture.update, []

    def recorded(texture, observed):
        updated_on.append(threading.current_thread().name)
        return update(texture, observed)

    monkeypatch.setattr(FaceTexture, "update", recorded)
    pipeline.reset()
    # A bake at the first frame and at least one after it (on a new view or expression, or after
    # BAKE_MAX_INTERVAL frames at the latest: 16 frames hold one).
    images = [rendered.image for rendered in pipeline.process_stream(iter(frames))]
    assert len(updated_on) >= 2
    # A new person's first view is taken in at once (or her head would be drawn black); the others
    # on the update worker, the texture asked for afterwards having waited for the last of them.
    assert updated_on[0].startswith("stream-cari-gl") and all(name.startswith("stream-cari-update")
                                                              for name in updated_on[1:])
    texture = pipeline.texture_image()
    assert texture.any()
    # The same frames again: when an update lands does not depend on the threads' timing.
    pipeline.reset()
    for index, rendered in enumerate(pipeline.process_stream(iter(frames))):
        np.testing.assert_array_equal(rendered.image, images[index], err_msg=f"frame {index}")
