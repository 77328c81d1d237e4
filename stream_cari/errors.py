"""One exception family for everything stream-cari raises on purpose.

The CLI catches :class:`StreamCariError` and prints its message as one line
with a non-zero exit; anything else is a bug and keeps its traceback.
"""


class StreamCariError(Exception):
    """Base class of every error stream-cari raises deliberately."""


class AssetNotFoundError(StreamCariError, FileNotFoundError):
    """A model file (network or face model) is missing.

    The message lists every location that was tried and how to get the files.
    """


class InputError(StreamCariError, ValueError):
    """An input (file, camera, image, argument value) cannot be used."""


class OutputError(StreamCariError, OSError):
    """An output cannot be written (unwritable folder, full disk, bad suffix)."""


class RenderError(StreamCariError):
    """OpenGL is unavailable, or a shader failed to compile (message names file and line)."""


class PackageDataError(StreamCariError, ValueError):
    """A data file that ships inside the package is damaged (the message names the file and what is wrong)."""
