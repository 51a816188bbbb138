"""Reading and writing the files of runs and results so that none is lost, half written or trusted.

* Writes are atomic: a temp file beside the target, flushed and fsynced, then :func:`os.replace`
  (a reader, or a process killed at any moment, sees the old file or the new one, never a mix).
* Appended rows (:class:`RowAppender`) are flushed and fsynced one by one: a kill loses at most
  the row being written.
* Reads never execute code (``yaml.safe_load``, JSON) and every failure is a ``ValueError`` that
  names the file and, for syntax errors, the line and column.
* JSON is strict both ways: ``NaN`` / ``Infinity`` are refused when read and never written
  (:func:`strict_json` writes non-finite floats as ``null`` and lists where it did so).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

PathLike = str | os.PathLike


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
def atomic_file(path: PathLike, mode: str = "w") -> Iterator[IO]:
    """Open a temp file beside ``path`` for writing (``mode`` ``"w"`` or ``"wb"``); on a clean exit it
    is fsynced and renamed onto ``path``, on an exception it is removed and ``path`` is untouched."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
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
    """Parse strict JSON (no ``NaN``/``Infinity``); ``ValueError`` naming ``source`` and the line."""
    try:
        return json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as e:
        raise ValueError(f"{source}: not valid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{source}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except RecursionError:
        raise ValueError(f"{source}: JSON nested too deeply") from None
    except ValueError as e:  # the non-finite constants
        raise ValueError(f"{source}: {e}") from None


def read_text(path: PathLike, what: str = "file") -> str:
    """The UTF-8 text of ``path``; ``ValueError`` naming it when it is missing, unreadable or not text."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such {what}")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read the {what} ({e.strerror})") from None


def read_json(path: PathLike, what: str = "JSON file") -> Any:
    """Strict JSON from ``path`` (see :func:`parse_json`)."""
    return parse_json(read_text(path, what), path)


def read_yaml(path: PathLike, what: str = "YAML file") -> Any:
    """``yaml.safe_load`` of ``path`` (no Python objects are built); ``ValueError`` naming the file and,
    for a syntax error, the line and column."""
    text = read_text(path, what)
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ValueError(f"{path}: not valid YAML{where}: {e.problem or e.context}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    except RecursionError:
        raise ValueError(f"{path}: YAML nested too deeply") from None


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
        """Append one line (``line`` without its newline)."""
        self._f.write(line + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


def truncate_to(path: PathLike, size: int) -> None:
    """Cut ``path`` to its first ``size`` bytes (durably): how a run drops rows past its checkpoint."""
    with open(path, "r+b") as f:
        f.truncate(size)
        f.flush()
        os.fsync(f.fileno())


# ---------------------------------------------------------------------------------------------- directories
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
    what ``--overwrite`` does instead of deleting."""
    path = Path(path)
    n = 1
    while True:
        target = path.with_name(f"{path.name}.old-{n}")
        if not target.exists():
            os.rename(path, target)
            _fsync_dir(path.parent)
            return target
        n += 1
