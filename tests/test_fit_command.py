"""`stream-cari fit`: the person's own 3D face from a clip, an image or a folder, and its neutral head."""

import json

import cv2
import numpy as np
import pytest

from media import synthetic_frames, write_h264
from stream_cari.cli import main


def test_a_clip_gives_its_identity_landmarks_and_a_textured_neutral_head(tmp_path, astronaut_clip,
                                                                        face_model_available):
    import trimesh

    out, mesh = tmp_path / "fit.json", tmp_path / "head.glb"
    assert main(["fit", str(astronaut_clip), "--json", str(out), "--mesh", str(mesh), "--max-frames", "30"]) == 0
    record = json.loads(out.read_text())
    assert set(record) == {"input", "identity", "neutral_ibug68_3d_cm", "ibug68_3d_cm", "expression", "frames_in",
                           "frames_used", "reprojection_px", "sparse60_detail_cm"}
    assert np.isfinite(record["sparse60_detail_cm"]).all() and np.shape(record["sparse60_detail_cm"]) == (60, 3)
    assert len(record["identity"]) == 100 and record["frames_in"] == 30 and 0 < record["frames_used"] <= 30
    neutral, expressive = np.array(record["neutral_ibug68_3d_cm"]), np.array(record["ibug68_3d_cm"])
    assert neutral.shape == expressive.shape == (68, 3)
    # The astronaut smiles: the expressive mouth differs from the neutral one, the brows' roots barely.
    mouth_moved = np.linalg.norm(expressive[48:68] - neutral[48:68], axis=1).max()
    assert mouth_moved > 0.2 and any(weight > 0.1 for weight in record["expression"].values())
    assert 0 < record["reprojection_px"] < 5
    head = trimesh.load(mesh, force="mesh")
    assert head.vertices.shape[1] == 3 and np.asarray(head.visual.material.baseColorTexture).std() > 10
    # In metres, about a head's size.
    assert 0.1 < float(np.ptp(head.vertices[:, 1])) < 0.5


def test_an_image_and_a_folder_of_images_fit_too(tmp_path, astronaut_clip, face_model_available):
    from stream_cari.io.sources import open_source

    folder = tmp_path / "pictures"
    folder.mkdir()
    with open_source(astronaut_clip) as source:
        for frame, _ in zip(source, range(3)):
            cv2.imwrite(str(folder / f"{frame.index:03d}.png"), frame.image)
    for given, frames in ((folder / "000.png", 1), (folder, 3)):
        out = tmp_path / f"fit_{frames}.json"
        assert main(["fit", str(given), "--json", str(out)]) == 0
        record = json.loads(out.read_text())
        assert record["frames_in"] == record["frames_used"] == frames


def test_the_papers_sixty_landmarks_stay_selectable(tmp_path, astronaut_clip, face_model_available):
    identities = {}
    for layout in ("mesh", "sparse60"):
        out = tmp_path / f"{layout}.json"
        assert main(["fit", str(astronaut_clip), "--json", str(out), "--max-frames", "5",
                     "--fit-landmarks", layout]) == 0
        identities[layout] = np.array(json.loads(out.read_text())["identity"])
    assert np.linalg.norm(identities["mesh"] - identities["sparse60"]) > 0.1


def test_no_face_is_one_line_and_no_output(tmp_path, capsys, face_model_available):
    clip = write_h264(tmp_path / "blank.mp4", synthetic_frames(4, (64, 48)))
    out = tmp_path / "fit.json"
    assert main(["fit", str(clip), "--json", str(out), "--mesh", str(tmp_path / "head.obj")]) == 2
    assert "no face found in any of its 4 frames" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blank.mp4"]


@pytest.mark.parametrize("outputs, message", [
    (lambda clip: ["--json", str(clip)], "is the input itself"),
    (lambda clip: ["--json", str(clip.with_name("x.json")), "--mesh", str(clip.with_name("x.ply"))], "unknown format"),
])
def test_bad_outputs_are_refused_before_anything_runs(tmp_path, capsys, outputs, message):
    clip = write_h264(tmp_path / "clip.mp4", synthetic_frames(2, (64, 48)))
    kept = clip.read_bytes()
    assert main(["fit", str(clip), *outputs(clip)]) == 2
    assert message in capsys.readouterr().err and clip.read_bytes() == kept


def test_photo_json_carries_the_neutral_landmarks(tmp_path, astronaut_clip, face_model_available):
    from stream_cari.io.sources import open_source

    with open_source(astronaut_clip) as source:
        cv2.imwrite(str(tmp_path / "face.png"), next(iter(source)).image)
    out = tmp_path / "photo.json"
    assert main(["photo", str(tmp_path / "face.png"), "--json", str(out)]) == 0
    record = json.loads(out.read_text())
    assert np.array(record["neutral_ibug68_3d_cm"]).shape == (68, 3)
