"""GL tests on tiny framebuffers: conventions, exact pass-through, visibility, shader errors."""

import moderngl
import numpy as np
import pytest

from stream_cari.config import RenderConfig
from stream_cari.errors import RenderError
from stream_cari.types import Pose
from stream_cari.render.projection import model_to_clip
from stream_cari.render.shaders import describe_compile_error, load_program, shader_source, with_defines


@pytest.fixture(scope="module")
def ctx():
    from stream_cari.render.context import create_context

    context = create_context()
    yield context
    context.release()


@pytest.fixture(scope="module")
def face_model(face_model_available):
    from stream_cari.assets import load_face_model

    return load_face_model()


@pytest.fixture(scope="module")
def renderer(ctx, face_model):
    from stream_cari.model.atlas import build_atlas
    from stream_cari.model.geometry import live_region, overlay_region
    from stream_cari.model.sparse import face_region_vertices
    from stream_cari.render.renderer import FaceRenderer

    seam, triangles = overlay_region(face_model, 1.5)
    live = live_region(face_model, face_region_vertices(face_model))
    return FaceRenderer(face_model, build_atlas(face_model), seam, triangles, live, ctx=ctx)


@pytest.fixture(autouse=True)
def no_gl_errors(request):
    if "ctx" not in request.fixturenames:
        yield
        return
    context = request.getfixturevalue("ctx")
    assert context.error == "GL_NO_ERROR"
    yield
    assert context.error == "GL_NO_ERROR"


def test_model_to_clip_pins_image_order():
    # Identity pose, 2 px/cm, origin at pixel (8, 4) of a 16 × 8 frame: model +y (up) goes to smaller rows.
    matrix = model_to_clip(Pose(np.eye(3), np.array([8.0, 4.0]), 2.0), (16, 8))
    clip = matrix @ np.array([[0, 0, 0, 1], [1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 3, 1]], float).T
    np.testing.assert_allclose(clip[0], [0.0, 0.25, 0.0, 0.0])      # x: 2 px right of centre on 16 px
    np.testing.assert_allclose(clip[1], [0.0, 0.0, -0.5, 0.0])      # y_ndc = 2·row/H − 1; row 4 − 2 = 2
    assert clip[2, 3] < clip[2, 0], "nearer (larger z) is smaller depth"


def test_shader_compile_errors_name_file_and_line(ctx):
    broken = "#version 330\nout vec4 colour;\n\nvoid main() { colour = vec4(1.0) + undefined_name; }\n"
    with pytest.raises(moderngl.Error) as caught:
        ctx.program(vertex_shader=shader_source("mask.vert"), fragment_shader=broken)
    message = describe_compile_error(str(caught.value), ("mask.vert", "broken.frag"))
    assert message.startswith("shaders/broken.frag:4:") and "undefined_name" in message


def test_defines_switch_code_and_keep_the_files_line_numbers(ctx):
    source = ("#version 330\nout vec4 colour;\n#ifdef BROKEN\nvoid main() { colour = undefined_name; }\n"
              "#else\nvoid main() { colour = vec4(1.0); }\n#endif\n")
    assert with_defines(source, ()) == source
    ctx.program(vertex_shader=shader_source("mask.vert"), fragment_shader=with_defines(source, ("OTHER",))).release()
    with pytest.raises(moderngl.Error) as caught:
        ctx.program(vertex_shader=shader_source("mask.vert"), fragment_shader=with_defines(source, ("BROKEN",)))
    message = describe_compile_error(str(caught.value), ("mask.vert", "switched.frag"))
    assert message.startswith("shaders/switched.frag:4:") and "undefined_name" in message


def test_missing_shader_is_a_render_error(ctx):
    with pytest.raises(RenderError, match="shaders/nothing.vert"):
        load_program(ctx, "nothing.vert", "mask.frag")


def test_overlay_off_the_frame_copies_it_byte_for_byte(renderer, face_model):
    frame = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    far_away = Pose(np.eye(3), np.array([500.0, 500.0]), 1.0)
    renderer.set_texture(np.full((*reversed(renderer.atlas_size), 3), 200, np.uint8))
    normals = np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))
    out = renderer.render(face_model.neutral, normals, far_away, RenderConfig(), frame)
    np.testing.assert_array_equal(out, frame)


def test_overlay_draws_the_face_where_the_pose_puts_it(renderer, face_model):
    # A 32 × 16 frame; the face (about 18 cm wide) at 0.4 px/cm centred in the left half.
    frame = np.zeros((16, 32, 3), np.uint8)
    pose = Pose(np.eye(3), np.array([8.0, 8.0]), 0.4)
    texture = np.zeros((*reversed(renderer.atlas_size), 3), np.uint8)
    texture[..., 0] = 255  # red in RGB: the output is BGR
    normals = np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))
    renderer.set_texture(texture)
    out = renderer.render(face_model.neutral, normals, pose, RenderConfig(feather_cm=0.0), frame)
    changed = out.any(axis=2)
    assert changed[:, :16].sum() > 20 and not changed[:, 20:].any()
    assert out[8, 8, 2] > 100 and out[8, 8, 0] == 0, "red lands in the R channel of a BGR frame"


def test_bake_sees_the_front_not_the_back(renderer, face_model):
    from stream_cari.model.geometry import VertexNormals

    frame = np.full((64, 64, 3), (40, 120, 200), np.uint8)
    pose = Pose(np.eye(3), np.array([32.0, 32.0]), 2.0)
    normals = VertexNormals(face_model.triangles, face_model.vertex_count)(face_model.neutral)
    observed = renderer.bake(frame, face_model.neutral, normals, pose)
    assert observed.shape == (*reversed(renderer.atlas_size), 4)
    seen = observed[..., 3] > 0
    width, height = renderer.atlas_size
    face_tile, head_tile = seen[:, : width * 2 // 3], seen[height // 2:, width * 2 // 3:]
    assert face_tile.mean() > 0.2, "most of the face is seen from the front"
    assert head_tile.mean() < face_tile.mean() / 3, "the back of the head is not"
    np.testing.assert_array_equal(observed[seen][:, :3][0], (200, 120, 40)), "RGB of the BGR frame"


def test_avatar_draws_the_whole_head_opaque(renderer, face_model):
    background = np.full((24, 24, 3), (10, 20, 30), np.uint8)
    texture = np.zeros((*reversed(renderer.atlas_size), 3), np.uint8)
    texture[..., 1] = 255
    renderer.set_texture(texture)
    normals = np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))
    pose = Pose(np.eye(3), np.array([12.0, 12.0]), 0.6)
    avatar = renderer.render(face_model.neutral, normals, pose, RenderConfig(mode="avatar"), background)
    overlay = renderer.render(face_model.neutral, normals, pose, RenderConfig(mode="overlay"), background)
    head = np.any(avatar != background, axis=2)
    assert head.sum() > np.any(overlay != background, axis=2).sum(), "the avatar also draws the head and neck"
    assert (avatar[head][:, 1] > 100).all() and (avatar[0, 0] == (10, 20, 30)).all()


def test_a_frame_size_the_gl_cannot_make_leaves_the_renderer_drawing(ctx, renderer, face_model):
    import moderngl

    background = np.full((24, 24, 3), (10, 20, 30), np.uint8)
    normals = np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))
    pose = Pose(np.eye(3), np.array([12.0, 12.0]), 0.6)
    before = renderer.render(face_model.neutral, normals, pose, RenderConfig(mode="avatar"), background)
    with pytest.raises(moderngl.Error):
        renderer.render(face_model.neutral, normals, pose, RenderConfig(mode="avatar"), np.zeros((0, 24, 3), np.uint8))
    ctx.error  # reading it clears the failed attachment's error, which this test provoked
    after = renderer.render(face_model.neutral, normals, pose, RenderConfig(mode="avatar"), background)
    assert np.array_equal(after, before)


def test_overlay_blends_over_the_frame_by_its_seam_weight_only(renderer, face_model):
    # The face at 2 px/cm over noise, drawn twice in two solid colours facing the light.
    frame = np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    pose = Pose(np.eye(3), np.array([32.0, 32.0]), 2.0)
    normals = np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))
    outputs = []
    for rgb in ((255, 0, 0), (0, 255, 0)):
        renderer.set_texture(np.broadcast_to(np.array(rgb, np.uint8), (*reversed(renderer.atlas_size), 3)))
        outputs.append(renderer.render(face_model.neutral, normals, pose, RenderConfig(), frame))
    red, green = (out.astype(np.int64) for out in outputs)
    untouched = (red == green).all(axis=2)
    np.testing.assert_array_equal(red[untouched], frame[untouched])
    inner = (red == (0, 0, 255)).all(axis=2) & (green == (0, 255, 0)).all(axis=2)
    assert inner.sum() > 300, "weight 1 inside the feather: exactly the texture's colour (B, G, R)"
    feather = ~untouched & ~inner
    assert feather.sum() > 50
    # Between the frame and the texture, channel by channel, at the same weight in both drawings.
    base = frame[feather].astype(np.int64)
    weight_red = (red[feather][:, 2] - base[:, 2]) / np.maximum(255 - base[:, 2], 1)
    assert (red[feather][:, :2] <= base[:, :2] + 1).all() and (red[feather][:, 2] >= base[:, 2] - 1).all()
    assert (green[feather][:, 1] >= base[:, 1] - 1).all()
    steady = base[:, 2] < 128
    np.testing.assert_allclose((green[feather][:, 1] - base[:, 1])[steady] / (255 - base[:, 1])[steady].clip(1),
                               weight_red[steady], atol=0.1)


def _blue_frame_green_texture(renderer, face_model):
    """A 64 × 64 frame all blue, the kept texture all green, and a frontal pose at 2 px/cm with flat normals."""
    frame = np.zeros((64, 64, 3), np.uint8)
    frame[..., 0] = 255
    texture = np.zeros((*reversed(renderer.atlas_size), 3), np.uint8)
    texture[..., 1] = 255
    renderer.set_texture(texture)
    pose = Pose(np.eye(3), np.array([32.0, 32.0]), 2.0)
    return frame, pose, np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))


def test_avatar_takes_the_inner_face_from_the_frame_and_the_sides_from_the_texture(renderer, face_model):
    # The kept texture says green, the frame says blue: the inner face shows the frame, the sides the texture.
    frame, pose, normals = _blue_frame_green_texture(renderer, face_model)
    settings = RenderConfig(mode="avatar", feather_cm=0.0)
    out = renderer.render(face_model.neutral, normals, pose, settings, frame * 0, frame_bgr=frame,
                          fitted=face_model.neutral, fit_pose=pose)
    nose = pose.project(face_model.neutral[face_model.landmark_vertex_ids[30]][None])[0].astype(int)
    # The side of the face by the ear, 8.6 cm from the midline: outside the landmark outline.
    side = pose.project(np.array([[-8.6, 1.0, 0.0]]))[0].astype(int)
    assert out[nose[1], nose[0], 0] > 200 and out[nose[1], nose[0], 1] < 50
    assert out[side[1], side[0], 1] > 150 and out[side[1], side[0], 0] < 50
    without = renderer.render(face_model.neutral, normals, pose, settings, frame * 0)
    assert without[nose[1], nose[0], 1] > 200, "without a frame the kept texture shows"


def test_overlay_is_the_frame_itself_moved(renderer, face_model):
    # Projective texturing: every surface drawn takes the frame's colour where the fitted face is, unlit,
    # whatever the kept texture says; the ears and the sides of the head are not drawn at all.
    frame, pose, normals = _blue_frame_green_texture(renderer, face_model)
    out = renderer.render(face_model.neutral, normals, pose, RenderConfig(feather_cm=0.0), frame * 0,
                          frame_bgr=frame, fitted=face_model.neutral, fit_pose=pose)
    drawn = out.any(axis=2)
    # Blue, and nothing of the texture's green, wherever drawn (full blue inside the border's fade).
    assert drawn.sum() > 300 and not out[drawn][:, 1:].any() and (out[drawn][:, 0] == 255).mean() > 0.5
    ear = pose.project(np.array([[-8.6, 1.0, 0.0]]))[0].astype(int)
    assert not out[ear[1], ear[0]].any(), "the ear is the picture's, not drawn"


def _fitted_renderer_inputs(face_model, size: int, scale: float):
    from stream_cari.model.geometry import VertexNormals

    pose = Pose(np.eye(3), np.array([size / 2.0, size / 2.0]), scale)
    normals = VertexNormals(face_model.triangles, face_model.vertex_count)(face_model.neutral)
    return pose, normals


def test_unexaggerated_overlay_gives_back_the_input(renderer, face_model):
    """Strength 0 (the caricature is the fitted face): the output is the frame, texel for texel."""
    frame = np.random.default_rng(3).integers(0, 256, (160, 160, 3), dtype=np.uint8)
    pose, normals = _fitted_renderer_inputs(face_model, 160, 6.0)
    renderer.set_texture(np.zeros((*reversed(renderer.atlas_size), 3), np.uint8))
    for style in ("textured",):
        out = renderer.render(face_model.neutral, normals, pose, RenderConfig(style=style), frame,
                              frame_bgr=frame, fitted=face_model.neutral, fit_pose=pose)
        error = np.mean((out.astype(np.float64) - frame) ** 2)
        assert error == 0.0 or 10 * np.log10(255 ** 2 / error) >= 45.0, error


def test_a_wider_face_moves_its_surroundings_smoothly_and_nothing_past_them(renderer, face_model):
    from stream_cari.render.projection import drawn_box
    from stream_cari.warp.surround import surround_box

    # A smooth picture, so that a move shows as a change but a seam as a jump.
    rows, columns = np.mgrid[0:200, 0:200]
    frame = np.stack([columns * 255 // 199, rows * 255 // 199, (rows + columns) * 255 // 398], -1).astype(np.uint8)
    pose, normals = _fitted_renderer_inputs(face_model, 200, 5.0)
    wider = face_model.neutral * np.array([1.15, 1.0, 1.0])
    out = renderer.render(wider, normals, pose, RenderConfig(), frame, frame_bgr=frame, fitted=face_model.neutral,
                          fit_pose=pose)
    changed = np.abs(out.astype(int) - frame).max(axis=2)
    ys, xs = np.nonzero(changed)
    assert xs.size > 0
    # The surround's box about the face holds every change.
    face = face_model.neutral[renderer._mode_rows["overlay"]]
    x0, y0, x1, y1 = surround_box(drawn_box(pose, face, 0.0, (200, 200)), (200, 200))
    assert xs.min() >= x0 and xs.max() < x1 and ys.min() >= y0 and ys.max() < y1
    assert changed[y0 - 1:y0 + 2].max() <= 2 and changed[:, x0:x0 + 2].max() <= 2, "nothing moves at its border"
    left = pose.project(face)[:, 0].min()
    # Beside the cheek, outside the face, the frame is pulled out too (no old outline behind it) ...
    cheek_row = int(pose.project(face_model.neutral[face_model.landmark_vertex_ids[[3]]])[0, 1])
    outside = int(np.floor(left)) - 3
    assert changed[cheek_row, outside] > 0
    # ... and smoothly: along that row, no step between neighbours larger than the picture's own.
    steps = np.abs(np.diff(out[cheek_row].astype(int), axis=0)).max()
    assert steps <= np.abs(np.diff(frame[cheek_row].astype(int), axis=0)).max() * 3 + 4


@pytest.mark.parametrize("mode", ["avatar", "overlay"])
def test_cartoon_posterises_what_the_textured_style_shades_smoothly(renderer, face_model, mode):
    # A texture whose green ramps across the atlas, lit evenly: smooth when textured, five levels at most
    # when cartoon (a shader build of its own), with its outline pass drawn.
    background = np.full((64, 64, 3), 255, np.uint8)
    width, height = renderer.atlas_size
    texture = np.zeros((height, width, 3), np.uint8)
    texture[..., 1] = np.linspace(40, 220, width).astype(np.uint8)
    renderer.set_texture(texture)
    normals = np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))
    pose = Pose(np.eye(3), np.array([32.0, 32.0]), 2.0)
    textured, cartoon = (renderer.render(face_model.neutral, normals, pose,
                                         RenderConfig(mode=mode, style=style, outline_cm=0.5), background)
                         for style in ("textured", "cartoon"))
    # Pixels the head covers wholly (the texture's green alone, not blended with the white picture).
    opaque = (textured[..., 0] == 0) & (textured[..., 2] == 0) & (textured[..., 1] > 0)
    assert opaque.sum() > 500 and len(np.unique(textured[opaque][:, 1])) > 50
    outline = (cartoon < 20).all(axis=2)
    assert outline.sum() > 20 and not (textured < 20).all(axis=2).any(), "only the cartoon has the outline's black"
    assert len(np.unique(cartoon[opaque & ~outline][:, 1])) <= 5


def test_atlas_scale_keeps_the_layout(face_model):
    from stream_cari.model.atlas import build_atlas

    full, half = build_atlas(face_model), build_atlas(face_model, 0.5)
    assert full.size == (768, 512) and half.size == (384, 256)
    np.testing.assert_array_equal(full.uvs, half.uvs)
    with pytest.raises(ValueError, match="scale"):
        build_atlas(face_model, 0.0)


def test_unlocked_draw_matches_moderngl(ctx):
    from stream_cari.render.unlocked import UnlockedGL

    program = ctx.program(
        vertex_shader="#version 330\nin vec2 p; void main() { gl_Position = vec4(p, 0.0, 1.0); }",
        fragment_shader="#version 330\nout vec4 c; void main() { c = vec4(1.0, 0.5, 0.25, 1.0); }")
    # Two triangles: drawing the first 3 indices only must leave the second one out.
    points = ctx.buffer(np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [0.5, -1]], "f4").tobytes())
    indices = ctx.buffer(np.array([0, 1, 2, 4, 2, 3], "i4").tobytes())
    vao = ctx.vertex_array(program, [(points, "2f", "p")], indices, index_element_size=4)
    target = ctx.simple_framebuffer((32, 32))
    gl = UnlockedGL()
    for first in (0, 3):
        pictures = []
        for draw in ("moderngl", "unlocked"):
            target.use()
            target.clear(0.0, 0.0, 0.0, 0.0)
            if draw == "moderngl":
                vao.render(moderngl.TRIANGLES, vertices=3, first=first)
            else:
                gl.draw_triangles(vao, program, 3, first)
                gl.finish()
            pictures.append(np.frombuffer(target.read(components=4), np.uint8).reshape(32, 32, 4))
        assert 0 < pictures[0][..., 3].mean() / 255 < 1, "three indices draw one triangle, not the quad"
        np.testing.assert_array_equal(pictures[0], pictures[1])
        if first == 0:
            first_triangle = pictures[0]
    assert not np.array_equal(first_triangle, pictures[0]), "indices 3-5 are the other triangle"

    # The target stays: it is the bound framebuffer, and moderngl rebinds the bound one after creating
    # another, which is a GL error once it is released.
    for resource in (vao, indices, points, program):
        resource.release()


def test_unlocked_box_copies_match_moderngl_and_touch_only_the_box(ctx):
    from stream_cari.render.unlocked import UnlockedGL

    gl = UnlockedGL()
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (24, 40, 3), dtype=np.uint8)
    box = (5, 3, 31, 20)
    texture = ctx.texture((40, 24), 3, np.zeros((24, 40, 3), np.uint8).tobytes(), alignment=1)
    gl.write_box(texture, image, box)
    uploaded = np.frombuffer(texture.read(alignment=1), np.uint8).reshape(24, 40, 3)
    np.testing.assert_array_equal(uploaded[3:20, 5:31], image[3:20, 5:31])
    outside = np.ones((24, 40), bool)
    outside[3:20, 5:31] = False
    assert not uploaded[outside].any()

    colour = ctx.renderbuffer((40, 24), 3)
    target = ctx.framebuffer(color_attachments=[colour])
    gl.copy_box(texture, colour, box)
    picture = rng.integers(0, 256, (24, 40, 3), dtype=np.uint8)
    before = picture.copy()
    gl.read_box(target, picture, box)
    np.testing.assert_array_equal(picture[3:20, 5:31], image[3:20, 5:31])
    np.testing.assert_array_equal(picture[outside], before[outside])

    with pytest.raises(ValueError, match="box"):
        gl.read_box(target, picture, (30, 0, 41, 5))
    with pytest.raises(ValueError, match="C-contiguous"):
        gl.write_box(texture, image[:, ::2], (0, 0, 4, 4))
    for resource in (target, colour, texture):
        resource.release()


def _turned_head_over_blue(renderer, face_model):
    """A blue 160 × 160 frame, a green kept texture, and ICT's mean head fitted turned 35°: (frame, pose,
    fitted mesh)."""
    from stream_cari.fitting.camera import rotation_from_vector

    frame = np.zeros((160, 160, 3), np.uint8)
    frame[..., 0] = 255
    texture = np.zeros((*reversed(renderer.atlas_size), 3), np.uint8)
    texture[..., 1] = 255
    renderer.set_texture(texture)
    pose = Pose(rotation_from_vector(np.array([0.0, np.radians(35.0), 0.0])), np.array([80.0, 80.0]), 5.0)
    return frame, pose, face_model.neutral.astype(np.float64)


def test_skin_the_exaggeration_uncovers_takes_the_kept_texture(renderer, face_model):
    """A head turned 35°: the nose hides part of the far cheek in the frame. Flattened, the nose uncovers
    it, and the frame there shows the nose, not that cheek: the kept texture (green) colours it."""
    frame, pose, fitted = _turned_head_over_blue(renderer, face_model)
    normals = np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))
    settings = RenderConfig(feather_cm=0.0)
    as_fitted = renderer.render(fitted, normals, pose, settings, frame, frame_bgr=frame, fitted=fitted, fit_pose=pose)
    assert not as_fitted[..., 1].any(), "everything drawn is shown by the frame: no kept texture"
    flattened = fitted.copy()
    nose = (np.abs(fitted[:, 0]) < 2.5) & (fitted[:, 1] > -3.0) & (fitted[:, 1] < 4.0) & (fitted[:, 2] > 10.0)
    flattened[nose, 2] = 10.0
    out = renderer.render(flattened, normals, pose, settings, frame, frame_bgr=frame, fitted=fitted, fit_pose=pose)
    uncovered = (out[..., 1] > 200) & (out[..., 0] < 50)
    assert uncovered.sum() > 10, "the uncovered cheek shows the kept texture"
    drawn = out.any(axis=2)
    assert uncovered.sum() < 0.2 * drawn.sum(), "and only there"


def test_the_side_a_turn_brings_into_view_past_the_fitted_face_is_left_to_the_frame(renderer, face_model):
    """A head fitted turned 35°, drawn turned 20° less and 2 cm further out towards its far side: the cheek
    the nose hid comes into view where the frame shows the face, and takes the kept texture (green); the
    side of the head behind the silhouette comes into view where the frame shows no face, and is not
    drawn from the kept texture, which saw it edge-on too: the frame shows there."""
    from stream_cari.fitting.camera import rotation_from_vector

    frame, pose, fitted = _turned_head_over_blue(renderer, face_model)
    drawn = fitted @ rotation_from_vector(np.array([0.0, np.radians(-20.0), 0.0])).T
    face = pose.project(fitted[renderer._mode_rows["overlay"]])
    # Towards the side the turn hides: the one the face reaches further on in the picture.
    far_side = 1.0 if face[:, 0].max() - 80.0 > 80.0 - face[:, 0].min() else -1.0
    drawn = drawn + 2.0 * far_side * pose.rotation[0]
    normals = np.tile([0.0, 0.0, 1.0], (face_model.vertex_count, 1))
    out = renderer.render(drawn, normals, pose, RenderConfig(feather_cm=0.0), frame, frame_bgr=frame,
                          fitted=fitted, fit_pose=pose)
    kept = (out[..., 1] > 200) & (out[..., 0] < 50)
    columns = np.nonzero(kept)[1]
    drawn_face = pose.project(drawn[renderer._mode_rows["overlay"]])[:, 0]
    far_edge = drawn_face.max() if far_side > 0 else drawn_face.min()
    assert kept.sum() > 10, "the cheek behind the nose shows the kept texture"
    assert np.abs(columns - far_edge).min() > 8, "none of it along the far side's edge"
