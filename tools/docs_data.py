"""The docs' data: each ``docs/data/<name>.json`` is one :data:`SOURCES` entry, the command that made
its raw results (named in every table rendered from it) and how ``python tools/report.py collect``
extracts from those results what the pages show."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from impc_gym.cli.compare import without_times
from impc_gym.controllers.tuned_presets import tuned_presets
from impc_gym.experiments.evaluation.baselines import (
    PROTOCOLS,
    ROLES,
)
from impc_gym.experiments.evaluation.evaluation_report import AGENT_TABLE_ROWS
from impc_gym.utils.files import read_json

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DATA_DIR = DOCS / "data"
README = ROOT / "README.md"
WALL_TIME_KEYS = frozenset({"wall_time_s", "solve_time_s", "figures"})
"""Keys of ``evaluate.py``'s results that change from run to run (times of this machine, file lists):
never committed, never compared."""
def collect_paper(paper_dir: Path) -> dict:
    """What the pages show of ``python evaluate.py``'s ``results.json`` in ``paper_dir``: its flights
    (Tables I-III and the ``t_o`` sweep), without wall times."""
    result = read_json(paper_dir / "results.json", "paper reproduction results")
    keep = ("scenario", "t_os", "alpha", "bound_intervals", "presets", "rows", "sweep", "best_impc_t_o",
            "protocols")
    missing = [key for key in keep if key not in result]
    if missing:
        raise ValueError(f"{paper_dir / 'results.json'}: no {', '.join(missing)}; run python evaluate.py again")
    return without_times({key: result[key] for key in keep}, WALL_TIME_KEYS)


def collect_benchmark(shared_file: Path, tuned_file: Path) -> dict:
    """A benchmark's ``--json`` outputs (one JSON object each) under both protocols, as printed: the
    shared weights' and the tuned presets' run of the same benchmark."""
    runs = {}
    for protocol, path in (("shared", shared_file), ("tuned", tuned_file)):
        runs[protocol] = read_json(path, f"benchmark results ({protocol})")
        if not isinstance(runs[protocol], dict) or runs[protocol].get("protocol") != protocol:
            raise ValueError(f"{path}: not the --json output of a benchmark run with --protocol {protocol}")
    return runs


def collect_baselines(paper_dir: Path, random_dir: Path, fresh_dir: Path) -> dict:
    """The baselines page's data from the three evaluations' ``results.json``: the paper circle's flights
    of both protocols, the random scenarios' per-method summary and paired comparisons (seed 2026's, and
    :data:`FRESH_SEED`'s in ``fresh``), and the tuned presets' studies (``impc_gym/tuned_presets.yml``).

    Raises:
        ValueError: a results file without the protocols' data (made before both protocols existed).
    """
    paper = read_json(paper_dir / "results.json", "paper reproduction results")
    if "protocols" not in paper:
        raise ValueError(f"{paper_dir}: results without both protocols; run evaluate.py again")
    keep = ("flight_time", "settling_time", "reached", "crashed", "t_o", "preset")
    circle = {protocol: {role: {k: row[k] for k in keep} for role, row in rows.items()}
              for protocol, rows in paper["protocols"].items()}
    return {
        "paper_circle": {"scenario": paper["scenario"], "flights": circle},
        "random": _random_baselines(random_dir),
        "fresh": _random_baselines(fresh_dir),
        "tuning": {role: {"preset": b.preset, **tuned_presets(b.family)[b.preset]["study"],
                          "fields": tuned_presets(b.family)[b.preset]["fields"]}
                   for role, b in PROTOCOLS["tuned"].items()},
    }


def _random_baselines(random_dir: Path) -> dict:
    """One random-scenario evaluation's baselines: per protocol and role, the summary, and the paired
    comparisons."""
    random = read_json(random_dir / "results.json", "policy evaluation results")
    if "protocols" not in random:
        raise ValueError(f"{random_dir}: results without both protocols; run evaluate.py policies again")
    methods = {protocol: dict(pairs) for protocol, pairs in (
        ("shared", {"lqr": "lqr", "mpc": "mpc", "nmpc": "nmpc", "best_ji": "best_fixed"}),
        ("tuned", {role: f"{role}:tuned" for role in ROLES}))}
    summary = random["summary"]
    per_method = {protocol: {role: {k: summary[method].get(k) for k in ("flight_time", "settling_time", "success_rate",
                                                                         "crash_rate")}
                             for role, method in pairs.items() if method in summary}
                  for protocol, pairs in methods.items()}
    return {"spec": random["scenarios_spec"], "seed": random["seed"], "n": random["n_scenarios"],
            "best_fixed_t_o": random["tuning"]["best_fixed_t_o"], "tuning_set": random["tuning"]["set"],
            "methods": per_method, "comparisons": random["protocols"]}


def collect_pursuit(knowledge_dir: Path) -> dict:
    """The pursuit page's data from ``evaluate.py knowledge-cost``'s ``results.json`` in
    ``knowledge_dir``: what was flown and the per-baseline summary (not the rows), under
    ``knowledge_cost`` so that the page's other studies can sit beside it."""
    path = knowledge_dir / "results.json"
    result = read_json(path, "knowledge-cost results")
    keep = ("scenarios_spec", "seed", "n_scenarios", "measured_scenarios", "env_kwargs", "tuning", "summary")
    missing = [key for key in keep if key not in result]
    if missing:
        raise ValueError(f"{path}: no {', '.join(missing)}; not the results of evaluate.py knowledge-cost")
    return {"knowledge_cost": {key: result[key] for key in keep}}


def collect_pursuit_landscape(*landscape_dirs: Path) -> dict:
    """The pursuit page's landscapes: each ``evaluate.py landscape`` folder's ``summary.json``, without
    the per-scenario choices of its ceilings (the curves stay in the folder's ``landscape.json``)."""
    summaries = []
    for folder in landscape_dirs:
        summary = read_json(folder / "summary.json", "landscape summary")
        if "table" not in summary:
            raise ValueError(f"{folder / 'summary.json'}: no table; not the summary of evaluate.py landscape")
        for row in summary["table"].values():
            for ceiling in (row or {}).get("ceilings", {}).values():
                ceiling.pop("chosen", None)
        summaries.append(summary)
    return {"landscapes": summaries}


def collect_agents(agents_dir: Path) -> dict:
    """One setting of the agent study: what ``evaluate.py policies --policy`` in ``agents_dir`` flew and the
    summary rows of its table (:data:`~impc_gym.experiments.evaluation.evaluation_report.AGENT_TABLE_ROWS`), without
    the per-scenario rows."""
    path = agents_dir / "results.json"
    result = read_json(path, "agent-study evaluation results")
    keep = ("scenarios_spec", "seed", "n_scenarios", "env_kwargs", "controller_preset", "oracle_step", "tuning", "summary")
    missing = [key for key in keep if key not in result]
    if missing or not any(name.startswith("policy:") for name in result["summary"]):
        raise ValueError(f"{path}: no {', '.join(missing) or 'policy row'}; not the results of evaluate.py policies --policy")
    shown = {f"policy:{row}" for row in AGENT_TABLE_ROWS} | set(AGENT_TABLE_ROWS)
    summary = {name: stats for name, stats in result["summary"].items() if name in shown}
    return {"setting": agents_dir.name, **{key: result[key] for key in keep if key != "summary"}, "summary": summary}


@dataclasses.dataclass(frozen=True)
class Source:
    """One results file of ``docs/data/``: the command(s) that made its raw results, the ``collect``
    options that name those results (option -> default path) and the function that extracts them."""

    name: str
    command: str
    inputs: dict[str, str]
    extract: Callable[..., dict]

    @property
    def path(self) -> Path:
        return DATA_DIR / f"{self.name}.json"


RANDOM_COMMAND = ("python evaluate.py policies --scenarios random:200 --seed 2026 --oracle-step 0.5 --no-bound "
                  "--workers 2 --out results/random200")
FRESH_SEED = 2027
"""The baselines' second evaluation seed, named before it was flown and never drawn by a tuning."""
FRESH_COMMAND = RANDOM_COMMAND.replace("--seed 2026", f"--seed {FRESH_SEED}").replace(
    "results/random200", f"results/random200-seed{FRESH_SEED}")
PURSUIT_COMMAND = ("python evaluate.py knowledge-cost --sampler pursuit --scenarios random:200 --seed 2026 "
                   "--workers 2 --out results/pursuit-knowledge")
PURSUIT_LANDSCAPES = {
    "landscape_cascade": "--env-config pursuit --scenarios random:80",
    "landscape_cascade_in_flight": "--env-config pursuit_in_flight --switch-at 1.0 --scenarios random:80",
    "landscape_nmpc": "--env-config pursuit_nmpc --scenarios random:40 --t-o-step 0.5",
    "landscape_nmpc_in_flight": "--env-config pursuit_nmpc_in_flight --switch-at 1.0 --scenarios random:40 --t-o-step 0.5",
}
"""The pursuit landscapes: ``collect`` option -> ``evaluate.py landscape`` arguments (besides seed, workers, out)."""


def _landscape_out(option: str) -> str:
    return "results/pursuit-" + option.replace("_", "-")


PURSUIT_LANDSCAPE_COMMAND = " && ".join(
    f"python evaluate.py landscape {arguments} --seed 2026 --workers 2 --out {_landscape_out(option)}"
    for option, arguments in PURSUIT_LANDSCAPES.items())
PURSUIT_AGENTS_COMMAND = "python studies/agent_study.py --controller tuned --sampler pursuit --reward flight_time"
AGENTS_COMMAND = "python studies/agent_study.py --controller damped --reward flight_time --agents linucb contextual_gp"
"""The default sampler's agent study: the contextual bandits, LinUCB beside the GP, on the shared weights."""
PURSUIT_GP_COMMAND = f"{PURSUIT_AGENTS_COMMAND} --agents linucb contextual_gp --results results/agents-gp"
"""The pursuit setting's contextual bandits, LinUCB beside the GP, flown after the other agents' table
(its own results folder keeps that table's evaluation as it was)."""
SOURCES = {source.name: source for source in (
    Source("paper", "python evaluate.py", {"paper": "results/paper"}, collect_paper),
    Source("bench", "python benchmarks/bench.py --json > results/bench.json && "
           "python benchmarks/bench.py --json --protocol tuned > results/bench-tuned.json",
           {"bench": "results/bench.json", "bench_tuned": "results/bench-tuned.json"}, collect_benchmark),
    Source("bench_nmpc", "python benchmarks/bench_nmpc.py --json > results/bench_nmpc.json && "
           "python benchmarks/bench_nmpc.py --json --protocol tuned > results/bench_nmpc-tuned.json",
           {"bench_nmpc": "results/bench_nmpc.json", "bench_nmpc_tuned": "results/bench_nmpc-tuned.json"},
           collect_benchmark),
    Source("baselines", f"python evaluate.py && {RANDOM_COMMAND} && {FRESH_COMMAND}",
           {"paper": "results/paper", "random": "results/random200", "fresh": f"results/random200-seed{FRESH_SEED}"},
           collect_baselines),
    Source("pursuit", PURSUIT_COMMAND, {"pursuit_knowledge": "results/pursuit-knowledge"}, collect_pursuit),
    Source("pursuit_landscape", PURSUIT_LANDSCAPE_COMMAND, {option: _landscape_out(option) for option in PURSUIT_LANDSCAPES},
           collect_pursuit_landscape),
    Source("agents", AGENTS_COMMAND, {"agents": "results/agents/damped-flight_time"}, collect_agents),
    Source("pursuit_agents", PURSUIT_AGENTS_COMMAND, {"pursuit_agents": "results/agents/tuned-pursuit-flight_time"},
           collect_agents),
    Source("pursuit_gp", PURSUIT_GP_COMMAND, {"pursuit_gp": "results/agents-gp/tuned-pursuit-flight_time"},
           collect_agents),
)}
"""Every results file of ``docs/data/``, by name."""


def collect(name: str, paths: dict[str, Path]) -> dict:
    """The data of :data:`SOURCES` ``[name]`` from the raw results at ``paths`` (its inputs' options),
    with the command that made them."""
    source = SOURCES[name]
    return {"command": source.command, **source.extract(*(paths[option] for option in source.inputs))}


# ------------------------------------------------------------------ tables


def load_data(data_dir: Path = DATA_DIR) -> dict[str, dict]:
    """Every committed results file, by :data:`SOURCES` name."""
    return {name: read_json(data_dir / f"{name}.json", f"{name} results") for name in SOURCES}


