"""Flights flown once: a content-addressed store of finished flights.

A flight is named by its *key*, the SHA-256 of the canonical JSON (sorted keys, no spaces) of

* ``engine``: :func:`engine_fingerprint`, the SHA-256 of the flight engine's source files
  (:data:`ENGINE_SOURCES`: the package's core modules, the closed loop, this module and every
  controller) with the CasADi and NumPy versions and :func:`impc_gym.core.codegen.evaluation_mode`;
* ``scenario_sha256``: :func:`scenario_sha256`, the SHA-256 of the scenario dict's canonical JSON;
* ``flight``: everything else the flight depends on (:func:`controller_flight`: the controller, the
  settings it flies, its model's parameters, the ``SimConfig``, the coarse radius, any knob of the consumer).

A changed engine, scenario or setting is another key: that flight is flown again. What is kept of a
flight is its :func:`flight_record`, all a consumer needs to rebuild its rows. A flight that raised is
never stored; nor is one whose record is not finite JSON. The
evaluation's time-optimal bound goes through the store too, as ``{"bound": {"flight_time"}}`` keyed by
its mode, shooting intervals and wall-time cap (a solved bound only: a failed solve may have been the
machine's, and is solved again).

Files: one JSON-lines file per engine in :func:`store_root` (:func:`store_file`), appended by
:func:`append_lines` and read by :func:`read_store_file`, which skips (and counts, and names in one
warning on stderr) every line that is not a valid flight: that flight is flown again.

Who reads it. Consumers route each flight through :func:`recall` (``recall(scenario, flight, fly)``:
the stored record, or ``fly()``'s); a command opens a :class:`FlightStore` in its own process, which
:meth:`~FlightStore.ship`\\ s the stored records of a task's scenario with the task (read before
dispatch, in the parent), and :meth:`~FlightStore.keep`\\ s the flights the task's worker flew (written
by the parent: workers on a Ray cluster need not see the folder). The worker runs inside
:func:`stored_worker`, which installs the shipped records for :func:`recall`. Outside such a worker
:func:`recall` just flies.
"""

from __future__ import annotations

import dataclasses
import fcntl
import functools
import hashlib
import json
import math
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import casadi
import numpy as np

from impc_gym.controllers import MPCSettings, NMPCSettings, flown_settings
from impc_gym.core.codegen import evaluation_mode
from impc_gym.core.plant import QuadrotorParams
from impc_gym.core.rewards import COARSE_RADIUS, flight_measures
from impc_gym.simulation.flight import FlightLog, SimConfig

STORE_ENV = "IMPC_GYM_STORE"
"""The environment variable naming the store's folder."""
DEFAULT_ROOT = Path("~/.cache/impc_gym/flights")
PACKAGE = Path(__file__).resolve().parents[1]
ENGINE_SOURCES = ("core/*.py", "simulation/*.py", "controllers/**/*.py")
"""Globs, relative to the package, of the files whose content is the engine: the core modules
(plant, scenarios, prediction, rewards, code generation, the closed loop, the bound, this module) and
every controller (the presets' values are part of the key as the settings flown)."""
SHIPPED = "_stored_flights"
"""The field of a shipped task (:meth:`FlightStore.ship`) that holds the stored records."""

_HEX = frozenset("0123456789abcdef")


# ---------------------------------------------------------------------------------------------- keys
def canonical_json(value: Any) -> str:
    """``value`` as canonical JSON: sorted keys, no spaces, finite numbers only (``ValueError``
    otherwise)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def scenario_sha256(scenario: dict) -> str:
    """The SHA-256 of a scenario dict's canonical JSON."""
    return sha256_text(canonical_json(scenario))


@functools.cache
def source_digest(globs: tuple[str, ...]) -> str:
    """The SHA-256 of the package's files matching ``globs`` (relative to the package folder): their
    relative paths and bytes, in sorted order; computed once per process and tuple of globs."""
    digest = hashlib.sha256()
    files = sorted({path for glob in globs for path in PACKAGE.glob(glob) if path.is_file()})
    for path in files:
        digest.update(path.relative_to(PACKAGE).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()


def engine_fingerprint() -> str:
    """The flight engine here and now: the SHA-256 of :data:`ENGINE_SOURCES`' digest, the CasADi and
    NumPy versions, and the evaluation mode of compiled functions (``"c"`` or ``"vm"``, which a
    :func:`impc_gym.core.codegen.interpreted` block changes: so it is read at each call)."""
    return sha256_text(canonical_json({"sources": source_digest(ENGINE_SOURCES), "casadi": casadi.__version__,
                                       "numpy": np.__version__, "evaluation_mode": evaluation_mode()}))


def flight_key(engine: str, scenario_sha: str, flight: dict) -> str:
    """The key of a flight (module docstring)."""
    return sha256_text(canonical_json({"engine": engine, "scenario_sha256": scenario_sha, "flight": flight}))


def controller_flight(controller: str, settings: MPCSettings | NMPCSettings | None = None, t_o: float | None = None,
                      config: SimConfig | None = None, coarse_radius: float = COARSE_RADIUS,
                      params: QuadrotorParams | None = None, **knobs: Any) -> dict:
    """The ``flight`` part of a key: what changes a flight of ``controller`` besides its scenario,
    known before the controller is built (a stored flight builds none).

    Args:
        controller: the :func:`~impc_gym.controllers.make_controller` name.
        settings: the settings it is built with (``None``: its family's defaults).
        t_o: the ``t_o`` it flies (``None``: the settings'); with ``settings``, it gives the settings
            flown (:func:`~impc_gym.controllers.flown_settings`), the key's ``settings``.
        config: the closed loop's settings (``None``: :class:`~impc_gym.simulation.flight.SimConfig`'s defaults).
        coarse_radius: of the record's measures.
        params: the controller's and the plant's parameters (``None``: :class:`~impc_gym.core.plant.QuadrotorParams`'s).
        knobs: any other input of the flight, as JSON values (the consumer's own, e.g. a switch).
    """
    flown = flown_settings(controller, settings, t_o)
    return {"controller": controller, "settings": json.loads(canonical_json(dataclasses.asdict(flown))),
            "params": json.loads(canonical_json(dataclasses.asdict(params or QuadrotorParams()))),
            "sim": dataclasses.asdict(config or SimConfig()), "coarse_radius": float(coarse_radius), **knobs}


def flight_record(log: FlightLog, u_hover: float, coarse_radius: float = COARSE_RADIUS, **extra: Any) -> dict:
    """What the store keeps of a flight: ``{"summary", "measures", **extra}``, the log's
    :meth:`~impc_gym.simulation.flight.FlightLog.summary`, its :func:`~impc_gym.core.rewards.flight_measures`
    (with the controller's hover input and the coarse radius) and what a consumer adds (the landscape's
    observation at a switch)."""
    return {"summary": log.summary(), "measures": flight_measures(log, u_hover, coarse_radius), **extra}


# ---------------------------------------------------------------------------------------------- the worker's side
@dataclasses.dataclass
class _Session:
    """The records a worker's task may reuse, and those it flew."""

    known: dict[str, dict]
    flown: list[dict] = dataclasses.field(default_factory=list)
    hits: int = 0


_SESSION: _Session | None = None


def is_known(scenario: dict, flight: dict) -> bool:
    """Whether :func:`recall` of this flight would take its record from the store (the task was
    shipped with it, or flew it already), so a caller flying many flights at once can leave it out.

    Args:
        scenario: the scenario dict flown.
        flight: the rest of the flight's inputs (:func:`controller_flight`).
    """
    session = _SESSION
    return session is not None and flight_key(engine_fingerprint(), scenario_sha256(scenario), flight) in session.known


def recall(scenario: dict, flight: dict, fly: Callable[[], dict]) -> dict:
    """The record of the flight of ``scenario`` that ``flight`` (:func:`controller_flight`) describes:
    the stored one when the task was shipped with it, else ``fly()``'s (a :func:`flight_record`),
    which the task then hands back to be stored. Outside :func:`stored_worker`: ``fly()``.

    Args:
        scenario: the scenario dict flown.
        flight: the rest of the flight's inputs.
        fly: flies it and returns its record; what it raises is raised (and nothing is stored).
    """
    session = _SESSION
    if session is None:
        return fly()
    engine, scenario_sha = engine_fingerprint(), scenario_sha256(scenario)
    key = flight_key(engine, scenario_sha, flight)
    if key in session.known:
        session.hits += 1
        return session.known[key]
    record = fly()
    session.known[key] = record
    session.flown.append({"key": key, "engine": engine, "scenario_sha256": scenario_sha, "flight": flight,
                          "record": record})
    return record


def run_with_records(worker: Callable[[dict], Any], task: dict) -> dict:
    """``worker(task)`` with the records shipped in ``task`` open to :func:`recall`:
    ``{"result": the worker's result, "flown": the flights it flew, "hits": flights from the store}``."""
    global _SESSION
    task = dict(task)
    known = task.pop(SHIPPED, {})
    outer, _SESSION = _SESSION, _Session(dict(known))
    try:
        result = worker(task)
        return {"result": result, "flown": _SESSION.flown, "hits": _SESSION.hits}
    finally:
        _SESSION = outer


def stored_worker(worker: Callable[[dict], Any]) -> Callable[[dict], dict]:
    """``worker`` run by :func:`run_with_records` (picklable when ``worker`` is module-level)."""
    return functools.partial(run_with_records, worker)


# ---------------------------------------------------------------------------------------------- files
def store_root() -> Path:
    """The store's folder: ``$IMPC_GYM_STORE``, else ``~/.cache/impc_gym/flights``."""
    return Path(os.environ.get(STORE_ENV) or DEFAULT_ROOT).expanduser()


def store_file(root: Path, engine: str) -> Path:
    """The file of ``engine``'s flights in ``root``: ``flights-<first 16 hex digits of the engine>.jsonl``,
    so a changed engine reads none of the old flights (delete old files at will). Each line is one
    flight: ``{"key", "engine", "scenario_sha256", "flight", "record"}``."""
    return Path(root) / f"flights-{engine[:16]}.jsonl"


def _number(value: Any, optional: bool = False) -> bool:
    if value is None:
        return optional
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _axes(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 3 and all(map(_number, value))


_SUMMARY = {"controller": lambda v: isinstance(v, str), "t_o": lambda v: _number(v, True),
            "flight_time": lambda v: _number(v, True), "reached": lambda v: isinstance(v, bool),
            "settling_time": lambda v: _number(v, True), "total_error": _axes, "min_error": _axes,
            "final_distance": _number, "crashed": lambda v: isinstance(v, bool),
            "solver_steps": lambda v: isinstance(v, int) and not isinstance(v, bool),
            "solver_failures": lambda v: isinstance(v, int) and not isinstance(v, bool)}
_MEASURES = {**{name: lambda v: _number(v, True) for name in ("first_crossing", "settling_time", "coarse_time", "effort")},
             **{name: _number for name in ("iae", "itae", "end_time", "duration", "final_distance")},
             "crashed": lambda v: isinstance(v, bool), "solver_failures": _SUMMARY["solver_failures"]}
_BOUND = {"flight_time": _number}
"""A solved time-optimal bound's record (:func:`impc_gym.simulation.bound.time_optimal_bound`)."""
_EXTRA = {"features": lambda v: isinstance(v, list) and all(map(_number, v))}
"""The fields a consumer may add to a record, and their checks."""


def _fields_ok(value: Any, checks: dict) -> bool:
    return isinstance(value, dict) and set(value) == set(checks) and all(check(value[k]) for k, check in checks.items())


def record_problem(record: Any) -> str | None:
    """What is wrong with a stored record (``None``: nothing): its fields and their types."""
    if isinstance(record, dict) and set(record) == {"bound"}:
        return None if _fields_ok(record["bound"], _BOUND) else "record.bound: expected {\"flight_time\": a number}"
    if not isinstance(record, dict) or not {"summary", "measures"} <= set(record) <= {"summary", "measures", *_EXTRA}:
        return f"record: expected the fields summary, measures (and optionally {', '.join(_EXTRA)})"
    if not _fields_ok(record["summary"], _SUMMARY):
        return f"record.summary: expected the fields {sorted(_SUMMARY)} with their types"
    if not _fields_ok(record["measures"], _MEASURES):
        return f"record.measures: expected the fields {sorted(_MEASURES)} with their types"
    for name, check in _EXTRA.items():
        if name in record and not check(record[name]):
            return f"record.{name}: wrong type"
    return None


def line_problem(entry: Any, engine: str) -> str | None:
    """What is wrong with a parsed line of ``engine``'s file (``None``: nothing)."""
    fields = {"key", "engine", "scenario_sha256", "flight", "record"}
    if not isinstance(entry, dict) or set(entry) != fields:
        return f"expected a JSON object with exactly the fields {sorted(fields)}"
    if entry["engine"] != engine:
        return "engine: not this file's engine"
    sha = entry["scenario_sha256"]
    if not (isinstance(sha, str) and len(sha) == 64 and set(sha) <= _HEX) or not isinstance(entry["flight"], dict):
        return "scenario_sha256 or flight: wrong type"
    if entry["key"] != flight_key(engine, sha, entry["flight"]):
        return "key: not the SHA-256 of the line's engine, scenario and flight"
    return record_problem(entry["record"])


@dataclasses.dataclass
class StoreStats:
    """What a command got from the store.

    Attributes:
        path: the store's folder.
        hits: flights taken from the store (not flown).
        flown: flights flown (not in the store).
        written: flights added to the store (the flown ones, less any whose record is not finite JSON).
        skipped_lines: malformed lines skipped while reading (their flights are flown again).
    """

    path: str
    hits: int = 0
    flown: int = 0
    written: int = 0
    skipped_lines: int = 0

    def describe(self) -> str:
        """One sentence for a report."""
        total = self.hits + self.flown
        skipped = f"; {self.skipped_lines} malformed store line(s) skipped" if self.skipped_lines else ""
        return (f"Flight store {self.path}: {self.hits} of {total} flights taken from it, {self.flown} flown "
                f"({self.written} added){skipped}.")


def append_lines(path: Path, lines: Iterable[str]) -> None:
    """Append ``lines`` (each without its newline) to ``path`` in one write under an exclusive
    ``flock``, after ending a line a killed writer left open; fsynced before returning. So concurrent
    commands (processes, machines sharing the folder over a file system with working locks) never
    interleave or continue each other's lines."""
    data = "".join(line + "\n" for line in lines).encode()
    if not data:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)  # read: the last byte
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        size = os.fstat(fd).st_size
        if size and os.pread(fd, 1, size - 1) != b"\n":
            data = b"\n" + data
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)  # releases the lock


def read_store_file(path: Path, engine: str) -> tuple[dict[str, dict[str, dict]], list[int]]:
    """The valid flights of ``engine``'s file ``path`` by scenario hash and key, and the numbers of
    the lines skipped; a missing file holds nothing. Every line is checked as strict JSON with exactly
    the fields of :func:`store_file`, the right types, and a key that is the SHA-256 of its content: a
    line that fails (edited, damaged, of another version of this module) is skipped. The last line of a
    file without its newline (a writer killed, or one writing right now) is skipped silently."""
    by_scenario: dict[str, dict[str, dict]] = {}
    skipped: list[int] = []
    try:
        handle = open(path, "rb")
    except FileNotFoundError:
        return by_scenario, skipped
    with handle:
        for number, raw in enumerate(handle, start=1):
            if not raw.endswith(b"\n"):
                break  # the last line, cut by a kill or being written now
            try:
                entry = json.loads(raw, parse_constant=_refuse)
            except ValueError:  # not JSON, not UTF-8, or a non-finite constant
                skipped.append(number)
                continue
            if line_problem(entry, engine) is not None:
                skipped.append(number)
                continue
            by_scenario.setdefault(entry["scenario_sha256"], {})[entry["key"]] = entry["record"]
    return by_scenario, skipped


def _refuse(name: str) -> None:
    raise ValueError(f"non-finite constant {name}")


# ---------------------------------------------------------------------------------------------- the command's side
class FlightStore:
    """The store as a command uses it: reads its engine's file once (at the first :meth:`ship`),
    ships records with tasks and keeps what they flew.

    Args:
        root: the store's folder (``None``: :func:`store_root`).
    """

    def __init__(self, root: str | os.PathLike | None = None):
        self.root = Path(root).expanduser() if root is not None else store_root()
        self.stats = StoreStats(str(self.root))
        self._flights: dict[str, dict[str, dict[str, dict]]] = {}  # engine -> scenario hash -> key -> record

    def _of(self, engine: str) -> dict[str, dict[str, dict]]:
        if engine not in self._flights:
            path = store_file(self.root, engine)
            self._flights[engine], skipped = read_store_file(path, engine)
            if skipped:
                self.stats.skipped_lines += len(skipped)
                shown = ", ".join(map(str, skipped[:10])) + (", ..." if len(skipped) > 10 else "")
                print(f"warning: {path}: skipped {len(skipped)} malformed line(s) of the flight store (line "
                      f"{shown}); their flights are flown again", file=sys.stderr)
        return self._flights[engine]

    def ship(self, task: dict) -> dict:
        """``task`` with the stored records of its ``scenario`` under this process's engine
        (:func:`engine_fingerprint`, so call it in the evaluation mode the task flies in), for a
        worker run by :func:`stored_worker`."""
        records = self._of(engine_fingerprint()).get(scenario_sha256(task["scenario"]), {})
        return {**task, SHIPPED: records}

    def keep(self, outcome: dict) -> Any:
        """Store the flights a :func:`stored_worker` task flew, count its hits, and return the
        worker's result."""
        self.stats.hits += outcome["hits"]
        self.stats.flown += len(outcome["flown"])
        lines: dict[str, list[str]] = {}
        for entry in outcome["flown"]:
            try:
                line = canonical_json(entry)
            except (TypeError, ValueError):  # a non-finite or non-JSON record: flown again next time
                continue
            known = self._of(entry["engine"]).setdefault(entry["scenario_sha256"], {})
            if entry["key"] not in known:
                known[entry["key"]] = entry["record"]
                lines.setdefault(entry["engine"], []).append(line)
        for engine, batch in lines.items():
            append_lines(store_file(self.root, engine), batch)
            self.stats.written += len(batch)
        return outcome["result"]
