"""The docs' rendered parts: every results table and block, made from the data of
``docs/data/`` (:mod:`docs_data`), and the CLI reference, made from the commands' own ``--help``."""

from __future__ import annotations

import contextlib
import io
import os
import sys
import textwrap
from collections.abc import Callable

from docs_data import FRESH_COMMAND, FRESH_SEED, RANDOM_COMMAND, SOURCES

from impc_gym.cli.evaluate import COMMANDS as EVALUATE_COMMANDS
from impc_gym.cli.evaluate import main as evaluate_command
from impc_gym.cli.train import cli as train_command
from impc_gym.cli.tune import cli as tune_command
from impc_gym.experiments.common.ceilings import QUALIFYING_GAIN_PCT, qualifies
from impc_gym.experiments.common.stats import above_zero, format_interval, format_rate_stat
from impc_gym.experiments.evaluation.baselines import (
    COMPARISONS,
    METRICS,
    PROTOCOL_LABELS,
    ROLE_LABELS,
    ROLES,
)
from impc_gym.experiments.evaluation.evaluation_report import agent_table, agent_verdict
from impc_gym.experiments.evaluation.reproduction import table_i, table_i_header, table_ii, table_iii
from impc_gym.experiments.studies.knowledge_cost import knowledge_cost_table
from impc_gym.experiments.studies.landscape_report import combined_table, controller_label, feature_set

PAPER_FLIGHT_TIMES = {"lqr": 2.83, "mpc": 2.75, "best_ji": 2.42}
"""The paper's Table II for the roles it has (IMPC at its t_o = 2.4)."""
CLI_COMMANDS = (("python train.py", "train.py", train_command, ()),
                ("python evaluate.py", "evaluate.py", evaluate_command, ()),
                ("python tune.py", "tune.py", tune_command, ()))
"""The commands of the CLI reference (``docs/cli.md``): how it is typed, its program name, the function
``train.py`` / ``evaluate.py`` / ``tune.py`` call with ``argv``, and the words before ``--help`` (a
sub-command)."""
EVALUATE_CLI = tuple((f"python evaluate.py {name}", "evaluate.py", evaluate_command, (name,))
                     for name in EVALUATE_COMMANDS)
"""The commands of ``evaluate.py`` (``docs/cli-evaluate.md``), as :data:`CLI_COMMANDS`."""
HELP_COLUMNS = "100"
"""The terminal width the CLI reference is rendered at, so it does not depend on the terminal."""


# ------------------------------------------------------------------ collect: raw results -> docs/data


def _num(value, fmt: str = "{:.2f}") -> str:
    return "—" if value is None else fmt.format(value)


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table of ``header`` and ``rows`` (cells as text)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def wrapped(command: str, width: int = 96) -> str:
    """``command`` broken at spaces into shell continuation lines of at most ``width`` characters."""
    lines, line = [], ""
    for word in command.split(" "):
        if line and len(line) + 1 + len(word) > width - 2:
            lines.append(line + " \\")
            line = "    " + word
        else:
            line = f"{line} {word}" if line else word
    return "\n".join([*lines, line])


def made_by(command: str, name: str) -> str:
    """What follows a table: the command whose results it shows, then how they reach the page."""
    return "\n".join([f"Made by (then `python tools/report.py collect {name}` and `render`):", "", "```bash",
                      *(wrapped(part) for part in command.split(" && ")), "```"])


def circle_table(data: dict) -> str:
    """The paper circle: each protocol's baselines, first crossing / settling time (s)."""
    rows = []
    for protocol, flights in data["paper_circle"]["flights"].items():
        cells = []
        for role in ROLES:
            row = flights[role]
            first = "not reached" if row["flight_time"] is None else _num(row["flight_time"])
            cells.append(f"{first} / {_num(row['settling_time'])}" + (" (crashed)" if row["crashed"] else ""))
        rows.append([PROTOCOL_LABELS[protocol], *cells])
    rows.append(["paper (flight time)", *(_num(PAPER_FLIGHT_TIMES.get(r)) for r in ROLES)])
    return markdown_table(["protocol", *(ROLE_LABELS[r] for r in ROLES)], rows)


def random_table(data: dict, evaluation: str = "random") -> str:
    """The random scenarios of ``data[evaluation]``: each protocol's baselines, mean [95 % BCa CI]."""
    rows = []
    for protocol, roles in data[evaluation]["methods"].items():
        for role in (r for r in ROLES if r in roles):
            s = roles[role]
            rows.append([PROTOCOL_LABELS[protocol], ROLE_LABELS[role], format_interval(s["flight_time"]), format_interval(s["settling_time"]),
                         format_rate_stat(s["success_rate"], f"{protocol} {role} success_rate"),
                         format_rate_stat(s["crash_rate"], f"{protocol} {role} crash_rate")])
    return markdown_table(["protocol", "baseline", "first crossing (s, reached)", "settling (s, settled)",
                           "reached (% [Wilson 95 % CI])", "crashed (% [Wilson 95 % CI])"], rows)


def difference(comparisons: dict, first: str, second: str, metric: str) -> str:
    """One paired difference of a protocol's ``comparisons`` (``first`` − ``second`` in ``metric``),
    formatted; ``—`` when the evaluation has no such pair."""
    return format_interval((comparisons.get(f"{first}-{second}") or {}).get(metric))


def comparison_table(data: dict, evaluations: tuple[str, ...] = ("random",)) -> str:
    """The random scenarios' paired differences: a column per protocol of each evaluation in
    ``evaluations`` (``"random"``, seed 2026's; ``"fresh"``, :data:`docs_data.FRESH_SEED`'s), each
    column named with its seed when there is more than one."""
    columns = [(evaluation, protocol) for evaluation in evaluations for protocol in data[evaluation]["comparisons"]]

    def label(evaluation: str, protocol: str) -> str:
        return PROTOCOL_LABELS[protocol] + (f", seed {data[evaluation]['seed']}" if len(evaluations) > 1 else "")

    rows = [[f"{ROLE_LABELS[first]} − {ROLE_LABELS[second]}", metric.replace("_", " "),
             *(difference(data[e]["comparisons"][p], first, second, metric) for e, p in columns)]
            for first, second in COMPARISONS for metric in METRICS]
    return markdown_table(["difference (s)", "metric", *(label(e, p) for e, p in columns)], rows)


def crash_counts(evaluation: dict) -> str:
    """One evaluation's crashes by protocol: the baselines apart from the most common count by name,
    then "the others" (or "all")."""
    parts = []
    for protocol, roles in evaluation["methods"].items():
        groups: dict[str, list[str]] = {}
        for role in (x for x in ROLES if x in roles):
            groups.setdefault(format_rate_stat(roles[role]["crash_rate"], f"{protocol} {role} crash_rate"),
                              []).append(ROLE_LABELS[role])
        common = max(groups, key=lambda rate: len(groups[rate]))
        named = [f"{', '.join(labels)} {rate}" for rate, labels in groups.items() if rate != common]
        parts.append(f"{PROTOCOL_LABELS[protocol]}: " + ", ".join([*named, f"{'the others' if named else 'all'} {common}"]))
    return "; ".join(parts)


def crash_sentence(data: dict, evaluations: tuple[str, ...] = ("random",)) -> str:
    """The crashes of every baseline on the random scenarios of each evaluation in ``evaluations``
    (:func:`crash_counts`, as count (rate [95 % Wilson CI])), said once for all seeds when they are
    the same; wrapped at the README's width."""
    seeds = [data[evaluation]["seed"] for evaluation in evaluations]
    counts = [crash_counts(data[evaluation]) for evaluation in evaluations]
    if len(seeds) > 1 and len(set(counts)) == 1:
        said = [f"seeds {' and '.join(map(str, seeds))}, {counts[0]}"]
    else:
        said = [f"seed {seed}, {text}" for seed, text in zip(seeds, counts)]
    return textwrap.fill(f"Crashes on {data[evaluations[0]]['spec']}, count (% [95 % Wilson CI]): " + "; ".join(said) + ".",
                         width=100)


def fresh_sentence(data: dict) -> str:
    """The fresh seed's paired differences of the tuned cascade baselines (MPC − LQR, best fixed
    ``J_i`` − MPC), in one sentence wrapped at the README's width (its whole table is on the
    baselines page)."""
    fresh = data["fresh"]
    comparisons = fresh["comparisons"]["tuned"]
    parts = [f"{ROLE_LABELS[first]} − {ROLE_LABELS[second]} "
             + " / ".join(difference(comparisons, first, second, metric) for metric in METRICS)
             for first, second in (("mpc", "lqr"), ("best_ji", "mpc"))]
    return textwrap.fill(f"**Seed {fresh['seed']}**, named before it was flown, each tuned (first crossing / settling, s): "
                         + "; ".join(parts) + ".", width=100)


def budget_table(data: dict) -> str:
    """What each tuned preset's study used, and the command that regenerates it."""
    rows = [[ROLE_LABELS[role], f"`{study['preset']}`", f"{study['flights']} ({study['trials']} x {study['scenarios']})",
             f"{study['base_objective']:.3f} -> {study['objective']:.3f}", f"`{study['command']}`"]
            for role, study in data["tuning"].items()]
    return markdown_table(["baseline", "preset", "flights (trials x scenarios)", "objective (s): base -> tuned",
                           "command"], rows)


def paper_tables(data: dict) -> str:
    """The reproduction's Tables I (per preset), II and III, as ``results.md`` has them."""
    rows = data["rows"]
    parts = []
    for preset in data["presets"]:
        mine = [r for r in rows if r.get("preset") in (preset, None)]
        parts += [f"**Table I (`{preset}`)**: tracking error, MPC vs IMPC at its best `t_o` (per-axis sum and "
                  "minimum of |error| over the 0.01-s control steps).", "",
                  markdown_table(table_i_header(mine), table_i(mine)), ""]
    parts += ["**Table II**: flight time (s), the first time the error is below 1 cm on x, y and z at once; "
              "the bounds are the time-optimal intercept and rendezvous.", "",
              markdown_table(*table_ii(rows)), "",
              "**Table III**: the baselines under both protocols, first crossing / settling time (s), and their "
              "paired differences (first / settling), scored as the tuning objective scores a flight.", "",
              markdown_table(*table_iii(data["protocols"])), "", made_by(data["command"], "paper")]
    return "\n".join(parts)


def sweep_table(data: dict) -> str:
    """The reproduction's fine ``t_o`` sweep: per preset, first crossing / settling time at each ``t_o``."""
    header = ["t_o (s)", *(f"`{preset}`" for preset in data["sweep"])]
    t_os = next(iter(data["sweep"].values()))["t_o"]
    rows = [[f"{t_o:g}", *(f"{_num(curve['flight_time'][k])} / {_num(curve['settling_time'][k])}"
                           for curve in data["sweep"].values())] for k, t_o in enumerate(t_os)]
    return "\n".join(["First crossing / settling time (s) of IMPC at every `t_o` of the sweep:", "",
                      markdown_table(header, rows), "", made_by(data["command"], "paper")])


BENCHMARK_FIGURES = {
    "impc_t_o": "IMPC's `t_o` (s)",
    "impc_flight_ms": "IMPC flight, 5 s of the paper's scenario (ms)",
    "mpc_flight_ms": "MPC flight (ms)",
    "lqr_flight_ms": "LQR flight (ms; its law runs in Python)",
    "nmpc_flight_ms": "NMPC flight, 5 s of the paper's scenario (ms)",
    "nmpc_impc_flight_ms": "NMPC-IMPC flight (ms)",
    "paper_literal_impc_flight_ms": "`paper_literal` IMPC flight (ms), the machine's yardstick",
    "reference_impc_flight_ms": "the same IMPC flight with IPOPT (ms)",
    "speedup_vs_ipopt": "speed-up over IPOPT, same run",
    "max_input_diff": "largest input difference, fast vs IPOPT from the same state (fraction of `u_max`)",
    "closed_loop_max_input_diff": "largest input difference of the two closed loops (fraction of `u_max`)",
    "flight_time_fast": "paper circle, first crossing of the fast closed loop (s)",
    "flight_time_ipopt": "paper circle, first crossing of the IPOPT closed loop (s)",
    "flight_time_difference": "their difference (s)",
    "same_flight_time": "the two closed loops' first crossings are equal",
    "ipopt_failures": "IPOPT failures (last iterate used)",
    "solve_us": "one control step: median, p99, max (us)",
    "outer_solve_us": "the outer (position + altitude) solves alone (us)",
    "horizon_scaling": "IMPC flight (ms) and median step (us) for horizon N",
    "impc_flight_ms/yardstick": "the IMPC flight in `paper_literal` flights (same run)",
    "nmpc_impc_flight_ms/yardstick": "the NMPC-IMPC flight in `paper_literal` flights (same run)",
}
"""What each figure of the benchmarks' ``--json`` output is (their docstrings say more)."""
BENCHMARK_TARGETS = {
    "bench": {"impc_flight_ms": "<= 40", "speedup_vs_ipopt": ">= 30", "max_input_diff": "<= 1e-4",
              "same_flight_time": "true"},
    "bench_nmpc": {"nmpc_impc_flight_ms": "<= 200", "speedup_vs_ipopt": ">= 10", "flight_time_difference": "<= 0.02",
                   "solve_us.p99": "<= 5000"},
}
"""The targets the benchmarks' docstrings set, by results file and dotted ``--json`` key."""
BENCHMARK_FLIGHTS = {"bench": "impc_flight_ms", "bench_nmpc": "nmpc_impc_flight_ms"}
"""The flight whose time each benchmark's target bounds: the pages show it also as a multiple of the
same run's ``paper_literal`` flight, which a shared machine's load slows alike."""


def _flat(key: str, value) -> list[tuple[str, object]]:
    """``(dotted key, leaf)`` pairs of a nested ``--json`` value."""
    if isinstance(value, dict):
        return [pair for sub, v in value.items() for pair in _flat(f"{key}.{sub}", v)]
    return [(key, value)]


def _value(value) -> str:
    if isinstance(value, bool) or value is None:
        return {True: "true", False: "false", None: "—"}[value]
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def benchmark_table(data: dict, name: str) -> str:
    """A benchmark's ``--json`` figures (the results file ``name``) under both protocols: what each
    is, its key, the value measured with the shared weights and with the tuned presets (one run each),
    and its target."""
    runs = {protocol: {flat: leaf for key, value in run.items() if key not in ("protocol", "presets")
                       for flat, leaf in _flat(key, value)}
            for protocol, run in data.items() if protocol != "command"}
    flight = BENCHMARK_FLIGHTS[name]
    for figures in runs.values():  # the figure of the target in the machine's yardstick, this run's own
        figures[f"{flight}/yardstick"] = figures[flight] / figures["paper_literal_impc_flight_ms"]
    keys = list(dict.fromkeys(key for figures in runs.values() for key in figures))
    # A figure's description goes on the first row of its keys (``solve_us.median``, ``.p99``, ...).
    firsts = {key: index == 0 or keys[index - 1].split(".")[0] != key.split(".")[0] for index, key in enumerate(keys)}
    rows = [[BENCHMARK_FIGURES.get(key.split(".")[0], "") if firsts[key] else "", f"`{key}`",
             *(_value(figures.get(key)) for figures in runs.values()), BENCHMARK_TARGETS[name].get(key, "")]
            for key in keys]
    presets = "; ".join(f"`{protocol}`: " + ", ".join(f"{role} `{preset}`" for role, preset in run["presets"].items())
                        for protocol, run in data.items() if protocol != "command")
    return "\n".join([f"Presets ({presets}):", "",
                      markdown_table(["figure", "`--json` key", *(f"{p} (one run)" for p in runs), "target"], rows),
                      "", made_by(data["command"], name)])


# ------------------------------------------------------------------ the baselines' page and README block


def baselines_block(data: dict) -> str:
    """README's headline results: the paper circle and the paired differences of both protocols."""
    r = data["random"]
    return "\n".join([
        "**Paper circle** (`python evaluate.py`; first crossing / settling time, s):",
        "",
        circle_table(data),
        "",
        f"**{r['spec']}, seed {r['seed']}**: paired differences, each flight scored as the tuning",
        "objective scores it (negative: the first is faster), mean [95 % BCa CI]:",
        "",
        comparison_table(data),
        "",
        fresh_sentence(data),
        "",
        crash_sentence(data, ("random", "fresh")),
        "",
        made_by(SOURCES["baselines"].command, "baselines"),
    ])


def baselines_page(data: dict) -> str:
    """``docs/baselines.md``."""
    r = data["random"]
    return "\n".join([
        "# Baselines under both protocols",
        "",
        "Rendered by `python tools/report.py render` from `docs/data/baselines.json` (made by "
        "`python tools/report.py collect baselines` from the results of "
        f"`{SOURCES['baselines'].command}`); do not edit by hand.",
        "",
        "* **shared weights** (the structure ablation): the LQR flies the cascade MPC's `damped` weights, the NMPC "
        "its defaults (whose `q` and `q_v` are the cascade's), IMPC the paper's `alpha` and `q_i` (on the circle at "
        "the paper's `t_o = 2.4`; on random scenarios at the `t_o` that is best on the evaluation's tuning set).",
        "* **each tuned** (the fair comparison): the presets of `python tune.py`, one protocol and one budget for "
        "all ([the tuning protocol](evaluation.md#tuning-the-controllers-python-tunepy)).",
        "",
        "## The tuned presets",
        "",
        budget_table(data),
        "",
        "**Robustness in the protocol.** A study's chosen trial must fly 1,000 validation scenarios, every "
        "target reached without a crash, or the next best trial is checked: the VALIDATE seed stream, the "
        "`default` and `wide` samplers in turn, targets up to 3 m high, the mass scale at 0.75 or 1.25 and a wind "
        "of 0.5 N on each horizontal axis, harder than any scenario a tuning or an evaluation draws. None of "
        "1,000 crashing bounds the crash rate there below 0.3 % at 95 %; the rule is the same for every controller "
        "and was fixed before the studies above were run "
        "([why](evaluation.md#tuning-the-controllers-python-tunepy)).",
        "",
        "## The paper circle",
        "",
        "`python evaluate.py` (10-s flights), first crossing / settling time (s):",
        "",
        circle_table(data),
        "",
        f"## {r['n']} random scenarios",
        "",
        f"`{RANDOM_COMMAND}` (shared best fixed `t_o = {r['best_fixed_t_o']:g}` from the tuning set "
        f"{r['tuning_set']}):",
        "",
        random_table(data),
        "",
        "Paired differences (first − second), each flight scored as the tuning objective scores it (never "
        "reached or settled: duration + 1 s; crash: 2 x duration); negative: the first is faster:",
        "",
        comparison_table(data),
        "",
        f"## A fresh evaluation seed: {FRESH_SEED}",
        "",
        f"Seed {FRESH_SEED} was named here before it was flown: no tuning, validation or earlier evaluation "
        "drew from it, and nothing was changed after it was flown. The same command as seed 2026's, "
        f"`{FRESH_COMMAND}`:",
        "",
        random_table(data, "fresh"),
        "",
        "Paired differences, scored as above:",
        "",
        comparison_table(data, ("fresh",)),
        "",
    ])


def knowledge_cost_block(data: dict) -> str:
    """The pursuit page's table: each baseline flown measured and with the trajectory known, paired."""
    cost = data["knowledge_cost"]
    return "\n".join([
        f"**{cost['scenarios_spec']}, seed {cost['seed']}** ({cost['measured_scenarios']} of {cost['n_scenarios']} "
        f"scenarios measured; shared-weights best fixed `t_o = {cost['tuning']['best_fixed_t_o']:g}` s from the tuning "
        f"set {cost['tuning']['set']}). Mean [95 % BCa CI]; first crossing over the reached flights, settling time "
        "over the settled ones; the cost is paired per scenario over the [pairs] that got there both ways:",
        "",
        knowledge_cost_table(cost["summary"]),
        "",
        made_by(data["command"], "pursuit"),
    ])


def qualifying_rows(summaries: list[dict]) -> str:
    """One sentence: which rows of the landscapes' table qualify for an agent study (none, or each by
    controller, features and reward)."""
    rows = [f"{s['controller_preset']} {feature_set(s)} {reward}" for s in summaries
            for reward, row in s["table"].items() if row is not None and qualifies(row)]
    total = sum(row is not None for s in summaries for row in s["table"].values())
    if not rows:
        return f"**Qualifying rows: none of {total}.**"
    return f"**Qualifying rows: {len(rows)} of {total}**: " + "; ".join(rows) + "."


def pursuit_landscape_block(data: dict) -> str:
    """The pursuit page's landscapes: oracle gain and ceilings from t = 0 and in-flight features."""
    return "\n".join([
        "Rewards are minus the metric (s; m s and m s² for IAE and ITAE); oracle gain and ceiling shares are mean [95 % BCa CI] over the "
        "scenarios (ceilings cross-fitted on halves); a row qualifies with an oracle gain of at least "
        f"{QUALIFYING_GAIN_PCT:g} % and a ceiling whose CI lies above 0. `nmpc` rows are the NMPC's best fixed "
        "`J_i` (`pursuit_nmpc*` env configs), the others the cascade's (`pursuit*`).",
        "",
        combined_table(data["landscapes"]).rstrip("\n"),
        "",
        qualifying_rows(data["landscapes"]),
        "",
        made_by(data["command"], "pursuit_landscape"),
    ])


def verdict_sentences(verdict: dict, where: str) -> str:
    """What :func:`~impc_gym.experiments.evaluation.evaluation_report.agent_verdict` found, in words: whether the
    setting qualifies (with the oracle's gain and the ceilings) and what the best agent did against it.

    Args:
        verdict: ``agent_verdict``'s result.
        where: the setting in the conclusion's words, e.g. ``"in pursuit"``.
    """
    pct = "{:.0%}"
    ceilings = ", ".join(f"{name} {format_interval(share, pct)}" for name, share in verdict["ceilings"].items())
    gain_pct = "—" if verdict["oracle_gain_pct"] is None else f"{verdict['oracle_gain_pct']:.1f}"
    setting = (f"The oracle's gain over the best fixed `t_o` is {format_interval(verdict['oracle_gain'], '{:+.3f}')} s "
               f"({gain_pct} % of the best fixed mean); the full-information ceilings capture {ceilings} of it, so the "
               f"setting {'qualifies' if verdict['qualifies'] else 'does not qualify'} ({QUALIFYING_GAIN_PCT:g} % and a "
               "ceiling's CI above 0).")
    if verdict["best_agent"] is None:
        return setting
    agent = (f"The best agent, `{verdict['best_agent']}`, differs from the best fixed `t_o` by "
             f"{format_interval(verdict['best_agent_vs_best_fixed'], '{:+.3f}')} s and captures "
             f"{format_interval(verdict['best_agent_share'], pct)} of the oracle's gain.")
    beat = ", ".join(f"`{name}`" for name in verdict["beat_best_fixed"])
    beaten = f"{beat} beat the best fixed `t_o` with a CI above 0" if beat else \
        "no agent beats the best fixed `t_o` with a CI above 0"
    if verdict["learned"]:
        conclusion = f"**An agent learned `t_o` {where}**: it captures at least half of a ceiling's share, its CI above 0."
    elif verdict["qualifies"]:
        why = ("its share is less than half of the ceiling's" if above_zero(verdict["best_agent_share"])
               else "its share's CI reaches 0")
        conclusion = f"**No agent learned `t_o` {where}**: {why}, and {beaten}."
    elif beat:  # an agent did what the ceilings say is not there: said as it came out
        conclusion = (f"**The setting does not qualify by its ceilings, yet {beat} beat the best fixed `t_o` {where}** "
                      "with a CI above 0.")
    else:
        conclusion = f"**`t_o` is not learnable {where}**: the setting does not qualify, and {beaten}."
    return " ".join([setting, agent, conclusion])


def agents_block(data: dict, name: str, where: str) -> str:
    """One setting of the agent study: the agents against the best fixed ``t_o``, the oracle and the
    baselines on the held-out scenarios, and what that says about learning ``t_o`` there.

    Args:
        data: the setting's results file (:func:`docs_data.collect_agents`).
        name: its :data:`docs_data.SOURCES` name, for the collect command under the table.
        where: the setting in the conclusion's words, e.g. ``"in pursuit"``.
    """
    tuning = data["tuning"]
    sampler = data["env_kwargs"].get("scenario_sampler", "default")
    return "\n".join([
        f"**{data['scenarios_spec']}, seed {data['seed']}** ({data['n_scenarios']} held-out scenarios of the `{sampler}` "
        f"sampler; the best fixed `t_o` of `{controller_label(data)}` chosen on the tuning set {tuning['set']}; the "
        f"oracle on a {data['oracle_step']:g}-s grid). The reward is minus the first crossing (s; a flight that never "
        "reaches is scored as the reward defines). Mean [95 % BCa CI]; every difference is paired per scenario; "
        "rows `…:tuned` are the fair protocol's baselines; `lqr` and `mpc` fly the env config's cascade settings (its "
        f"MPC preset `{data['controller_preset']}`), `nmpc` the NMPC's defaults:",
        "",
        agent_table({data["setting"]: data}),
        "",
        verdict_sentences(agent_verdict(data["summary"]), where),
        "",
        made_by(data["command"], name),
    ])


# ------------------------------------------------------------------ the CLI reference


def help_text(program: str, command: Callable[[list[str]], object], words: tuple[str, ...] = ()) -> str:
    """The ``--help`` of ``command([*words, "--help"])``, run as ``program`` at
    :data:`HELP_COLUMNS` columns (argparse reads the width from ``COLUMNS``, the default program
    name from ``sys.argv[0]``)."""
    out = io.StringIO()
    saved_columns, saved_argv0 = os.environ.get("COLUMNS"), sys.argv[0]
    os.environ["COLUMNS"], sys.argv[0] = HELP_COLUMNS, program
    try:
        with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
            command([*words, "--help"])
    finally:
        sys.argv[0] = saved_argv0
        if saved_columns is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = saved_columns
    return out.getvalue().rstrip() + "\n"


def cli_page(commands=CLI_COMMANDS, title: str = "Command-line reference",
             intro: str = "Installed, the commands are `impc-train`, `impc-evaluate` and `impc-tune`; the options "
                          "of `evaluate.py`'s commands are on [their own page](cli-evaluate.md); "
                          "[training](training.md), [evaluation](evaluation.md) and [the landscape study](landscape.md) "
                          "show them at work.") -> str:
    """A CLI reference page: every command of ``commands``' ``--help`` (default ``docs/cli.md``)."""
    parts = [f"# {title}", "",
             "Generated by `python tools/report.py render` from each command's `--help` (at "
             f"{HELP_COLUMNS} columns); do not edit by hand. {intro}", ""]
    parts += [f"- [`{command}`](#{command.replace(' ', '-').replace('.', '')})" for command, _, _, _ in commands]
    for typed, program, command, words in commands:
        parts += ["", f"## {typed}", "", "```text", help_text(program, command, words).rstrip(), "```"]
    return "\n".join(parts) + "\n"


def cli_evaluate_page() -> str:
    """``docs/cli-evaluate.md``: every command of ``evaluate.py``."""
    return cli_page(EVALUATE_CLI, "Command-line reference: evaluate.py",
                    "`python evaluate.py` with no command is `python evaluate.py paper`; the commands of "
                    "`train.py` and `tune.py` are on [the main reference](cli.md).")


# ------------------------------------------------------------------ pages and blocks


