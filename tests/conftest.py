"""Shared fixtures: where the test data is, and skips with reasons when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.common import REPO_ROOT, shared_dir

RECORDINGS = REPO_ROOT / "recordings"


@pytest.fixture(scope="session")
def shared() -> Path:
    folder = shared_dir()
    if not (folder / "recordings").is_dir():
        pytest.skip(f"test data folder {folder} is absent (set STREAM_CARI_SHARED)")
    return folder


@pytest.fixture(scope="session")
def face_model_available() -> None:
    from stream_cari import assets
    from stream_cari.errors import AssetNotFoundError

    try:
        assets.find_face_model_folder()
    except AssetNotFoundError as exc:
        pytest.skip(f"ICT Face Model not available: {str(exc).splitlines()[0]}")


@pytest.fixture(scope="session")
def tracker():
    from stream_cari.vision.tracking import FaceTracker

    return FaceTracker()


@pytest.fixture(scope="session")
def astronaut_clip() -> Path:
    return RECORDINGS / "astronaut.mp4"


@pytest.fixture(scope="module")
def frames(astronaut_clip):
    """The embedded astronaut clip's first 16 frames."""
    from stream_cari.io.sources import open_source

    with open_source(astronaut_clip) as source:
        return [frame for _, frame in zip(range(16), source)]
