"""Outputs that never harm anything else: checked before the run, written aside, published together.

Three rules keep a command from destroying a user's files:

* **Checked first.** :func:`check_paths` compares every path a command will
  write with every path it reads and with each other, by the identity of the
  file (device and inode, so a symbolic link, a hard link or ``..`` spelling
  the same file is caught), before anything is opened. A collision is an
  :class:`~stream_cari.errors.OutputError` naming both paths.
* **Written aside.** Each output is written under a temporary name beside its
  final one (:class:`AtomicOutput`) and renamed into place when complete, so
  a failed run leaves nothing under the final name and an existing file is
  replaced only by a finished one.
* **Published together.** A command with several outputs (a video and its
  report, a photo's picture, JSON and mesh) finishes them all first and only
  then renames them (:class:`Publication`): a report that cannot be written
  (a full disk) takes the video with it.

A folder of frames is a new folder renamed into place. An existing folder is
replaced only when it holds nothing but frames this program wrote there, as
the record file :data:`FRAME_FOLDER_RECORD` it leaves inside lists them, and
the caller asked for it (``replace_folder``).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

from stream_cari.errors import OutputError

#: The record a frame folder holds, beside its frames: what wrote it and how many frames it has.
FRAME_FOLDER_RECORD = ".stream-cari-frames.json"
FRAME_NAME = "frame_{:06d}.png"
_WRITTEN_BY = "stream-cari"
#: Bytes of an output's name kept in its temporary name.
TEMP_NAME_BYTES = 200


@dataclass(frozen=True)
class Output:
    """A path a command will write.

    Attributes
    ----------
    role : str
        What it is, as the user named it (``-o``, ``--report``, …): error
        messages say it.
    path : Path
    folder : bool
        A folder of frames rather than a file.
    """

    role: str
    path: Path
    folder: bool = False


def file_kind(mode: int) -> str:
    """A file type's name for messages, from ``os.stat``'s mode."""
    for test, name in ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISFIFO, "a named pipe"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder")):
        if test(mode):
            return name
    return "not a regular file"


def _identity(path: Path) -> tuple | None:
    """(device, inode) of what output ``path`` names, links followed; None when nothing is there yet."""
    try:
        status = os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise OutputError(f"output {path}: is a loop of symbolic links") from None
        if exc.errno == errno.ENOTDIR:
            raise OutputError(f"output {path}: a part of its path is a file, not a folder") from None
        raise OutputError(f"output {path}: cannot be examined ({exc.strerror or exc})") from None
    return status.st_dev, status.st_ino


def _input_identity(path: Path) -> tuple | None:
    """(device, inode) of an input, or None where it cannot be examined (opening it says why)."""
    try:
        status = os.stat(path)
    except OSError:
        return None
    return status.st_dev, status.st_ino


def temp_prefix(name: str) -> str:
    """A temporary name's start beside ``name``: cut, so that with the random part and a suffix it is no
    longer than a file system allows (255 bytes) even when ``name`` is."""
    return f".{name.encode()[:TEMP_NAME_BYTES].decode(errors='ignore')}."


#: The random part :func:`tempfile.mkstemp` puts between a temporary name's prefix and its suffix.
_RANDOM_PART = "[a-z0-9_]{8}"


def remove_temporaries(path: Path) -> list[Path]:
    """Remove the temporary files a killed writer of ``path`` left beside it (one that ends normally or
    is interrupted removes its own; a process killed outright cannot).

    Only files named exactly as :class:`AtomicOutput` names them for
    ``path`` (its prefix, the random part, then ``.part`` or ``path``'s own
    suffix) are touched. Call it where no other process writes ``path`` at
    the same time.

    Returns
    -------
    list of Path
        What was removed.
    """
    path = final_target(Path(path))
    suffixes = "|".join(re.escape(suffix) for suffix in {".part", path.suffix} if suffix)
    temporary = re.compile(f"{re.escape(temp_prefix(path.name))}{_RANDOM_PART}(?:{suffixes})")
    removed = []
    try:
        candidates = list(path.parent.iterdir())
    except OSError:
        return removed
    for candidate in candidates:
        if temporary.fullmatch(candidate.name) and candidate.is_file() and not candidate.is_symlink():
            candidate.unlink(missing_ok=True)
            removed.append(candidate)
    return removed


def final_target(path: Path) -> Path:
    """Where writing ``path`` lands: a symbolic link's target (the link itself stays), else ``path``."""
    path = Path(path)
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def writable_parent(path: Path) -> Path:
    """The existing, writable folder ``path`` is to be written in (its real path).

    Raises
    ------
    OutputError
        The folder is missing or not writable.
    """
    parent = final_target(path).resolve().parent
    if not parent.is_dir():
        raise OutputError(f"output {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"output {path}: folder {parent} is not writable")
    return parent


def _location(output: Output) -> tuple:
    """A key equal for two outputs exactly when they would be written to the same place."""
    identity = _identity(output.path)
    if identity is not None:
        return identity
    parent = writable_parent(output.path)
    parent_status = os.stat(parent)
    return parent_status.st_dev, parent_status.st_ino, final_target(output.path).name


def lies_inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` (links resolved) lies inside ``folder`` (links resolved)."""
    return Path(os.path.realpath(path)).is_relative_to(Path(os.path.realpath(folder)))


def frame_folder_frames(folder: Path) -> int | None:
    """How many frames ``folder`` holds when it is a frame folder this program wrote, untouched since:
    its record file lists ``frame_000000.png …`` and nothing else is there, each a plain file. None
    otherwise (no record, a damaged one, or anything added, removed or replaced by a link)."""
    try:
        record = json.loads((Path(folder) / FRAME_FOLDER_RECORD).read_text(encoding="utf-8"))
        names = set(os.listdir(folder))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("written_by") != _WRITTEN_BY:
        return None
    frames = record.get("frames")
    # The count first: a record that claims more frames than the folder holds names none of them.
    if not isinstance(frames, int) or isinstance(frames, bool) or len(names) != frames + 1:
        return None
    if names != {FRAME_FOLDER_RECORD, *(FRAME_NAME.format(index) for index in range(frames))}:
        return None
    if any(not (Path(folder) / name).is_file() or (Path(folder) / name).is_symlink() for name in names):
        return None
    return frames


def frame_folder_record(frames: int) -> bytes:
    """The text of :data:`FRAME_FOLDER_RECORD` for a folder of ``frames`` frames."""
    return json.dumps({"written_by": _WRITTEN_BY, "frames": frames}).encode()


def _check_target(output: Output, replace_folder: bool) -> None:
    """What is at ``output.path`` now may be replaced by this output, or the error says why not."""
    path = output.path
    identity = _identity(path)
    writable_parent(path)
    if identity is None:
        return
    mode = os.stat(path).st_mode
    if output.folder:
        if not stat.S_ISDIR(mode):
            raise OutputError(f"output {path}: exists and is not a folder; a folder of frames needs a new name")
        if frame_folder_frames(path) is None:
            raise OutputError(f"output {path}: is an existing folder that stream-cari did not write; frames go "
                              f"into a new folder: give a name that does not exist")
        if not replace_folder:
            raise OutputError(f"output {path}: holds frames stream-cari wrote before; pass --replace to "
                              f"replace them, or give a new name")
        return
    if not stat.S_ISREG(mode):
        raise OutputError(f"output {path}: is {file_kind(mode)}, not a file it could replace; give a file name")


def check_paths(inputs: list[tuple[str, Path | None]], outputs: list[Output | None],
                replace_folder: bool = False) -> None:
    """Refuse a command whose outputs would harm its inputs, each other, or something else.

    Checked before anything is written:

    * each output's folder exists and is writable; what is already at its
      name is a plain file (replaced when the run succeeds) or, for a folder
      output, a frame folder this program wrote and ``replace_folder`` allows
      replacing (:func:`frame_folder_frames`);
    * no output is an input (the same file by device and inode: links and
      ``..`` included), and no input lies inside a folder output;
    * no two outputs land on the same file, and none lies inside a folder output.

    Parameters
    ----------
    inputs : list of (str, Path or None)
        What the command reads, each with its role (``input``,
        ``--background``); None entries are skipped.
    outputs : list of Output or None
        What it writes; None entries are skipped.
    replace_folder : bool
        Whether an existing frame folder this program wrote may be replaced.

    Raises
    ------
    OutputError
        One line naming the output and what it collides with.
    """
    outputs = [output for output in outputs if output is not None]
    # Each input examined once: a folder input brings every picture in it.
    inputs = [(role, Path(path), _input_identity(Path(path))) for role, path in inputs if path is not None]
    # The collisions with an input first: they name both paths, the likeliest slip.
    for output in outputs:
        output_identity = _identity(output.path)
        for role, path, identity in inputs:
            if identity is not None and identity == output_identity:
                which = "the input" if role == "input" else f"the {role} input"
                raise OutputError(f"output {output.path} ({output.role}): is {which} itself, which it would "
                                  f"replace; write to another name")
            if output.folder and output_identity is not None and lies_inside(path, output.path):
                which = "input" if role == "input" else f"{role} input"
                raise OutputError(f"output {output.path} ({output.role}): is a folder that holds the {which} "
                                  f"{path}; frames go into a new folder: give a name that does not exist")
    for output in outputs:
        _check_target(output, replace_folder)
    located = []
    for output in outputs:
        location = _location(output)
        for earlier, earlier_location in located:
            if location == earlier_location:
                raise OutputError(f"output {output.path} ({output.role}): is also the {earlier.role} output "
                                  f"{earlier.path}; give each its own name")
            for outer, inner in ((earlier, output), (output, earlier)):
                if outer.folder and lies_inside(inner.path, outer.path):
                    raise OutputError(f"output {inner.path} ({inner.role}): lies inside the {outer.role} folder "
                                      f"{outer.path}; give it a place of its own")
        located.append((output, location))


def _permissions(temp_path: Path) -> None:
    """Give a finished temporary file or folder the usual permissions (mkstemp makes it private)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temp_path, (0o777 if temp_path.is_dir() else 0o666) & ~umask)


class PublishedOnExit:
    """``with it:`` publishes it when the block ends normally and aborts it when the block raises."""

    def publish(self) -> None:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.publish()
        else:
            self.abort()


class AtomicOutput(PublishedOnExit):
    """One output written under a temporary name beside its final one, renamed into place when published.

    Subclasses write to :attr:`temp_path` and close their writer in
    :meth:`_finish`. :meth:`finish` completes the file without publishing
    it; :meth:`publish` renames it into place; :meth:`close` does both;
    :meth:`abort` drops it. ``with output:`` publishes it, or aborts it
    when the block raises.

    Parameters
    ----------
    path : Path
        The final name (a symbolic link is written through: its target is replaced).
    temp_suffix : str
        The temporary file's suffix (an encoder may choose its format by it).
    folder : bool
        Make a temporary folder instead of a file.
    """

    def __init__(self, path: Path, temp_suffix: str = ".part", folder: bool = False) -> None:
        self.path = Path(path)
        self.target = final_target(self.path)
        parent = writable_parent(self.path)
        prefix = temp_prefix(self.target.name)
        try:
            if folder:
                self.temp_path = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
            else:
                handle, name = tempfile.mkstemp(prefix=prefix, suffix=temp_suffix, dir=parent)
                os.close(handle)
                self.temp_path = Path(name)
        except OSError as exc:
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc
        self.frames_written = 0
        self._finished = False
        self._done = False

    def _finish(self) -> None:
        """Complete what is under :attr:`temp_path` (flush and close the writer)."""

    def _abort_writer(self) -> None:
        """Close the writer of an output being dropped."""

    def _discard(self) -> None:
        if self.temp_path.is_dir():
            shutil.rmtree(self.temp_path, ignore_errors=True)
        else:
            self.temp_path.unlink(missing_ok=True)

    def _rename_into_place(self) -> None:
        os.replace(self.temp_path, self.target)

    def finish(self) -> None:
        """Complete the file under its temporary name; on failure drop it (:class:`OutputError`)."""
        if self._finished or self._done:
            return
        self._finished = True
        try:
            self._finish()
        except OSError as exc:
            self._done = True
            self._discard()
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc
        except BaseException:
            self._done = True
            self._discard()
            raise

    def publish(self) -> None:
        """Move the finished file to its name (finishing it first if need be)."""
        self.finish()
        if self._done:
            return
        self._done = True
        try:
            _permissions(self.temp_path)
            self._rename_into_place()
        except OSError as exc:
            self._discard()
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc

    def close(self) -> None:
        """Finish the file and move it to its name."""
        self.publish()

    def abort(self) -> None:
        """Drop everything written; the output name is left untouched."""
        if self._done:
            return
        self._done = True
        try:
            if not self._finished:
                self._abort_writer()
        finally:
            self._discard()


class BytesOutput(AtomicOutput):
    """An output whose whole content is known: written aside at once, published later."""

    def __init__(self, path: Path, payload: bytes) -> None:
        super().__init__(path)
        try:
            with open(self.temp_path, "wb") as out:
                out.write(payload)
        except OSError as exc:
            self._discard()
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc
        self._finished = True


def write_file_atomic(path: Path, payload: bytes) -> None:
    """Write ``payload`` under a temporary name beside ``path``, then rename it into place.

    Raises
    ------
    OutputError
        Missing or read-only folder, or a failed write (a full disk); the
        temporary file is removed and nothing appears under ``path``.
    """
    BytesOutput(path, payload).publish()


class Publication(PublishedOnExit):
    """The outputs of one command, renamed into place together once every one is complete.

    ``with Publication() as outputs:`` publishes what was added when the
    block ends normally, and drops all of it when the block raises, so a
    command that fails part-way leaves none of its outputs behind.
    """

    def __init__(self) -> None:
        self._outputs: list[AtomicOutput] = []

    def add(self, output: AtomicOutput) -> AtomicOutput:
        """Take ``output``, finished or still being written: published or dropped with the rest."""
        self._outputs.append(output)
        return output

    def add_bytes(self, path: Path, payload: bytes) -> None:
        """Write ``payload`` aside now, for ``path``."""
        self.add(BytesOutput(path, payload))

    def publish(self) -> None:
        """Finish every output, then rename each into place in the order added: one that cannot be
        finished (a full disk) drops them all."""
        outputs, self._outputs = self._outputs, []
        published = 0
        try:
            for output in outputs:
                output.finish()
            for output in outputs:
                output.publish()
                published += 1
        except BaseException:
            _abort_all(outputs[published:])
            raise

    def abort(self) -> None:
        """Drop every output not yet published."""
        outputs, self._outputs = self._outputs, []
        _abort_all(outputs)


def _abort_all(outputs: list[AtomicOutput]) -> None:
    """Drop each of ``outputs``, each even when dropping another fails (the first such failure is raised
    once all were tried): one that cannot be dropped must not leave the others behind."""
    failure: BaseException | None = None
    for output in outputs:
        try:
            output.abort()
        except BaseException as exc:
            failure = failure or exc
    if failure is not None:
        raise failure
