"""The baselines' results as committed data, and the pages rendered from it, so no number is copied by hand.

    python -m impc_gym.report collect --paper results/paper --random results/random200 \\
        --out docs/data/baselines.json        # extract what the pages show from two evaluations
    python -m impc_gym.report render             # rewrite docs/baselines.md and README's block from it
    python -m impc_gym.report check              # exit 1 if a page differs from its rendering (CI's test)

``collect`` reads the ``results.json`` of ``python evaluate.py`` (the paper circle: Table III's flights of
both protocols) and of ``python evaluate.py --scenarios random:N`` (the per-method summary of the
baselines and the paired comparisons of both protocols), with the tuned presets' studies
(``impc_gym/tuned_presets.yml``), into one small JSON file. ``render`` turns that file into the page
``docs/baselines.md`` and the block between ``<!-- baselines:begin -->`` and ``<!-- baselines:end -->``
of ``README.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from impc_gym.controllers.tuned_presets import tuned_presets
from impc_gym.experiments.baselines import COMPARISONS, METRICS, PROTOCOL_LABELS, PROTOCOLS, ROLE_LABELS, ROLES
from impc_gym.utils.files import atomic_write_text, read_json, strict_json

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data" / "baselines.json"
PAGE = ROOT / "docs" / "baselines.md"
README = ROOT / "README.md"
BEGIN, END = "<!-- baselines:begin -->", "<!-- baselines:end -->"
PAPER_FLIGHT_TIMES = {"lqr": 2.83, "mpc": 2.75, "best_ji": 2.42}
"""The paper's Table II for the roles it has (IMPC at its t_o = 2.4)."""


def collect(paper_dir: Path, random_dir: Path) -> dict:
    """The pages' data from the two evaluations' ``results.json`` (module docstring).

    Raises:
        ValueError: a results file without the protocols' data (made before both protocols existed).
    """
    paper = read_json(paper_dir / "results.json", "paper reproduction results")
    random = read_json(random_dir / "results.json", "policy evaluation results")
    if "protocols" not in paper or "protocols" not in random:
        raise ValueError(f"{paper_dir} / {random_dir}: results without both protocols; run evaluate.py again")
    keep = ("flight_time", "settling_time", "reached", "crashed", "t_o", "preset")
    circle = {protocol: {role: {k: row[k] for k in keep} for role, row in rows.items()}
              for protocol, rows in paper["protocols"].items()}
    methods = {protocol: dict(pairs) for protocol, pairs in (
        ("shared", {"lqr": "lqr", "mpc": "mpc", "nmpc": "nmpc", "best_ji": "best_fixed"}),
        ("tuned", {role: f"{role}:tuned" for role in ROLES}))}
    summary = random["summary"]
    per_method = {protocol: {role: {k: summary[method].get(k) for k in ("flight_time", "settling_time", "success_rate",
                                                                         "crash_rate")}
                             for role, method in pairs.items() if method in summary}
                  for protocol, pairs in methods.items()}
    return {
        "paper_circle": {"scenario": paper["scenario"], "flights": circle},
        "random": {"spec": random["scenarios_spec"], "seed": random["seed"], "n": random["n_scenarios"],
                   "best_fixed_t_o": random["tuning"]["best_fixed_t_o"], "tuning_set": random["tuning"]["set"],
                   "methods": per_method, "comparisons": random["protocols"]},
        "tuning": {role: {"preset": b.preset, **tuned_presets(b.family)[b.preset]["study"],
                          "fields": tuned_presets(b.family)[b.preset]["fields"]}
                   for role, b in PROTOCOLS["tuned"].items()},
    }


def _num(value, fmt: str = "{:.2f}") -> str:
    return "—" if value is None else fmt.format(value)


def _ci(stat, fmt: str = "{:.2f}") -> str:
    if not stat or stat.get("mean") is None:
        return "—"
    return f"{fmt.format(stat['mean'])} [{_num(stat['lo'], fmt)}, {_num(stat['hi'], fmt)}]"


def circle_table(data: dict) -> str:
    """The paper circle: each protocol's baselines, first crossing / settling time (s)."""
    flights = data["paper_circle"]["flights"]
    lines = ["| protocol | " + " | ".join(ROLE_LABELS[r] for r in ROLES) + " |", "|" + "---|" * (len(ROLES) + 1)]
    for protocol, rows in flights.items():
        cells = []
        for role in ROLES:
            row = rows[role]
            first = "not reached" if row["flight_time"] is None else _num(row["flight_time"])
            cells.append(f"{first} / {_num(row['settling_time'])}" + (" (crashed)" if row["crashed"] else ""))
        lines.append(f"| {PROTOCOL_LABELS[protocol]} | " + " | ".join(cells) + " |")
    lines.append("| paper (flight time) | " + " | ".join(_num(PAPER_FLIGHT_TIMES.get(r)) for r in ROLES) + " |")
    return "\n".join(lines)


def random_table(data: dict) -> str:
    """The random scenarios: each protocol's baselines, mean [95 % BCa CI]."""
    methods = data["random"]["methods"]
    lines = ["| protocol | baseline | first crossing (s, reached) | settling (s, settled) | reached | crashed |",
             "|---|---|---|---|---|---|"]
    for protocol, roles in methods.items():
        for role in ROLES:
            if role in roles:
                s = roles[role]
                lines.append(f"| {PROTOCOL_LABELS[protocol]} | {ROLE_LABELS[role]} | {_ci(s['flight_time'])} | "
                             f"{_ci(s['settling_time'])} | {_ci(s['success_rate'], '{:.0%}')} | "
                             f"{_ci(s['crash_rate'], '{:.0%}')} |")
    return "\n".join(lines)


def comparison_table(data: dict) -> str:
    """The random scenarios' paired differences under both protocols."""
    comparisons = data["random"]["comparisons"]
    lines = ["| difference (s, paired, scored) | metric | " + " | ".join(PROTOCOL_LABELS[p] for p in comparisons) + " |",
             "|" + "---|" * (2 + len(comparisons))]
    for first, second in COMPARISONS:
        for metric in METRICS:
            cells = [_ci((comparisons[p].get(f"{first}-{second}") or {}).get(metric)) for p in comparisons]
            lines.append(f"| {ROLE_LABELS[first]} − {ROLE_LABELS[second]} | {metric.replace('_', ' ')} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def budget_table(data: dict) -> str:
    """What each tuned preset's study used, and the command that regenerates it."""
    lines = ["| baseline | preset | flights (trials x scenarios) | objective (s): base -> tuned | command |",
             "|---|---|---|---|---|"]
    for role, study in data["tuning"].items():
        lines.append(f"| {ROLE_LABELS[role]} | `{study['preset']}` | {study['flights']} ({study['trials']} x "
                     f"{study['scenarios']}) | {study['base_objective']:.3f} -> {study['objective']:.3f} | "
                     f"`{study['command']}` |")
    return "\n".join(lines)


def render_block(data: dict) -> str:
    """README's block: the protocol in five lines, both tables, the commands."""
    r = data["random"]
    return "\n".join([
        "**The tuning protocol** (`impc-tune`, `impc_gym/controller_spaces.yml`):",
        "1. every controller (LQR, cascade MPC, NMPC) and the best fixed `J_i` on top of the tuned MPC / NMPC "
        "(`t_o`, `alpha`, `q_i`) is searched over ranges fixed, with their reasons, before any search;",
        "2. on the same tuning scenarios (TUNE seed stream; never an evaluation scenario, never the paper circle);",
        "3. by one objective, mean settling time (never settled: duration + 1 s; crash: 2 x duration);",
        "4. with one budget, the same number of closed-loop flights each (trial 0 is the hand-made preset);",
        "5. Optuna TPE, seeded, resumable; the choice must fly 300 validation scenarios with every target reached "
        "and no crash, and a cascade's must agree with IPOPT to 1e-4 `u_max`.",
        "",
        "**Paper circle** (`python evaluate.py`; first crossing / settling time, s):",
        "",
        circle_table(data),
        "",
        f"**{r['spec']}, seed {r['seed']}** (`python evaluate.py --scenarios {r['spec']} --seed {r['seed']} "
        "--oracle-step 0.5 --no-bound --workers 2 --out results/random200`), paired differences, each flight "
        "scored as the objective scores it (negative: the first is faster), mean [95 % BCa CI]:",
        "",
        comparison_table(data),
        "",
        "Tuning budgets: " + "; ".join(f"{ROLE_LABELS[role]} {s['flights']} flights"
                                       for role, s in data["tuning"].items())
        + ". Every figure and command: [docs/baselines.md](docs/baselines.md).",
    ])


def render_page(data: dict) -> str:
    """``docs/baselines.md``."""
    r = data["random"]
    return "\n".join([
        "# Baselines under both protocols",
        "",
        "Rendered by `python -m impc_gym.report render` from `docs/data/baselines.json` (made by "
        "`python -m impc_gym.report collect`); do not edit by hand.",
        "",
        "* **shared weights** (the structure ablation): the LQR flies the cascade MPC's `damped` weights, the NMPC "
        "its defaults (whose `q` and `q_v` are the cascade's), IMPC the paper's `alpha` and `q_i` (on the circle at "
        "the paper's `t_o = 2.4`; on random scenarios at the `t_o` that is best on the evaluation's tuning set).",
        "* **each tuned** (the fair comparison): the presets of `impc-tune`, one protocol and one budget for all "
        "(`impc_gym/tuning.py`).",
        "",
        "## The tuned presets",
        "",
        budget_table(data),
        "",
        "## The paper circle",
        "",
        "`python evaluate.py` (10-s flights), first crossing / settling time (s):",
        "",
        circle_table(data),
        "",
        f"## {r['n']} random scenarios",
        "",
        f"`python evaluate.py --scenarios {r['spec']} --seed {r['seed']} --oracle-step 0.5 --no-bound --workers 2 "
        f"--out results/random200` (shared best fixed `t_o = {r['best_fixed_t_o']:g}` from the tuning set "
        f"{r['tuning_set']}):",
        "",
        random_table(data),
        "",
        "Paired differences (first − second), each flight scored as the tuning objective scores it (never "
        "reached or settled: duration + 1 s; crash: 2 x duration); negative: the first is faster:",
        "",
        comparison_table(data),
        "",
    ])


def replace_block(text: str, block: str, where: Path) -> str:
    """``text`` with the part between :data:`BEGIN` and :data:`END` replaced by ``block``."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"{where}: needs one {BEGIN} line and, after it, one {END} line")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{block}\n{END}{tail}"


def rendered(data_path: Path = DATA) -> dict[Path, str]:
    """``{page: its text as rendered from the data}``."""
    data = read_json(data_path, "baselines results")
    return {PAGE: render_page(data), README: replace_block(README.read_text(encoding="utf-8"), render_block(data), README)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m impc_gym.report", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    grab = sub.add_parser("collect", help="extract the pages' data from two evaluations")
    grab.add_argument("--paper", type=Path, default=Path("results/paper"))
    grab.add_argument("--random", type=Path, default=Path("results/random200"))
    grab.add_argument("--out", type=Path, default=DATA)
    sub.add_parser("render", help="rewrite the pages from the data")
    sub.add_parser("check", help="exit 1 if a page differs from its rendering")
    args = parser.parse_args(argv)
    try:
        if args.command == "collect":
            args.out.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(args.out, strict_json(collect(args.paper, args.random), indent=1))
            print(f"wrote {args.out}")
        elif args.command == "render":
            for page, text in rendered().items():
                atomic_write_text(page, text)
                print(f"wrote {page}")
        else:
            stale = [str(page) for page, text in rendered().items() if page.read_text(encoding="utf-8") != text]
            if stale:
                print(f"stale: {', '.join(stale)}; run python -m impc_gym.report render")
                return 1
    except ValueError as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
