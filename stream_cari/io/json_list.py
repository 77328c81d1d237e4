"""A JSON file streamed item by item: an object whose last member is a list, written as the list grows.

For per-frame records (``landmarks --json``) that would otherwise be held
until the end; written under a temporary name and published whole
(:class:`~stream_cari.io.atomic.AtomicOutput`).
"""

from __future__ import annotations

import json
from pathlib import Path

from stream_cari.errors import OutputError
from stream_cari.io.atomic import AtomicOutput


class JsonListFile(AtomicOutput):
    """A JSON object whose last member is a list, written one item at a time.

    A landmark job's records, kept as Python objects for the end, would
    take memory in proportion to the video's length (gigabytes for an hour);
    written as they come, they take none. The text is what ``json.dumps`` of
    the whole object gives, member order included.

    Parameters
    ----------
    path : Path
    head : dict
        The members before the list, JSON-ready.
    list_name : str
        The list's member name.
    """

    def __init__(self, path: Path, head: dict, list_name: str) -> None:
        super().__init__(path, ".part")
        self._file = None
        try:
            self._file = open(self.temp_path, "w", encoding="utf-8")
            self._file.write(json.dumps(head)[:-1] + (", " if head else "") + json.dumps(list_name) + ": [")
        except OSError as exc:
            self._discard()
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc
        except BaseException:
            # Interrupted (Ctrl-C, SIGTERM) as the file opens: the temporary file goes too.
            self._discard()
            raise

    def write(self, item: dict) -> None:
        """Append one JSON-ready item to the list."""
        try:
            self._file.write((", " if self.frames_written else "") + json.dumps(item))
        except OSError as exc:
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc
        self.frames_written += 1

    def _finish(self) -> None:
        self._file.write("]}")
        self._file.close()

    def _discard(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                # Closing flushes the buffer, which a full disk refuses again: the file goes anyway.
                pass
        super()._discard()
