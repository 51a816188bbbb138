"""Reading and writing the files of runs and results so that none is lost, half written or trusted.

* Writes are atomic: a temp file beside the target, flushed and fsynced, then :func:`os.replace`
  (a reader, or a process killed at any moment, sees the old file or the new one, never a mix).
* Appended rows (:class:`RowAppender`) are flushed and fsynced one by one: a kill loses at most
  the row being written.
* Reads never execute code (YAML's safe loader, JSON) and every failure is a ``ValueError`` that
  names the file and, for syntax errors, the line and column; an error quotes at most a short prefix
  of a value (:func:`quoted`).
* JSON is strict both ways: ``NaN`` / ``Infinity`` are refused when read and never written
  (:func:`strict_json` writes non-finite floats as ``null`` and lists where it did so).
* What a user's file may ask for is bounded before any of it is used, by one reader of each kind: a
  YAML file (:func:`read_yaml`, with :class:`BoundedLoader`) at most :data:`MAX_YAML_BYTES` (its size
  is checked before it is read) and :data:`MAX_DOCUMENT_NODES` values once its aliases are expanded
  (counted as it is composed, so an alias bomb is refused before it is built), a JSON file
  (:func:`read_json`, :func:`parse_json`) at most :data:`MAX_JSON_BYTES`, either nested at most
  :data:`MAX_NESTING` deep with integers within :data:`MAX_INT_BITS` bits (:func:`check_document`),
  a zip member at most :data:`MAX_ZIP_MEMBER_BYTES` inflated (:func:`read_zip_member`). A file that
  must hold a mapping and is empty is refused as any other non-mapping (:func:`read_mapping`).
* An ``OSError`` of a write (a full disk, a file-size limit) names the file written.
* An output folder is held by one command at a time (:func:`output_lock`), whichever path names it
  (the lock is keyed by the folder it resolves to), and the rule of what may be done with one that
  holds results is written once (:func:`check_output`, :func:`prepare_output`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import inspect
import json
import math
import os
import reprlib
import sys
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

PathLike = str | os.PathLike

MAX_YAML_BYTES = 1 << 20
"""Largest YAML file read (hyperparameters, env configs, run configurations: a few kB each)."""
MAX_JSON_BYTES = 256 << 20
"""Largest JSON file read (a scenario file of the largest ``random:N`` is about 40 MB)."""
MAX_DOCUMENT_NODES = 100_000
"""Most values a YAML document may hold once its aliases are expanded: a file that refers to one
value many times over ("billion laughs") is refused while it is composed, before anything is built
or walks it. (JSON has no aliases: its size bounds its values.)"""
MAX_NESTING = 100
"""Deepest nesting of lists and mappings in a YAML or JSON file (the package's own files nest fewer
than ten deep); deeper is refused by name, not by Python's recursion limit."""
MAX_INT_BITS = 128
"""Widest integer a file may hold (a numpy bit generator's state holds 128-bit integers; every count
is far smaller): a wider one is refused by name instead of overflowing where it becomes a float."""
MAX_ZIP_MEMBER_BYTES = 1 << 30
"""Largest inflated size of a member of a model zip (a SAC replay buffer of a million steps is about
150 MB): the declared size is checked before anything is inflated."""

_UMASK = os.umask(0)
os.umask(_UMASK)


def _fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def naming_os_errors(path: PathLike) -> Iterator[None]:
    """Raise an ``OSError`` of the ``with`` block that names no file again naming ``path``: a write's
    "No space left on device" or "File too large" names none, and a user must know which file it was."""
    try:
        yield
    except OSError as e:
        if e.filename is not None:
            raise
        raise OSError(e.errno, e.strerror or str(e), os.fspath(path)) from None


@contextlib.contextmanager
def atomic_file(path: PathLike, mode: str = "w") -> Iterator[IO]:
    """Open a temp file beside ``path`` for writing (``mode`` ``"w"`` or ``"wb"``); on a clean exit it
    is fsynced and renamed onto ``path``, on an exception it is removed and ``path`` is untouched (an
    ``OSError`` names ``path``: :func:`naming_os_errors`)."""
    path = Path(path)
    with naming_os_errors(path):
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            os.fchmod(fd, 0o666 & ~_UMASK)  # the mode of any other file made here (mkstemp's is 0600)
            with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
                yield f
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
    _fsync_dir(path.parent)


def atomic_write_text(path: PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_file(path, "w") as f:
        f.write(text)


# ---------------------------------------------------------------------------------------------- strict JSON
def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON (non-finite numbers are not allowed)")


def parse_json(text: str | bytes, source: PathLike) -> Any:
    """Parse strict JSON (no ``NaN``/``Infinity``), bounded as :func:`check_document`; ``ValueError``
    naming ``source`` and the line."""
    try:
        data = json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as e:
        raise ValueError(f"{source}: not valid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{source}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except RecursionError:
        raise ValueError(f"{source}: JSON nested too deeply") from None
    except ValueError as e:  # the non-finite constants
        raise ValueError(f"{source}: {e}") from None
    check_document(data, source)
    return data


def read_text(path: PathLike, what: str = "file", max_bytes: int | None = None) -> str:
    """The UTF-8 text of ``path``; ``ValueError`` naming it when it is missing, unreadable, not text or
    larger than ``max_bytes`` (``None``: any size). The size is checked before anything is read, and no
    more than ``max_bytes`` characters are read after it (a file that grows meanwhile is refused too)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such {what}")
    try:
        size = path.stat().st_size
        if max_bytes is not None and size > max_bytes:
            raise ValueError(f"{path}: the {what} is {size} bytes, more than the {max_bytes} allowed")
        with open(path, encoding="utf-8") as f:
            text = f.read(-1 if max_bytes is None else max_bytes + 1)
        if max_bytes is not None and len(text) > max_bytes:
            raise ValueError(f"{path}: the {what} grew past the {max_bytes} bytes allowed as it was read")
        return text
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read the {what} ({e.strerror})") from None


def read_json(path: PathLike, what: str = "JSON file") -> Any:
    """Strict JSON from ``path`` (see :func:`parse_json`), at most :data:`MAX_JSON_BYTES`, its integers
    within :data:`MAX_INT_BITS` bits."""
    return parse_json(read_text(path, what, MAX_JSON_BYTES), path)


def check_document(data: Any, source: PathLike) -> None:
    """``ValueError`` starting with ``source`` and naming the place when the parsed document ``data``
    nests lists and mappings more than :data:`MAX_NESTING` deep or holds an integer wider than
    :data:`MAX_INT_BITS` bits. (A YAML document's aliases are bounded as it is composed,
    :class:`BoundedLoader`, so the values walked here are at most :data:`MAX_DOCUMENT_NODES`.)"""
    def check(value: Any, where: str, depth: int) -> None:
        if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > MAX_INT_BITS:
            raise ValueError(f"{source}: {where or 'the document'}: an integer of {value.bit_length()} bits, wider "
                             f"than the {MAX_INT_BITS} allowed")
        if not isinstance(value, (dict, list)):
            return
        if depth == MAX_NESTING:
            raise ValueError(f"{source}: {where or 'the document'}: nested more than {MAX_NESTING} deep")
        if isinstance(value, dict):
            for k, v in value.items():
                check(k, where, depth + 1)
                check(v, f"{where}.{k}" if where else str(k), depth + 1)
        else:
            for i, v in enumerate(value):
                check(v, f"{where}[{i}]", depth + 1)

    check(data, "", 0)


class DocumentRefused(yaml.MarkedYAMLError):
    """A YAML document beyond :class:`BoundedLoader`'s bounds (valid YAML, but more than is read)."""

    def __init__(self, problem: str, mark):
        super().__init__(problem=problem, problem_mark=mark)


class BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader (no Python objects are built) that counts what it composes, before anything
    is constructed: every alias counts as the values its anchor stands for, so a document that refers
    to one value many times over ("billion laughs") is refused once its expansion passes
    :data:`MAX_DOCUMENT_NODES`, and one nested more than :data:`MAX_NESTING` deep or holding an alias
    inside its own anchor is refused too; each with :class:`DocumentRefused`. PyYAML's own guidance for
    untrusted input is the safe loader; the counts bound what that loader would build."""

    def __init__(self, stream):
        super().__init__(stream)
        self._values = 0  # composed so far, each alias counted as its anchor's values
        self._depth = 0
        self._anchor_values: dict[str, int] = {}

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            if event.anchor in self.anchors and event.anchor not in self._anchor_values:
                raise DocumentRefused(f"&{event.anchor} contains itself (the recursive alias *{event.anchor})",
                                      event.start_mark)
            self._count(self._anchor_values.get(event.anchor, 0), event)  # an undefined one: PyYAML's error
            return super().compose_node(parent, index)
        if self._depth == MAX_NESTING and not isinstance(event, yaml.ScalarEvent):
            raise DocumentRefused(f"nested more than {MAX_NESTING} deep", event.start_mark)
        before = self._values
        self._count(1, event)
        self._depth += 1
        node = super().compose_node(parent, index)
        self._depth -= 1
        if event.anchor is not None:
            self._anchor_values[event.anchor] = self._values - before
        return node

    def _count(self, values: int, event) -> None:
        self._values += values
        if self._values > MAX_DOCUMENT_NODES:
            raise DocumentRefused(f"more than {MAX_DOCUMENT_NODES} values once its aliases are expanded",
                                  event.start_mark)


def read_yaml(path: PathLike, what: str = "YAML file", loader: type[BoundedLoader] = BoundedLoader) -> Any:
    """The YAML document of ``path`` read by ``loader`` (:class:`BoundedLoader`, or a subclass of it
    with more tags), at most :data:`MAX_YAML_BYTES` (checked before it is read) and bounded as
    :func:`check_document`; ``None`` for an empty file. ``ValueError`` naming the file and, for a
    syntax error or a bound, the line and column."""
    text = read_text(path, what, MAX_YAML_BYTES)
    try:
        data = yaml.load(text, Loader=loader)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        kind = "refused" if isinstance(e, DocumentRefused) else "not valid YAML"
        raise ValueError(f"{path}: {kind}{where}: {e.problem or e.context}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    except ValueError as e:  # a value the resolver cannot build, e.g. an integer of more than 4300 digits
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    check_document(data, path)
    return data


def read_mapping(path: PathLike, what: str, content: str, loader: type[BoundedLoader] = BoundedLoader) -> dict:
    """The mapping of the YAML file ``path`` (:func:`read_yaml`): the one rule of every file that must
    hold a mapping. ``ValueError`` naming the file when it holds anything else, an empty file (no
    document) included.

    Args:
        path: the file.
        what: what the file is, for the messages (``"env config"``).
        content: what it must map, for the messages (``"env ids to hyperparameter dicts"``).
        loader: as :func:`read_yaml`'s.
    """
    data = read_yaml(path, what, loader)
    if not isinstance(data, dict):
        got = "it is empty" if data is None else f"it holds a {type(data).__name__}"
        raise ValueError(f"{path}: the {what} must map {content}; {got}")
    return data


_QUOTE = reprlib.Repr()
_QUOTE.maxlevel, _QUOTE.maxstring, _QUOTE.maxother, _QUOTE.maxlong = 2, 40, 40, 40
_QUOTE.maxdict = _QUOTE.maxlist = _QUOTE.maxtuple = _QUOTE.maxset = _QUOTE.maxfrozenset = 4
QUOTE_CHARS = 120
"""Longest quotation of a value in an error message (:func:`quoted`)."""


def quoted(value: Any) -> str:
    """The ``repr`` of ``value`` for an error message, at most :data:`QUOTE_CHARS` characters: nested
    containers, long lists and long strings are cut short (``reprlib``) before they are written out, so
    a value of a billion elements (an alias bomb's) costs no more to quote than a small one."""
    text = _QUOTE.repr(value)
    return text if len(text) <= QUOTE_CHARS else text[:QUOTE_CHARS - 3] + "..."


def finite_copy(value: Any, where: str = "", nonfinite: list[str] | None = None) -> Any:
    """``value`` with numpy types made plain and every non-finite float replaced by ``None``; the
    JSON paths of the replaced values are appended to ``nonfinite``."""
    if isinstance(value, dict):
        return {str(k): finite_copy(v, f"{where}.{k}" if where else str(k), nonfinite) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [finite_copy(v, f"{where}[{i}]", nonfinite) for i, v in enumerate(value)]
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if not math.isfinite(value):
            if nonfinite is not None:
                nonfinite.append(where)
            return None
    return value


def strict_json(data: Any, indent: int | None = None) -> str:
    """JSON text of ``data`` that every parser reads: non-finite floats become ``null`` and, when
    there are any, the top-level dict gets ``"nonfinite": [their JSON paths]`` (the flag)."""
    nonfinite: list[str] = []
    clean = finite_copy(data, "", nonfinite)
    if nonfinite and isinstance(clean, dict):
        clean["nonfinite"] = nonfinite
    return json.dumps(clean, indent=indent, allow_nan=False)


# ---------------------------------------------------------------------------------------------- rows
class RowAppender:
    """Appends lines to a file, each flushed and fsynced before :meth:`write` returns."""

    def __init__(self, path: PathLike):
        self.path = Path(path)
        self._f = open(self.path, "a", encoding="utf-8", newline="")

    def write(self, line: str) -> None:
        """Append one line (``line`` without its newline); an ``OSError`` names the file."""
        with naming_os_errors(self.path):
            self._f.write(line + "\n")
            self._f.flush()
            os.fsync(self._f.fileno())

    def close(self) -> None:
        with naming_os_errors(self.path):
            self._f.close()


def truncate_to(path: PathLike, size: int) -> None:
    """Cut ``path`` to its first ``size`` bytes (durably): how a run drops rows past its checkpoint."""
    with naming_os_errors(path), open(path, "r+b") as f:
        f.truncate(size)
        f.flush()
        os.fsync(f.fileno())


# ---------------------------------------------------------------------------------------------- zip members
def read_zip_member(archive: zipfile.ZipFile, name: str, source: PathLike) -> bytes:
    """The bytes of member ``name`` of ``archive``; ``ValueError`` naming ``source`` when its declared
    inflated size exceeds :data:`MAX_ZIP_MEMBER_BYTES` (``zipfile`` never inflates past the declared
    size, so a lying header cannot get round the check)."""
    size = archive.getinfo(name).file_size
    if size > MAX_ZIP_MEMBER_BYTES:
        raise ValueError(f"{source}: member {name} inflates to {size} bytes, more than the {MAX_ZIP_MEMBER_BYTES} "
                         f"allowed")
    return archive.read(name)


# ---------------------------------------------------------------------------------------------- directories
def os_error_text(error: OSError) -> str:
    """One line for an ``OSError`` (``path: Permission denied``), without Python's ``[Errno N]``."""
    names = [str(n) for n in (error.filename, error.filename2) if n is not None]
    return f"{' -> '.join(names)}: {error.strerror or error}" if names else str(error.strerror or error)


def _absolute(path: PathLike, option: str) -> Path:
    """``path`` made absolute with symbolic links, ``.`` and ``..`` resolved (``os.path.realpath``): the
    one name of the folder whichever path names it (a lock keyed by it is found through every path),
    and ``--out .`` has a name."""
    absolute = Path(os.path.realpath(os.fspath(path)))
    if not absolute.name:
        raise ValueError(f"{option} {path}: the root directory cannot be an output folder")
    return absolute


@contextlib.contextmanager
def output_lock(path: PathLike, option: str = "--out") -> Iterator[Path]:
    """Hold the output folder ``path`` exclusively for the ``with`` block (the whole command).

    The lock is an ``fcntl.flock`` on ``.<name>.lock`` beside the folder that ``path`` resolves to
    (symbolic links followed, as SQLite keys its locks by the file: a symlink to a held folder, or a
    path through a symlinked parent, finds the same lock; beside, so that moving the folder aside keeps
    it locked); the holder's pid is written in it. A second command on the same
    folder is refused at once with a ``ValueError`` naming ``option``, the folder and that pid. On
    leaving, the folder and the parents this call created are removed again if they are still empty
    (a refused command leaves nothing behind), and so is the lock file. The lock is the kernel's, so
    a command killed with ``kill -9`` holds nothing.

    Args:
        path: the output folder (it need not exist).
        option: the command-line option that named it, for the error messages.

    Yields the resolved absolute path of the folder (the one to write through).
    """
    folder = _absolute(path, option)
    created = [p for p in (folder, *folder.parents) if not os.path.lexists(p)]
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{option} {path}: cannot create its parent folder ({os_error_text(e)})") from None
    lock = folder.parent / f".{folder.name}.lock"
    fd = _take_lock(lock, option, path)  # refused: nothing is cleaned up, the parents may be the holder's
    try:
        yield folder
    finally:
        if folder in created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only an empty folder goes
        with contextlib.suppress(OSError):
            os.unlink(lock)  # under the lock: a command that opened it before sees a stale inode and retries
        os.close(fd)
        for made in created[1:] if folder in created else created:
            with contextlib.suppress(OSError):
                made.rmdir()


def holds_output(parameter: str):
    """A decorator: every call of the function holds :func:`output_lock` on its argument ``parameter``
    (the output folder) for the whole call."""
    def decorate(function):
        signature = inspect.signature(function)

        @functools.wraps(function)
        def locked(*args, **kwargs):
            with output_lock(signature.bind(*args, **kwargs).arguments[parameter]):
                return function(*args, **kwargs)
        return locked
    return decorate


def _take_lock(lock: Path, option: str, path: PathLike) -> int:
    """The open, ``flock``-ed descriptor of ``lock`` with this pid written in it (see :func:`output_lock`)."""
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise ValueError(f"{option} {path}: cannot create the lock file {lock} ({os_error_text(e)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            if e.errno not in (errno.EAGAIN, errno.EACCES):
                raise ValueError(f"{option} {path}: cannot lock {lock} ({os_error_text(e)})") from None
            raise ValueError(f"{option} {path}: in use by another command (pid {holder}, lock file {lock}); wait for "
                             f"it to finish or choose another folder") from None
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd
        os.close(fd)  # the holder removed this file as it finished: lock the new one


def check_output(out: PathLike, held: list[str], resume: bool, overwrite: bool, what: str) -> None:
    """The rule of every output folder, applied before anything is read from it or changed: ``--resume``
    and ``--overwrite`` exclude each other, and a folder that holds results (``held`` names what was
    found there, empty for none) is refused unless one of them is given. ``what`` names the results,
    e.g. ``"a run"``."""
    if resume and overwrite:
        raise ValueError(f"--resume continues {what} in --out, --overwrite moves it aside: choose one")
    if held and not (resume or overwrite):
        shown = ", ".join(held[:4]) + (", ..." if len(held) > 4 else "")
        raise ValueError(f"--out {out}: holds {what} already ({shown}); continue it with --resume, or pass "
                         f"--overwrite to move it aside (to {out}.old-N) and start afresh")


def prepare_output(out: PathLike, held: list[str], overwrite: bool, what: str, echo: bool = True) -> Path:
    """Make ``out`` ready to write into once every input has been checked: with ``overwrite`` a folder
    that holds results (``held`` non-empty) is moved aside (printed with ``echo``), then the folder is
    created and checked writable. Returns its absolute path, which the caller writes through (a
    relative ``.`` would still name the folder just moved aside)."""
    folder = _absolute(out, "--out")
    if overwrite and held:
        moved = move_aside(folder)
        if echo:
            print(f"moved the old {what.split(' ', 1)[-1]} in {out} to {moved}", file=sys.stderr)
    return check_writable_dir(folder)


def check_writable_dir(path: PathLike, option: str = "--out") -> Path:
    """Create ``path`` (and parents) if needed and prove a file can be written there; ``ValueError``
    naming ``option`` and the path otherwise."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-"):
            pass
    except OSError as e:
        raise ValueError(f"{option} {path}: not a writable directory ({e.strerror or e})") from None
    return path


def move_aside(path: PathLike) -> Path:
    """Rename ``path`` to the first free ``<path>.old-N`` (N = 1, 2, ...) and return the new name:
    what ``--overwrite`` does instead of deleting. ``ValueError`` when the rename is not allowed."""
    path = _absolute(path, "--out")
    n = 1
    while True:
        target = path.with_name(f"{path.name}.old-{n}")
        if not os.path.lexists(target):
            try:
                os.rename(path, target)
            except OSError as e:
                raise ValueError(f"--overwrite: cannot move {path} aside to {target} ({e.strerror or e})") from None
            _fsync_dir(path.parent)
            return target
        n += 1
