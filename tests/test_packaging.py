"""The wheel's contents: every package listed, the shaders installed beside the code."""

import tomllib
from importlib import resources
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_listed_packages_match_the_folders():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "stream_cari").rglob("__init__.py")}
    assert set(config["packages"]) == found | {"stream_cari.shaders"}
    assert config["package-dir"]["stream_cari.shaders"] == "shaders"


def test_every_shader_is_packaged_and_loadable():
    sources = sorted(p.name for p in (ROOT / "shaders").iterdir() if p.suffix in (".vert", ".frag"))
    assert sources, "shaders/ holds the GLSL files"
    installed = resources.files("stream_cari.shaders")
    for name in sources:
        assert installed.joinpath(name).read_text() == (ROOT / "shaders" / name).read_text()
        assert (ROOT / "shaders" / name).read_text().startswith("#version 330")
