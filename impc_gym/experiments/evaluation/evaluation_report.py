"""What an evaluation reports from its rows: the per-method summary with bootstrap intervals, the
baselines' paired comparisons under both protocols, the markdown tables and the figures.

Every mean comes with its 95 % BCa interval over scenarios (:mod:`impc_gym.experiments.common.stats`), and
every difference is paired per scenario, so that two methods are compared on the same flights.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from impc_gym.controllers.tuned_presets import tuned_presets
from impc_gym.core.schedule import T_O_RANGE
from impc_gym.experiments.common.ceilings import qualifies
from impc_gym.experiments.common.stats import above_zero, bootstrap_mean, format_interval, format_rate_stat, gain_share
from impc_gym.experiments.evaluation.baselines import (
    COMPARISONS,
    METRICS,
    PROTOCOL_LABELS,
    PROTOCOLS,
    ROLE_LABELS,
    ROLES,
    flight_score,
)
from impc_gym.experiments.evaluation.contextual import CEILINGS
from impc_gym.experiments.evaluation.evaluation_flights import TUNED
from impc_gym.experiments.training.curves import plot_learning_curves
from impc_gym.utils.progress import save_figure


def summarize(rows: list[dict], methods: list[str], n_scen: int) -> dict:
    """Per method of ``methods``: its means (flight and settling time, success and crash rates, reward,
    total errors, ``t_o``) and its paired reward differences against the best fixed ``t_o``, the MPC
    and the LQR; for policies and ceilings, the share of the oracle's gain they capture.

    Args:
        rows: the evaluation's rows.
        methods: the methods to summarise, in the table's order.
        n_scen: the number of scenarios (kept for the callers; the rows say it too).
    """
    by = {m: {} for m in methods}
    for r in rows:
        if r["method"] in by:
            by[r["method"]][r["scenario"]] = r
    out: dict[str, Any] = {}
    ref = {k: by.get(k, {}) for k in ("best_fixed", "mpc", "lqr", "oracle")}
    for m in methods:
        rs = [by[m][i] for i in sorted(by[m])]
        ok = [r for r in rs if r.get("error") is None or r["method"] == "bound"]
        s: dict[str, Any] = {"n": len(rs), "errors": sum(r.get("error") is not None for r in rs)}
        s["flight_time"] = bootstrap_mean([r["flight_time"] for r in ok if r["reached"]])
        s["settling_time"] = bootstrap_mean([r.get("settling_time") for r in ok if not r["crashed"]])
        s["success_rate"] = bootstrap_mean([float(r["reached"]) for r in ok if r.get("error") is None]) \
            if m != "bound" else bootstrap_mean([float(r["reached"]) for r in rs])
        s["crash_rate"] = bootstrap_mean([float(r["crashed"]) for r in ok if r.get("error") is None])
        s["reward"] = bootstrap_mean([r["reward"] for r in ok if r.get("reward") is not None])
        s["total_error"] = [bootstrap_mean([r["total_error"][k] for r in ok if r.get("total_error")]) for k in range(3)]
        s["t_o_mean"] = bootstrap_mean([r["t_o"] for r in rs if r.get("t_o") is not None])
        for name, refrows in (("best_fixed", ref["best_fixed"]), ("mpc", ref["mpc"]), ("lqr", ref["lqr"])):
            common = [i for i in by[m] if i in refrows and by[m][i].get("reward") is not None
                      and refrows[i].get("reward") is not None]
            s[f"diff_vs_{name}"] = bootstrap_mean([by[m][i]["reward"] - refrows[i]["reward"] for i in common])
        if m.startswith("policy:") or m in CEILINGS:
            common = [i for i in by[m] if all(i in ref[k] and ref[k][i].get("reward") is not None for k in ("best_fixed", "oracle"))
                      and by[m][i].get("reward") is not None]
            s["oracle_gain_share"] = gain_share([by[m][i]["reward"] for i in common],
                                                [ref["best_fixed"][i]["reward"] for i in common],
                                                [ref["oracle"][i]["reward"] for i in common])
        out[m] = s
    return out


def protocol_methods(family: str) -> dict[str, dict[str, str]]:
    """``{protocol: {role: method}}``: the evaluation's methods that are each protocol's baselines. Under
    shared weights the best fixed ``J_i`` is ``best_fixed`` (the family's IMPC at the paper's
    ``alpha`` and ``q_i``, ``t_o`` chosen on the tuning set); the other family's IMPC has no row."""
    shared = {"lqr": "lqr", "mpc": "mpc", "nmpc": "nmpc",
              ("best_ji" if family == "cascade" else "nmpc_best_ji"): "best_fixed"}
    return {"shared": shared, TUNED: {role: f"{role}:{TUNED}" for role in ROLES}}


def protocol_comparison(rows: list[dict], family: str) -> dict:
    """Per protocol, per comparison of :data:`impc_gym.experiments.evaluation.baselines.COMPARISONS` and per metric: the paired
    mean difference (first - second, s) over the scenarios where neither flight failed, each flight
    scored by :func:`impc_gym.experiments.evaluation.baselines.flight_score`, with its 95 % BCa interval; ``None`` where a
    protocol has no row of a role."""
    by = {(r["scenario"], r["method"]): r for r in rows if r.get("error") is None}
    scenarios = sorted({r["scenario"] for r in rows})
    out: dict[str, Any] = {}
    for protocol, methods in protocol_methods(family).items():
        out[protocol] = {}
        for first, second in COMPARISONS:
            key = f"{first}-{second}"
            if first not in methods or second not in methods:
                out[protocol][key] = None
                continue
            pairs = [(by[(i, methods[first])], by[(i, methods[second])]) for i in scenarios
                     if (i, methods[first]) in by and (i, methods[second]) in by]
            out[protocol][key] = {
                "methods": [methods[first], methods[second]], "pairs": len(pairs),
                **{metric: bootstrap_mean([flight_score(a[metric], a["crashed"], a["duration"])
                                           - flight_score(b[metric], b["crashed"], b["duration"]) for a, b in pairs])
                   for metric in METRICS}}
    return out


def protocol_markdown(comparison: dict) -> str:
    """The table of :func:`protocol_comparison`: one row per comparison and metric, one column per protocol."""
    lines = ["| difference (s, paired) | metric | " + " | ".join(PROTOCOL_LABELS[p] for p in comparison) + " |",
             "|" + "---|" * (2 + len(comparison))]
    for first, second in COMPARISONS:
        key = f"{first}-{second}"
        for metric in METRICS:
            cells = [("—" if comparison[p][key] is None else format_interval(comparison[p][key][metric])) for p in comparison]
            lines.append(f"| {ROLE_LABELS[first]} − {ROLE_LABELS[second]} | {metric.replace('_', ' ')} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def tuning_budgets() -> dict[str, dict]:
    """What each tuned baseline's study used (``impc_gym/tuned_presets.yml``): its command and flights."""
    return {role: tuned_presets(b.family)[b.preset]["study"] for role, b in PROTOCOLS[TUNED].items()}


def markdown_table(summary: dict) -> str:
    """The results table of :func:`summarize`'s ``summary``: one row per method."""
    head = ("| method | flight time (s, reached) | settling time (s, settled) | success (% [Wilson 95 % CI]) "
            "| crashes (% [Wilson 95 % CI]) | reward "
            "| Δreward vs best fixed | Δreward vs MPC | Δreward vs LQR | total error x | total error y | total error z "
            "| oracle gain captured |")
    lines = [head, "|" + "---|" * 13]
    for m, s in summary.items():
        pct = "{:.0%}"
        lines.append("| " + " | ".join([
            m, format_interval(s["flight_time"]), format_interval(s["settling_time"]),
            format_rate_stat(s["success_rate"], f"{m} success_rate"), format_rate_stat(s["crash_rate"], f"{m} crash_rate"),
            format_interval(s["reward"]), format_interval(s["diff_vs_best_fixed"]),
            format_interval(s["diff_vs_mpc"]), format_interval(s["diff_vs_lqr"]), *(format_interval(c, "{:.1f}") for c in s["total_error"]),
            format_interval(s.get("oracle_gain_share"), pct) if "oracle_gain_share" in s else ""]) + " |")
    return "\n".join(lines)


TUNED_METHODS = tuple(f"{role}:{TUNED}" for role in ROLES)
"""The tuned protocol's baselines (:mod:`impc_gym.experiments.evaluation.baselines`), flown on every evaluation scenario."""
AGENT_TABLE_ROWS = ("linucb", "linear_gaussian", "contextual_gp", "ppo", "ppo_adaptive", "contextual_knn", "contextual_fit",
                    "contextual_gpr", "best_fixed", "oracle", "mpc", "lqr", "nmpc", *TUNED_METHODS)
"""The rows of :func:`agent_table`: the agent study's run folders (``policy:<name>`` rows), the
full-information fits, the fixed rivals and the baselines of both protocols, each shown when the
evaluation has it."""
AGENT_SUCCESS_SHARE = 0.5
"""The part of a full-information ceiling's share of the oracle's gain that the best agent must
capture, with its own share's CI above 0, for ``t_o`` to count as learned: half, so that an agent
is credited only with a gain of the size the ceiling says is there, not with any sliver above 0."""


def agent_table(evaluations: dict[str, dict]) -> str:
    """A markdown table of agent-study evaluations (``setting -> evaluate.py policies --policy``'s results, or
    their ``summary`` and ``tuning``): per method the mean reward, the reach rate, the paired
    differences to the best fixed ``t_o`` and to the MPC, the crash rate (95 % Wilson interval) and the share of the oracle's gain over the
    best fixed ``t_o`` captured (mean [95 % BCa CI] over the scenarios)."""
    lines = ["| setting | method | reward | reached | crashed (% [Wilson 95 % CI]) | Δ vs best fixed | Δ vs MPC "
             "| oracle gain captured |", "|---|---|---|---|---|---|---|---|"]
    for setting, data in evaluations.items():
        summary = data["summary"]
        for row in AGENT_TABLE_ROWS:
            key = f"policy:{row}" if f"policy:{row}" in summary else row
            if key not in summary:
                continue
            stats = summary[key]
            label = f"{row} (`t_o = {data['tuning']['best_fixed_t_o']:g}`)" if row == "best_fixed" else row
            lines.append(f"| {setting} | {label} | {format_interval(stats['reward'])} | "
                         f"{100 * stats['success_rate']['mean']:.0f} % | "
                         f"{format_rate_stat(stats.get('crash_rate'), f'{setting} {row} crash_rate')} | "
                         f"{format_interval(stats.get('diff_vs_best_fixed'), '{:+.2f}')} | "
                         f"{format_interval(stats.get('diff_vs_mpc'), '{:+.2f}')} | "
                         f"{format_interval(stats.get('oracle_gain_share'), '{:.0%}')} |")
    return "\n".join(lines)


def agent_verdict(summary: dict) -> dict:
    """Whether an agent-study evaluation's setting is worth learning and whether an agent learned it.

    The setting qualifies as a landscape row does (:func:`impc_gym.experiments.common.ceilings.qualifies`):
    the oracle's paired gain over the best fixed ``t_o`` is at least
    :data:`~impc_gym.experiments.common.ceilings.QUALIFYING_GAIN_PCT` % of the best fixed mean reward's
    magnitude and a full-information ceiling's share of it has a CI above 0. The best agent
    is the ``policy:`` row of the highest mean reward; it learned ``t_o`` when the setting qualifies
    and the agent captures at least :data:`AGENT_SUCCESS_SHARE` of the largest such ceiling's share,
    its own share's CI above 0. An agent beats the best fixed ``t_o`` when its paired difference's CI
    lies above 0, which it may do on a setting that does not qualify.

    Args:
        summary: an evaluation's ``summary`` (:func:`summarize`), with its ``best_fixed`` and
            ``oracle`` rows.

    Returns:
        ``{"oracle_gain", "oracle_gain_pct", "ceilings": {name: share}, "qualifies", "best_agent",
        "best_agent_share", "best_agent_vs_best_fixed", "beat_best_fixed" (the agents that do),
        "learned"}``; the best agent's entries are ``None`` without a ``policy:`` row.
    """
    gain = summary["oracle"]["diff_vs_best_fixed"]
    best_fixed = summary["best_fixed"]["reward"]["mean"]
    gain_pct = 100.0 * gain["mean"] / abs(best_fixed) if best_fixed else None
    ceilings = {name: summary[name].get("oracle_gain_share") for name in CEILINGS if name in summary}
    row = {"oracle_gain_pct": gain_pct, "ceilings": {name: {"share": share} for name, share in ceilings.items()}}
    setting_qualifies = qualifies(row)
    agents = [name for name in summary if name.startswith("policy:")]
    best = max(agents, key=lambda name: summary[name]["reward"]["mean"], default=None)
    share = summary[best].get("oracle_gain_share") if best else None
    versus = summary[best].get("diff_vs_best_fixed") if best else None
    supported = [c["mean"] for c in ceilings.values() if above_zero(c)]
    learned = setting_qualifies and above_zero(share) and share["mean"] >= AGENT_SUCCESS_SHARE * max(supported)
    beat = [name.removeprefix("policy:") for name in agents if above_zero(summary[name].get("diff_vs_best_fixed"))]
    return {"oracle_gain": gain, "oracle_gain_pct": gain_pct, "ceilings": ceilings, "qualifies": setting_qualifies,
            "best_agent": best and best.removeprefix("policy:"), "best_agent_share": share,
            "best_agent_vs_best_fixed": versus, "beat_best_fixed": beat, "learned": learned}


def plots(out: Path, rows: list[dict], methods: list[str], policies: list[str], run_dirs: list[str]) -> list[str]:
    """The figures of an evaluation in ``out``: flight times per method, each policy's ``t_o`` against
    the oracle's, and the learning curves of the runs trained here; returns their file names.

    Args:
        out: the output folder.
        rows: the evaluation's rows.
        methods: the methods, in the figure's order.
        policies: the policies' names.
        run_dirs: their ``--policy`` paths, in the same order.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    data = [[r["flight_time"] for r in rows if r["method"] == m and r["reached"] and r["flight_time"] is not None]
            for m in methods]
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(methods) + 2), 4.5))
    keep = [(m, d) for m, d in zip(methods, data) if d]
    if keep:
        ax.boxplot([d for _, d in keep], showmeans=True)
        ax.set_xticks(range(1, len(keep) + 1), [m for m, _ in keep], rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("flight time (s), reached flights")
    ax.set_title("flight time per method")
    made.append(save_figure(fig, out, "flight_times.png"))

    if policies:
        orc = {r["scenario"]: r["t_o"] for r in rows if r["method"] == "oracle"}
        fig, axes = plt.subplots(1, len(policies), figsize=(4.2 * len(policies), 4), squeeze=False)
        for ax, p in zip(axes[0], policies):
            pr = [(orc[r["scenario"]], r["t_o"]) for r in rows if r["method"] == f"policy:{p}"
                  and orc.get(r["scenario"]) is not None and r["t_o"] is not None]
            if pr:
                x, y = np.array(pr).T
                ax.scatter(x, y, s=12, alpha=0.6)
            ax.plot(T_O_RANGE, T_O_RANGE, "k--", lw=0.8)
            ax.set_xlabel("oracle t_o (s)")
            ax.set_ylabel("policy t_o (s)")
            ax.set_title(p, fontsize=9)
        made.append(save_figure(fig, out, "t_o_vs_oracle.png"))

    trained = [(run, p) for run, p in zip(run_dirs, policies) if (Path(run) / "progress.csv").is_file()]
    if trained:
        plot_learning_curves([r for r, _ in trained], out / "learning_curves.png", labels=[p for _, p in trained])
        made.append("learning_curves.png")
    return made

