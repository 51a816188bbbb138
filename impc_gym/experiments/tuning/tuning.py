"""Controller tuning: every controller tuned by one protocol with one budget (``impc-tune``).

The protocol, the same for every controller of ``impc_gym/controller_spaces.yml`` (its reasons are
in ``docs/evaluation.md``, "Tuning the controllers"):

* **Scenarios**: ``--scenarios random:N`` (default 20) from the TUNE seed stream of ``--seed``
  (:mod:`impc_gym.core.seeding`), never an evaluation stream, never the paper circle (refused).
* **Objective** (minimised): the mean settling time over the tuning scenarios,
  :func:`impc_gym.experiments.evaluation.baselines.flight_score` of each flight.
* **Budget**: ``--trials`` complete trials, each flying every tuning scenario once; trial 0 is the
  entry's ``base`` preset.
* **Search**: Optuna's TPE over the entry's ``space``, seeded with ``--seed`` and the count of
  complete trials, so a resumed study asks what an uninterrupted one would have asked.
* **Choice**: the best of the :data:`CANDIDATES` best trials (then the base) that flies the
  ``--validation`` robustness scenarios (:func:`validation_scenarios`) with every target reached, no
  crash and no error and, for entries with ``agreement``, whose fast solver agrees with IPOPT within
  :data:`AGREEMENT_LIMIT` ``u_max`` (:func:`solver_agreement`).

The study folder (``--out``, default ``runs/tune-<controller>``; its files are listed in
``docs/evaluation.md``) ends with ``preset.yml``, the chosen settings as an entry of
``impc_gym/tuned_presets.yml`` with the command that regenerates it. An ``--out`` that holds anything is
refused unless ``--resume`` or ``--overwrite`` (moves it aside), as ``train.py``'s runs. A flight that
raises scores as a crash and is counted; flights already flown come from the flight store
(:mod:`impc_gym.simulation.store`; ``--no-store`` flies everything).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from impc_gym.controllers import (
    CONTROLLERS,
    NMPC_PRESETS,
    PRESETS,
    AttitudeResponse,
    MPCSettings,
    NMPCSettings,
    flown_settings,
    make_controller,
)
from impc_gym.controllers.cascade.ipopt_reference import ReferenceCascadeMPC, max_input_difference
from impc_gym.core import seeding
from impc_gym.core.codegen import interpreted
from impc_gym.core.scenarios import Scenario, ScenarioSampler, paper_scenario
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.common.optuna_space import check_distribution, import_optuna, suggest
from impc_gym.experiments.common.scenario_sets import random_scenarios, scenario_file
from impc_gym.experiments.evaluation.baselines import CRASH_FACTOR, PROTOCOLS, UNREACHED_PENALTY, flight_score
from impc_gym.simulation.flight import run_flight
from impc_gym.simulation.store import FlightStore, controller_flight, flight_record, recall, stored_worker
from impc_gym.utils.files import (
    RowAppender,
    atomic_write_text,
    check_output,
    check_writable_dir,
    output_lock,
    prepare_output,
    read_json,
    read_mapping,
    strict_json,
)
from impc_gym.utils.parallel import Backend, import_ray, map_tasks

SPACES_FILE = Path(__file__).resolve().parents[2] / "controller_spaces.yml"
DEFAULT_TRIALS = 40
DEFAULT_SCENARIOS = "random:20"
AGREEMENT_LIMIT = 1e-4
AGREEMENT_SCENARIOS = 2
AGREEMENT_DURATION = 5.0
MAX_TRIALS = 10_000
MAX_SCENARIOS = 10_000
FAMILIES = {"cascade": (MPCSettings, PRESETS), "nmpc": (NMPCSettings, NMPC_PRESETS)}
PRESET_NAMES = {baseline.controller: baseline.preset for baseline in PROTOCOLS["tuned"].values()}
"""The preset each controller's study gives (``impc_gym/tuned_presets.yml``): the one its tuned
baseline flies."""
STUDY_NAME = "impc-tune-controller"
CHECKS_FILE = "checks.json"
CANDIDATES = 10
"""The best trials checked, in order of their objective, before the base."""
DEFAULT_VALIDATION = 1000
"""Validation flights of the chosen trial: none of 1,000 crashing bounds the crash rate below 0.3 % at
95 % confidence (the rule of three), where 300 left 1 %."""
VALIDATION_SAMPLERS = ("default", "wide")
"""The samplers of the validation set, in turn: the tuning set's, and chases of every length."""
VALIDATION_BATCH = 50
"""Validation flights dispatched at a time (:func:`validate`)."""
STRESS_ALTITUDES = (0.2, 3.0)
"""Target altitudes of the validation flights (m): the samplers' [0.2, 2.0] and half as far again, for
the climb a far target asks while the controller tilts to chase it."""
STRESS_MASS_SCALES = (0.75, 1.25)
"""Mass scales of the validation flights: beyond both ends of the samplers' [0.8, 1.2]."""
STRESS_WIND = 0.5
"""Wind force on each horizontal axis of a validation flight (N): beyond the samplers' 0.3."""
ENTRY_KEYS = ("controller", "settings", "base", "compile", "agreement", "space")


# ---------------------------------------------------------------------------------------------- search spaces
@dataclasses.dataclass(frozen=True)
class ControllerSpace:
    """One entry of the search-space file (its header says what each field means).

    Attributes:
        name: the entry's name (``--controller``).
        controller: the :func:`~impc_gym.controllers.make_controller` name it flies.
        family: ``"cascade"`` (:class:`~impc_gym.controllers.MPCSettings`) or ``"nmpc"``.
        base: the preset the searched fields change.
        compile: compile each trial's functions to C (else CasADi's virtual machine, same numbers).
        agreement: the chosen trial must pass the IPOPT agreement check (cascade entries only).
        space: ``{field: distribution}`` (:func:`impc_gym.experiments.common.optuna_space.suggest`'s), each with its ``why``.
        fixed: ``{field: value}`` set on the base for every trial and in the preset, not searched.
    """

    name: str
    controller: str
    family: str
    base: str
    compile: bool
    agreement: bool
    space: dict
    fixed: dict = dataclasses.field(default_factory=dict)

    def settings(self, params: dict) -> MPCSettings | NMPCSettings:
        """The settings of a trial: the base preset with the fixed fields and ``params`` (searched) replaced."""
        return dataclasses.replace(FAMILIES[self.family][1][self.base], **self.fixed, **params)

    def base_params(self) -> dict:
        """The base's value of every searched field, as the controller flies it (trial 0)."""
        flown = flown_settings(self.controller, self.settings({}))
        return {name: getattr(flown, name) for name in self.space}


def load_spaces(path: str | Path = SPACES_FILE, only: str | None = None) -> dict[str, ControllerSpace]:
    """Every entry of the search-space file (or the entry ``only``), checked.

    Raises:
        ValueError: a malformed entry, naming the file, the entry and the field.
    """
    data = read_mapping(path, "search-space file", "controller names to entries")
    if not data:
        raise ValueError(f"{path}: the search-space file must map controller names to entries; it maps none")
    if only is not None and only not in data:
        raise ValueError(f"--controller {only!r}: {path} has entries {sorted(data)}")
    out = {}
    for name, entry in data.items():
        if only is not None and name != only:
            continue
        where = f"{path}: {name}"
        if not isinstance(entry, dict) or not set(ENTRY_KEYS) <= set(entry) <= {*ENTRY_KEYS, "fixed"}:
            raise ValueError(f"{where}: must have the fields {list(ENTRY_KEYS)} (and optionally fixed)")
        if entry["controller"] not in CONTROLLERS:
            raise ValueError(f"{where}: controller must be one of {list(CONTROLLERS)}, got {entry['controller']!r}")
        if entry["settings"] not in FAMILIES:
            raise ValueError(f"{where}: settings must be one of {list(FAMILIES)}, got {entry['settings']!r}")
        cls, presets = FAMILIES[entry["settings"]]
        if entry["base"] not in presets:
            raise ValueError(f"{where}: base must be a preset of {cls.__name__} {sorted(presets)}, "
                             f"got {entry['base']!r}")
        for flag in ("compile", "agreement"):
            if not isinstance(entry[flag], bool):
                raise ValueError(f"{where}: {flag} must be true or false, got {entry[flag]!r}")
        if entry["agreement"] and entry["settings"] != "cascade":
            raise ValueError(f"{where}: agreement: the IPOPT check exists for the cascade's settings only")
        space = entry["space"]
        if not isinstance(space, dict) or not space:
            raise ValueError(f"{where}: space must map {cls.__name__} fields to distributions")
        known = {f.name for f in dataclasses.fields(cls)}
        for field, spec in space.items():
            if field not in known:
                raise ValueError(f"{where}: space: {field}: not a field of {cls.__name__}")
            if not isinstance(spec, dict) or not isinstance(spec.get("why"), str) or not spec["why"].strip():
                raise ValueError(f"{where}: space: {field}: why must give the range's reason in one line")
            check_distribution(f"{where}: space: {field}", {k: v for k, v in spec.items() if k != "why"})
        fixed = entry.get("fixed") or {}
        if not isinstance(fixed, dict) or set(fixed) & set(space):
            raise ValueError(f"{where}: fixed must map fields that are not searched to {{value, why}}")
        for field, spec in fixed.items():
            if field not in known or not isinstance(spec, dict) or set(spec) != {"value", "why"} \
                    or not isinstance(spec["why"], str) or not spec["why"].strip():
                raise ValueError(f"{where}: fixed: {field}: must be a {cls.__name__} field with a value and its why")
        controller_space = ControllerSpace(name, entry["controller"], entry["settings"], entry["base"],
                                           entry["compile"], entry["agreement"],
                                           {k: {f: v for f, v in s.items() if f != "why"} for k, s in space.items()},
                                           {k: s["value"] for k, s in fixed.items()})
        try:
            controller_space.settings({})
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: fixed: {e}") from None
        for field, value in controller_space.base_params().items():
            if not in_distribution(value, controller_space.space[field]):
                raise ValueError(f"{where}: space: {field}: the base's value {value!r} is outside the range")
        out[name] = controller_space
    return out


def in_distribution(value: Any, spec: dict) -> bool:
    """Whether ``value`` lies in the distribution ``spec``."""
    if spec["type"] == "categorical":
        return value in spec["choices"]
    return spec["low"] <= value <= spec["high"]


# ---------------------------------------------------------------------------------------------- scenarios
def scenario_sha(scenario: dict) -> str:
    """SHA-256 of a scenario dict (its canonical JSON): how the flights journal names what was flown."""
    return hashlib.sha256(json.dumps(scenario, sort_keys=True).encode()).hexdigest()


def is_paper_circle(scenario: dict) -> bool:
    """Whether ``scenario`` is the paper's circle with its start, whatever its duration."""
    paper = paper_scenario().to_dict()
    return all(scenario.get(key) == paper[key] for key in paper if key != "duration")


def tuning_scenarios(spec: str, seed: int) -> list[dict]:
    """The tuning set: ``random:N`` (the default sampler, TUNE stream of ``seed``) or a JSON file of
    scenario dicts (a list, or ``{"scenarios": [...]}``).

    Raises:
        ValueError: ``paper``, the paper circle inside a file, or a malformed spec or file.
    """
    if spec == "paper":
        raise ValueError("--scenarios paper: the paper circle is an evaluation scenario; tuning never sees it")
    if spec.startswith("random:"):
        count = spec.split(":", 1)[1]
        if not count.isdigit() or not 1 <= int(count) <= MAX_SCENARIOS:
            raise ValueError(f"--scenarios {spec!r}: expected random:N with an integer N in [1, {MAX_SCENARIOS}]")
        return random_scenarios(int(count), seed, seeding.TUNE)
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"--scenarios {spec!r}: not random:N or an existing JSON file")
    scenarios = scenario_file(path)
    if len(scenarios) > MAX_SCENARIOS:
        raise ValueError(f"{path}: expected a JSON list of 1 to {MAX_SCENARIOS} scenario dicts")
    for index, scenario in enumerate(scenarios):
        if is_paper_circle(scenario):
            raise ValueError(f"{path}: scenario [{index}]: the paper circle is an evaluation scenario; "
                             "tuning never sees it")
    return scenarios


# ---------------------------------------------------------------------------------------------- flights
_BUILT: dict[str, Any] = {}


def fly_task(task: dict) -> dict:
    """A task of :func:`impc_gym.utils.parallel.map_tasks`: one tuning flight. ``task``: ``controller``,
    ``family``, ``fields`` (the trial's settings, a dict of fields), ``compile``, ``index`` and
    ``scenario``. The controller is built once per process and trial; the flight comes from the flight
    store when the task was shipped with it (:func:`fly_tasks`), and ``cpu_s`` is what this process
    spent on it."""
    key = json.dumps([task["controller"], task["fields"], task["compile"]], sort_keys=True)
    scenario = task["scenario"]
    row = {"scenario": task["index"], "sha256": scenario_sha(scenario), "duration": scenario["duration"]}
    start = time.process_time()
    try:
        with _compiling(task["compile"]):
            settings = FAMILIES[task["family"]][0](**_settings_fields(task["fields"]))

            def fly() -> dict:
                if key not in _BUILT:
                    _BUILT.clear()
                    _BUILT[key] = make_controller(task["controller"], settings=settings)
                return flight_record(run_flight(scenario, _BUILT[key]), _BUILT[key].params.u_hover)

            summary = recall(scenario, controller_flight(task["controller"], settings), fly)["summary"]
        row.update(settling_time=summary["settling_time"], flight_time=summary["flight_time"],
                   crashed=bool(summary["crashed"]), error=None)
    except Exception as e:  # a failing flight scores as a crash and is counted, never fatal
        row.update(settling_time=None, flight_time=None, crashed=True, error=f"{type(e).__name__}: {e}")
    row["score"] = flight_score(row["settling_time"], row["crashed"], row["duration"])
    row["cpu_s"] = round(time.process_time() - start, 4)
    return row


def fly_tasks(tasks: list[dict], backend: Backend, store: FlightStore | None, on_row) -> list[dict]:
    """The rows of :func:`fly_task` on ``tasks`` (in order), run by :func:`~impc_gym.utils.parallel.map_tasks`.

    Args:
        tasks: of :func:`flight_tasks` (one ``compile`` for all).
        backend: where they fly.
        store: the flight store (read here before dispatch, written here as rows come), or ``None``.
        on_row: ``(index, row)`` as each row comes.
    """
    if store is None:
        return map_tasks(fly_task, tasks, backend, on_result=on_row)
    with _compiling(all(task["compile"] for task in tasks)):  # the engine the workers will fly
        shipped = [store.ship(task) for task in tasks]
    rows: list[dict] = [{} for _ in tasks]

    def keep(index: int, outcome: dict) -> None:
        rows[index] = store.keep(outcome)
        on_row(index, rows[index])

    map_tasks(stored_worker(fly_task), shipped, backend, on_result=keep)
    return rows


def flight_tasks(space: ControllerSpace, params: dict, scenarios: list[dict], compile_functions: bool) -> list[dict]:
    """The tasks of :func:`fly_task` that fly the settings of ``params`` (a trial's searched fields) on
    every scenario of ``scenarios``.

    Args:
        space: the study's entry.
        params: the trial's parameters.
        scenarios: the scenario dicts.
        compile_functions: compile the controller's functions to C (else CasADi's virtual machine).
    """
    fields = json.loads(strict_json(dataclasses.asdict(space.settings(params))))
    return [{"controller": space.controller, "family": space.family, "fields": fields, "compile": compile_functions,
             "index": i, "scenario": s} for i, s in enumerate(scenarios)]


def _compiling(compile_functions: bool):
    """The context a flight is built and flown in: compiled functions, or CasADi's virtual machine."""
    return contextlib.nullcontext() if compile_functions else interpreted()


def _settings_fields(fields: dict) -> dict:
    """A settings dict as JSON carries it, with the attitude response rebuilt as its dataclass."""
    out = dict(fields)
    if isinstance(out.get("attitude_response"), dict):
        out["attitude_response"] = AttitudeResponse(**out["attitude_response"])
    return out


def solver_agreement(space: ControllerSpace, settings: MPCSettings, scenarios: list[dict]) -> float:
    """Largest input difference (``u_max``) between the fast cascade and IPOPT on the same problems,
    along IPOPT's flights of ``scenarios`` cut to :data:`AGREEMENT_DURATION` s."""
    worst = 0.0
    with _compiling(space.compile):
        flown = flown_settings(space.controller, settings)
        fast, reference = make_controller(space.controller, settings=flown), ReferenceCascadeMPC(settings=flown)
        for scenario in scenarios:
            short = Scenario.from_dict({**scenario, "duration": min(AGREEMENT_DURATION, scenario["duration"])})
            worst = max(worst, max_input_difference(fast, reference, run_flight(short, reference)))
    return worst


# ---------------------------------------------------------------------------------------------- the study
@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """What ``impc-tune`` was asked (its options, see :func:`impc_gym.cli.tune.build_parser`)."""

    controller: str
    out: Path
    trials: int = DEFAULT_TRIALS
    scenarios: str = DEFAULT_SCENARIOS
    validation: int = DEFAULT_VALIDATION
    seed: int = 0
    spaces: Path = SPACES_FILE
    store: bool = True
    run: RunOptions = RunOptions()

    def __post_init__(self) -> None:
        if not 1 <= self.trials <= MAX_TRIALS:
            raise ValueError(f"--trials must be an integer in [1, {MAX_TRIALS}], got {self.trials}")
        if self.run.resume and self.run.overwrite:
            raise ValueError("--resume continues the study in --out, --overwrite moves it aside: choose one")
        if not 0 <= self.validation <= MAX_SCENARIOS:
            raise ValueError(f"--validation must be an integer in [0, {MAX_SCENARIOS}], got {self.validation}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")


def _study_folder(config: TuneConfig, out: Path, asked: dict) -> Path:
    """Apply the output-folder rule to ``out``, the absolute path of ``config.out`` (module docstring,
    :func:`impc_gym.utils.files.check_output`) and write ``study.json``; returns the folder to write through."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, not a study folder")
    held = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    check_output(out, held, config.run.resume, config.run.overwrite, "a study")
    if config.run.resume:
        if not (out / "study.json").is_file():
            raise ValueError(f"--resume: {out / 'study.json'} does not exist (no study in {out})")
        before = read_json(out / "study.json", "study file")
        differ = [k for k in asked if before.get(k) != asked[k]]
        if differ:
            # the search-space entry and the scenarios' hashes are named, not printed
            shown = ", ".join(f"{k} {before.get(k)!r}" for k in differ if k in ("controller", "scenarios", "seed"))
            raise ValueError(f"--resume: {out} holds a study of other {', '.join(differ)}"
                             f"{f' ({shown})' if shown else ''}; continue it with the same options, or start another "
                             "--out")
        return check_writable_dir(out)
    folder = prepare_output(out, held, config.run.overwrite, "a study")
    atomic_write_text(folder / "study.json", strict_json(asked, indent=1))
    return folder


def tune(config: TuneConfig) -> dict:
    """Run (or continue) the study of ``config`` (module docstring); returns its summary."""
    optuna = import_optuna()
    space = load_spaces(config.spaces, only=config.controller)[config.controller]
    backend = config.run.parallel()
    if backend.name == "ray":
        import_ray()
    scenarios = tuning_scenarios(config.scenarios, config.seed)
    asked = {"controller": space.name, "entry": dataclasses.asdict(space), "scenarios": config.scenarios,
             "seed": config.seed, "scenario_sha256": [scenario_sha(s) for s in scenarios]}
    with output_lock(config.out) as folder:
        return _tune_in(config, folder, space, scenarios, asked, backend, optuna)


def _tune_in(config: TuneConfig, folder: Path, space: ControllerSpace, scenarios: list[dict], asked: dict,
             backend: Backend, optuna) -> dict:
    """:func:`tune` in its locked study folder (``folder``, the absolute path of ``config.out``)."""
    out = _study_folder(config, folder, json.loads(strict_json(asked)))
    atomic_write_text(out / "scenarios.json", strict_json(scenarios, indent=1))
    study = optuna.create_study(study_name=STUDY_NAME, storage=f"sqlite:///{out / 'study.db'}", direction="minimize",
                                load_if_exists=True)
    states = optuna.trial.TrialState
    for trial in study.get_trials(deepcopy=False, states=(states.RUNNING,)):
        study.tell(trial.number, state=states.FAIL)  # left running by a killed command: asked again below
    journal = RowAppender(out / "flights.jsonl")
    store = FlightStore() if config.store else None
    try:
        while (done := len(study.get_trials(deepcopy=False, states=(states.COMPLETE,)))) < config.trials:
            if done == 0 and not study.get_trials(deepcopy=False, states=(states.WAITING,)):
                study.enqueue_trial(space.base_params())
            study.sampler = optuna.samplers.TPESampler(seed=seeding.stream_seed(config.seed, seeding.SAMPLER, done,
                                                                                bits=32))
            trial = study.ask()
            params = suggest(trial, space.space)
            tasks = flight_tasks(space, params, scenarios, space.compile)

            def record(index: int, row: dict, number: int = trial.number) -> None:
                journal.write(strict_json({"trial": number, **row}))

            rows = fly_tasks(tasks, backend, store, record)
            attrs = trial_measures(rows)
            for key, value in attrs.items():
                trial.set_user_attr(key, value)
            study.tell(trial, attrs["objective"])
            if config.run.progress:
                print(f"trial {trial.number} ({done + 1}/{config.trials}): objective {attrs['objective']:.3f} s, "
                      f"settled {attrs['settled']}/{len(rows)}, crashed {attrs['crashed']}, "
                      f"errors {attrs['errors']} | {json.dumps(params)}", flush=True)
            write_trials(study, out)
        summary = choose(study, space, scenarios, config, out, journal, store)
    finally:
        journal.close()
    summary["flight_store"] = None if store is None else dataclasses.asdict(store.stats)
    with open(out / "flights.jsonl", encoding="utf-8") as flights:
        summary["flights_flown"] = sum(1 for _ in flights)
    atomic_write_text(out / "summary.json", strict_json(summary, indent=1))
    atomic_write_text(out / "preset.yml", preset_entry(summary))
    if config.run.progress:
        print(strict_json({k: summary[k] for k in ("controller", "preset", "flights", "chosen")}, indent=1))
    return summary


def trial_measures(rows: list[dict]) -> dict:
    """A trial's objective and what it is made of, from its flights."""
    settled = [r["settling_time"] for r in rows if r["settling_time"] is not None and not r["crashed"]]
    reached = [r["flight_time"] for r in rows if r["flight_time"] is not None]
    return {"objective": float(np.mean([r["score"] for r in rows])),
            "mean_settling": float(np.mean(settled)) if settled else None,
            "mean_first_crossing": float(np.mean(reached)) if reached else None,
            "settled": len(settled), "reached": len(reached), "crashed": sum(r["crashed"] for r in rows),
            "errors": sum(r["error"] is not None for r in rows), "cpu_s": round(sum(r["cpu_s"] for r in rows), 2)}


MEASURES = ("objective", "mean_settling", "mean_first_crossing", "settled", "reached", "crashed", "errors", "cpu_s")


def write_trials(study, out: Path) -> None:
    """``trials.csv``: every trial, its state, its measures and its parameters."""
    names = sorted({name for t in study.trials for name in t.params})
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["number", "state", *MEASURES, *names])
    for t in study.trials:
        writer.writerow([t.number, t.state.name, *("" if t.user_attrs.get(k) is None else t.user_attrs[k] for k in MEASURES),
                         *(t.params.get(n, "") for n in names)])
    atomic_write_text(out / "trials.csv", buffer.getvalue())


def choose(study, space: ControllerSpace, scenarios: list[dict], config: TuneConfig, out: Path,
           journal: RowAppender, store: FlightStore | None = None) -> dict:
    """The chosen trial (module docstring) and the study's summary. Each check's outcome is kept in
    ``checks.json`` in ``out``, so a resumed study does not check a trial twice."""
    budget = [t for t in study.trials if t.value is not None][:config.trials]  # the first --trials complete ones
    ranked = sorted(budget, key=lambda t: (t.value, t.number))
    base = budget[0]
    candidates = ranked[:CANDIDATES]
    candidates += [base] if base not in candidates else []  # the base comes last
    checks_file = out / CHECKS_FILE
    checks = read_json(checks_file, "checks file") if checks_file.is_file() else {}
    validation = validation_scenarios(config.validation, config.seed)
    chosen, checked = None, []
    for trial in candidates:
        done = checks.setdefault(str(trial.number), {})
        if validation and done.get("validation", {}).get("asked") != len(validation):
            done["validation"] = validate(space, trial, validation, config, journal, store)
            atomic_write_text(checks_file, strict_json(checks, indent=1))
        valid = not validation or done["validation"]["passed"]
        if valid and space.agreement and "agreement_u_max" not in done:
            done["agreement_u_max"] = solver_agreement(space, space.settings(trial.params),
                                                       scenarios[:AGREEMENT_SCENARIOS])
            atomic_write_text(checks_file, strict_json(checks, indent=1))
        checked.append({"trial": trial.number, "objective": trial.value, **done})
        if valid and (not space.agreement or done["agreement_u_max"] <= AGREEMENT_LIMIT):
            chosen = trial
            break
    if chosen is None:
        raise ValueError(f"neither the {CANDIDATES} best trials nor the base pass the checks: {checked}")
    command = " ".join(["impc-tune", "--controller", space.name, "--trials", str(config.trials),
                        "--scenarios", config.scenarios, "--validation", str(config.validation),
                        "--seed", str(config.seed), "--out", str(config.out)])
    return {
        "controller": space.name, "preset": PRESET_NAMES[space.controller], "family": space.family,
        "base": space.base, "fixed": space.fixed, "command": command, "trials": config.trials,
        "scenarios": len(scenarios),
        "flights": config.trials * len(scenarios), "validation_scenarios": len(validation),
        "objective": "mean settling time, s (unsettled: duration + "
                     f"{UNREACHED_PENALTY:g} s; crash: {CRASH_FACTOR:g} x duration)",
        "chosen": {"trial": chosen.number, "params": chosen.params,
                   **{k: chosen.user_attrs.get(k) for k in MEASURES}},
        "base_trial": {"trial": base.number, "params": base.params, **{k: base.user_attrs.get(k) for k in MEASURES}},
        "checked": checked,
    }


def validation_scenarios(count: int, seed: int) -> list[dict]:
    """The validation set: ``count`` scenarios from the VALIDATE stream of ``seed``, drawn in turn from
    each sampler of :data:`VALIDATION_SAMPLERS` with targets up to :data:`STRESS_ALTITUDES` high, and
    pushed to the edges of the vehicle's uncertainty: a mass scale of :data:`STRESS_MASS_SCALES` and a
    wind of :data:`STRESS_WIND` N on each horizontal axis, their signs drawn. A setting is chosen to fly scenarios nobody drew for it, so it is validated where
    tuning scenarios are hardest and a little beyond (module docstring)."""
    rng = seeding.stream_rng(seed, seeding.VALIDATE)
    samplers = [ScenarioSampler.preset(name, altitude_range=STRESS_ALTITUDES) for name in VALIDATION_SAMPLERS]
    scenarios = []
    for index in range(count):
        data = samplers[index % len(samplers)].sample_dict(rng)
        data["mass_scale"] = float(rng.choice(STRESS_MASS_SCALES))
        data["wind"] = [float(sign) * STRESS_WIND for sign in rng.choice((-1.0, 1.0), 2)] + [0.0]
        scenarios.append(Scenario.from_dict(data).to_dict())
    return scenarios


def validate(space: ControllerSpace, trial, scenarios: list[dict], config: TuneConfig, journal: RowAppender,
             store: FlightStore | None = None) -> dict:
    """``trial``'s settings flown on the validation ``scenarios`` (compiled: a hundred flights outweigh a
    compile): it passes when every flight reaches its target without a crash or an error. The flights
    go out :data:`VALIDATION_BATCH` at a time and stop after the first batch with a failure, which
    decides; ``n`` counts the flights flown of the ``asked``."""
    backend = config.run.parallel()

    def record(index: int, row: dict) -> None:
        journal.write(strict_json({"trial": trial.number, "check": "validation", **row}))

    rows: list[dict] = []
    for first in range(0, len(scenarios), VALIDATION_BATCH):
        tasks = flight_tasks(space, trial.params, scenarios[first:first + VALIDATION_BATCH], True)
        for task in tasks:
            task["index"] += first
        rows += fly_tasks(tasks, backend, store, record)
        if any(_failed(row) for row in rows):
            break
    outcome = {"asked": len(scenarios), "n": len(rows), "reached": sum(r["flight_time"] is not None for r in rows),
               "crashed": sum(r["crashed"] for r in rows), "errors": sum(r["error"] is not None for r in rows)}
    outcome["passed"] = len(rows) == len(scenarios) and not any(_failed(row) for row in rows)
    return outcome


def _failed(row: dict) -> bool:
    """Whether a validation flight fails its check: unreached, crashed or raised."""
    return row["flight_time"] is None or row["crashed"] or row["error"] is not None


def preset_entry(summary: dict) -> str:
    """``preset.yml``: the chosen settings as an entry of ``impc_gym/tuned_presets.yml``."""
    chosen = summary["chosen"]
    study = {"command": summary["command"], "trials": summary["trials"], "scenarios": summary["scenarios"],
             "flights": summary["flights"], "objective": round(chosen["objective"], 4),
             "base_objective": round(summary["base_trial"]["objective"], 4)}
    fields = {**summary["fixed"], **chosen["params"]}
    entry = {summary["family"]: {summary["preset"]: {"base": summary["base"], "fields": fields,
                                                      "study": study}}}
    return yaml.safe_dump(entry, sort_keys=False, width=1000)
