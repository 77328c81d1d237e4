"""`stream-cari photo`: the single-photo fit, its JSON, its mesh files and its bad inputs."""

import json

import av
import cv2
import numpy as np
import pytest
import trimesh

from stream_cari.cli import main


@pytest.fixture(scope="module")
def face_image(tmp_path_factory, astronaut_clip, face_model_available):
    path = tmp_path_factory.mktemp("photo") / "face.png"
    with av.open(str(astronaut_clip)) as container:
        cv2.imwrite(str(path), next(container.decode(video=0)).to_ndarray(format="bgr24"))
    return path


@pytest.fixture(scope="module")
def fitted(face_image, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit")
    assert main(["photo", str(face_image), "--json", str(out / "fit.json"), "--mesh", str(out / "face.glb")]) == 0
    return out


def test_photo_json_layout(fitted):
    data = json.loads((fitted / "fit.json").read_text())
    assert {"pose", "identity", "expression", "sparse60_3d_cm", "ibug68_3d_cm", "reprojection_px"} <= set(data)
    rotation = np.array(data["pose"]["rotation"])
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-5)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-5)
    assert len(data["pose"]["translation"]) == 2 and data["pose"]["scale"] > 0
    assert len(data["identity"]) == 100 and max(abs(v) for v in data["identity"]) <= 4.0
    assert len(data["expression"]) == 53 and "jawOpen" in data["expression"]
    assert np.array(data["sparse60_3d_cm"]).shape == (60, 3) and np.array(data["sparse60_detail_cm"]).shape == (60, 3)
    assert np.array(data["ibug68_3d_cm"]).shape == (68, 3)
    # The projected fit lands on the landmarks: a few pixels on a 640×480 frame.
    assert 0 < data["reprojection_px"] < 4.0
    # A frontal portrait: small yaw and pitch.
    yaw, pitch, _ = data["pose"]["yaw_pitch_roll_deg"]
    assert abs(yaw) < 15 and abs(pitch) < 20


def test_photo_mesh_reads_back_with_uvs(fitted, face_model_available):
    from stream_cari.assets import load_face_model

    model = load_face_model()
    mesh = trimesh.load(fitted / "face.glb", force="mesh", process=False)
    assert len(mesh.faces) == len(model.triangles)
    assert mesh.visual.uv is not None and mesh.visual.uv.shape == (len(mesh.vertices), 2)
    extent = mesh.vertices.max(0) - mesh.vertices.min(0)
    assert 0.12 < extent[0] < 0.25, "a head is 12–25 cm wide, written in metres"


def test_photo_obj_reads_back(face_image, tmp_path, face_model_available):
    from stream_cari.assets import load_face_model

    model = load_face_model()
    assert main(["photo", str(face_image), "--mesh", str(tmp_path / "face.obj")]) == 0
    mesh = trimesh.load(tmp_path / "face.obj", force="mesh", process=False, maintain_order=True)
    assert len(mesh.faces) == len(model.triangles)
    assert mesh.visual.uv is not None
    text = (tmp_path / "face.obj").read_text()
    assert text.count("\nv ") == model.vertex_count and text.count("\nf ") == len(model.triangles)


def test_photo_paper_mode_and_tps_mesh(face_image, tmp_path):
    out = tmp_path / "paper.json"
    assert main(["photo", str(face_image), "--json", str(out), "--identity-method", "paper",
                 "--dense-source", "tps", "--mesh", str(tmp_path / "tps.obj")]) == 0
    data = json.loads(out.read_text())
    assert data["dense_source"] == "tps" and np.all(np.isfinite(data["identity"]))


@pytest.mark.parametrize("case", ["blank", "video", "suffix", "nothing"])
def test_photo_bad_input(case, tmp_path, astronaut_clip, capsys, face_model_available):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((200, 200, 3), 90, np.uint8))
    args = {"blank": ["photo", str(blank), "--json", str(tmp_path / "o.json")],
            "video": ["photo", str(astronaut_clip), "--json", str(tmp_path / "o.json")],
            "suffix": ["photo", str(blank), "--mesh", str(tmp_path / "o.ply")],
            "nothing": ["photo", str(blank)]}[case]
    assert main(args) == 2
    message = capsys.readouterr().err
    assert message.startswith("stream-cari: error:")
    expected = {"blank": "no face", "video": "one image", "suffix": "unknown format", "nothing": "--json"}[case]
    assert expected in message
    assert list(tmp_path.iterdir()) == [blank]


def test_photo_picture_and_textured_meshes(face_image, tmp_path):
    picture, glb, obj = tmp_path / "cari.png", tmp_path / "cari.glb", tmp_path / "cari.obj"
    assert main(["photo", str(face_image), "-o", str(picture), "--mesh", str(glb), "--strength", "1.5"]) == 0
    assert main(["photo", str(face_image), "--mesh", str(obj)]) == 0
    drawn, original = cv2.imread(str(picture)), cv2.imread(str(face_image))
    assert drawn.shape == original.shape and np.abs(drawn.astype(int) - original).mean() > 0.5
    mesh = trimesh.load(glb, force="mesh", process=False)
    image = mesh.visual.material.baseColorTexture
    assert image is not None and image.size == (768, 512)
    assert {p.name for p in tmp_path.iterdir()} >= {"cari.obj", "cari.mtl", "cari_texture.png", "cari.png"}
    assert "map_Kd cari_texture.png" in (tmp_path / "cari.mtl").read_text()
    assert (tmp_path / "cari.obj").read_text().splitlines()[1] == "mtllib cari.mtl"


def test_photo_strength_zero_mesh_is_the_fitted_face(face_image, tmp_path):
    from stream_cari.assets import load_face_model
    from stream_cari.warp.dense import DenseFaceBuilder

    out_json, out_obj = tmp_path / "fit.json", tmp_path / "fitted.obj"
    assert main(["photo", str(face_image), "--json", str(out_json), "--mesh", str(out_obj), "--strength", "0"]) == 0
    data = json.loads(out_json.read_text())
    model = load_face_model()
    expression = np.array([data["expression"][name] for name in model.expression_names])
    fitted = DenseFaceBuilder(model).from_model(np.array(data["identity"]), expression)
    mesh = trimesh.load(out_obj, force="mesh", process=False, maintain_order=True)
    # The JSON rounds coefficients to 5 digits; the OBJ is in metres with 6 decimals.
    np.testing.assert_allclose(mesh.vertices, fitted * 0.01, atol=2e-5)
