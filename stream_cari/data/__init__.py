"""Packaged data files (landmark maps, the face-mesh correspondence, the population norm, the network's depth)."""

from __future__ import annotations

import json
from importlib import resources

from stream_cari.errors import PackageDataError


def package_record(resource: str, text: str | None = None) -> dict:
    """The JSON object a packaged data file holds.

    Parameters
    ----------
    resource : str
        The file's name in ``stream_cari/data``.
    text : str, optional
        Content to read as that file instead of the packaged one.

    Raises
    ------
    PackageDataError
        The content is not JSON, or not a JSON object; the message names ``resource``.
    """
    text = text if text is not None else resources.files(__name__).joinpath(resource).read_text()
    try:
        record = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PackageDataError(f"{resource}: not JSON ({exc})") from None
    if not isinstance(record, dict):
        raise PackageDataError(f"{resource}: must hold a JSON object, got {type(record).__name__}")
    return record
