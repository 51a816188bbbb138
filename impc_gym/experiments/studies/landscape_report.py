"""The landscape's outputs: the files one landscape writes (``landscape.json``, the curves;
``summary.json`` and ``landscape.md``, the table; one plot per reward) and the markdown table of
several landscapes' summaries (``impc_gym.cli.landscape``, the docs)."""

from __future__ import annotations

import math
from pathlib import Path

from impc_gym.core.rewards import REWARDS, reward_value
from impc_gym.experiments.common.ceilings import (
    PREDICTOR_LABELS,
    PREDICTORS,
    qualifies,
)
from impc_gym.experiments.common.stats import format_interval
from impc_gym.experiments.studies.landscape_analysis import t_o_groups
from impc_gym.simulation.store import StoreStats
from impc_gym.utils.files import atomic_write_text, strict_json
from impc_gym.utils.progress import save_figure

LANDSCAPE_FILE = "landscape.json"
PLOTTED_SCENARIOS = 12
SIGNED = "{:+.3f}"
"""The format of the landscape's gains (s), signed: a gain and a loss read apart."""


def arm_text(arm: dict, action: str) -> str:
    return f"{arm['t_o']:g}" if action == "t_o" else f"{arm['t_o']:g} / {arm['alpha']:g} / {arm['q_i']:g}"


def feature_set(summary: dict) -> str:
    """The ceiling's feature set of a landscape summary, short: ``t = 0`` or ``at T s (rows)``."""
    if summary.get("switch_at") is None:
        return "t = 0"
    return f"at {summary['switch_at']:g} s ({summary['n_features']})"


def feature_text(summary: dict) -> str:
    """The ceiling's feature set of a landscape summary, in words."""
    if summary.get("switch_at") is None:
        return "t = 0 features"
    extra = " + the target's estimated acceleration and a measured flag" if summary["target_estimate"] else ""
    return (f"in-flight features at t = {summary['switch_at']:g} s (FlightTimeAdaptive-v0's observation of the "
            f"base flight{extra}: {summary['n_features']} rows)")


def switch_text(summary: dict) -> str:
    """The markdown sentences of a switching landscape (empty without a switch)."""
    if summary.get("switch_at") is None:
        return ""
    flat = {reward: row["flat_rows"] for reward, row in summary["table"].items() if row and "flat_rows" in row}
    return (f" Every arm flew t_o = {summary['base_t_o']:g} s (the settings' t_o) until t = {summary['switch_at']:g} s, "
            f"then its own t_o: the ceiling bounds a policy that re-chooses t_o once, there. "
            f"{summary['reached_before_switch']} of {summary['n_complete']} scenarios were first crossed by then "
            "(kept, flat in flight_time); scenarios with the same reward in every arm: "
            + (", ".join(f"{reward} {n}" for reward, n in flat.items()) or "none") + ".")


def store_text(summary: dict) -> str:
    """The sentence on the flight store of a landscape summary (empty for those that predate it)."""
    if "flight_store" not in summary:
        return ""
    store = summary["flight_store"]
    return " " + (StoreStats(**store).describe() if store else "Flight store not used.")


def markdown(summary: dict) -> str:
    """The landscape table (one row per reward) with how it was made."""
    action = summary["action"]
    shown = shown_predictors([summary])
    arm_head = "best fixed t_o (s)" if action == "t_o" else "best fixed t_o / alpha / q_i"
    lines = [f"# Landscape: {summary['scenarios_spec']} (seed {summary['seed']}), controller "
             f"`{summary['controller_preset']}`, action `{action}`", "",
             f"{summary['n_complete']} of {summary['n_scenarios']} scenarios complete, {len(summary['arms'])} arms + MPC, "
             f"{summary['flights']} full flights in {summary['wall_time_s']:.0f} s with {summary['workers']} worker(s)"
             f"{' (' + str(summary['reused_scenarios']) + ' scenarios read from tasks.jsonl)' if summary['reused_scenarios'] else ''}. "
             f"Sampler: {summary['sampler']}.{store_text(summary)}", "",
             "Rewards are minus the metric (s, m s or m s^2), penalties for unreached flights included "
             "(impc_gym/core/rewards.py). Oracle gain: mean over scenarios of (best arm per scenario - best fixed arm), "
             "paired 95 % BCa CI; % of the best fixed arm's mean. Ceiling share: the share of the oracle's gain over "
             f"the best fixed arm captured on held-out halves by {' / '.join(PREDICTOR_LABELS[p] for p in shown)} fitted "
             f"on the other half's curves from the {feature_text(summary)}, 95 % BCa CI.{switch_text(summary)}", "",
             f"| reward | MPC | {arm_head} | best fixed | oracle | oracle gain [CI] | gain % | extrema (mean; >= 2) | "
             + " | ".join(f"ceiling {PREDICTOR_LABELS[p]} [CI]" for p in shown) + " |", "|" + "---|" * (8 + len(shown))]
    for reward, row in summary["table"].items():
        if row is None:
            lines.append(f"| {reward} | too few complete scenarios |" + " |" * (6 + len(shown)))
            continue
        extrema = (f"{row['interior_extrema_mean']:.1f}; {row['two_or_more_extrema']:.0%}"
                   if "interior_extrema_mean" in row else "—")
        ceilings = [format_interval(row["ceilings"][p]["share"], "{:.2f}") if p in row["ceilings"] else "—" for p in shown]
        lines.append("| " + " | ".join([
            reward, "—" if row["mpc_reward"] is None else f"{row['mpc_reward']:.3f}",
            arm_text(row["best_fixed"], action), f"{row['best_fixed_reward']:.3f}", f"{row['oracle_reward']:.3f}",
            format_interval(row["oracle_gain"], SIGNED), "—" if row["oracle_gain_pct"] is None else f"{row['oracle_gain_pct']:.1f} %",
            extrema, *ceilings]) + " |")
    return "\n".join(lines) + "\n"


def plot_curves(out: Path, arms: list[dict], kept: list[dict], crash_distance: float) -> list[str]:
    """One figure per reward: the metric (minus the reward) against ``t_o`` for the first
    :data:`PLOTTED_SCENARIOS` complete scenarios, one line per ``(alpha, q_i)``, the MPC dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = t_o_groups(arms)
    shown = kept[:PLOTTED_SCENARIOS]
    cols = 4
    rows = int(math.ceil(len(shown) / cols))
    made = []
    for reward in REWARDS:
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
        for ax, r in zip(axes.flat, shown):
            for (alpha, q_i), idx in groups.items():
                ax.plot([arms[i]["t_o"] for i in idx], [-reward_value(reward, r["arms"][i], crash_distance) for i in idx],
                        lw=1, label=None if len(groups) == 1 else f"a {alpha:g}, q {q_i:g}")
            ax.axhline(-reward_value(reward, r["mpc"], crash_distance), color="k", ls="--", lw=0.8)
            ax.set_title(f"scenario {r['index']}", fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(shown):]:
            ax.set_visible(False)
        if len(groups) > 1:
            axes.flat[0].legend(fontsize=5)
        fig.supxlabel("t_o (s)")
        fig.supylabel(f"{reward} (minus the reward; MPC dashed)")
        made.append(save_figure(fig, out, f"landscape_{reward}.png"))
    return made


def write_landscape(out: Path, meta: dict, table: dict, scenarios: list[dict], results: list[dict],
                    kept: list[dict], make_plots: bool, echo: bool) -> dict:
    """Write ``landscape.json``, ``summary.json``, ``landscape.md`` and the plots into ``out``; returns
    the summary.

    Args:
        out: the output folder (absolute).
        meta: what was flown (the fields both files share).
        table: :func:`reward_table`'s.
        scenarios: the scenario dicts.
        results: every task's result, in order.
        kept: the complete ones.
        make_plots: draw :func:`plot_curves`.
        echo: print the table.
    """
    curves = {**meta, "scenarios": scenarios, "results": results}
    summary = {**meta, "table": table}
    md = markdown(summary)
    if make_plots and kept:
        summary["plots"] = plot_curves(out, meta["arms"], kept, meta["crash_distance"])
        md += "\nPlots: " + ", ".join(f"`{p}`" for p in summary["plots"]) + ".\n"
    atomic_write_text(out / LANDSCAPE_FILE, strict_json(curves))
    atomic_write_text(out / "summary.json", strict_json(summary, indent=1))
    atomic_write_text(out / "landscape.md", md)
    if echo:
        print(md)
    return summary


def controller_label(summary: dict) -> str:
    """The controller of a landscape's ``summary.json`` for a table: the cascade's structural preset
    (or ``nmpc``), and the env config's named preset where it names another (``tuned (tuned_impc)``),
    since the structural preset alone does not say which weights, ``alpha`` and ``q_i`` flew."""
    settings = (summary.get("env_kwargs") or {}).get("controller_settings")
    named = settings.get("preset") if isinstance(settings, dict) else None
    base = summary["controller_preset"]
    return base if named in (None, base) else f"{base} ({named})"


def shown_predictors(summaries: list[dict]) -> list[str]:
    """The :data:`PREDICTORS` whose ceiling some row of ``summaries`` holds (a landscape made before a
    predictor existed has no column of it), in their order."""
    held = {p for s in summaries for row in s["table"].values() if row for p in row.get("ceilings", {})}
    return [p for p in PREDICTORS if p in held]


def combined_table(summaries: list[dict]) -> str:
    """One markdown table of several landscapes' ``summary.json`` (controller x sampler x reward)."""
    shown = shown_predictors(summaries)
    lines = ["| controller | sampler | action | features | N | reward | best fixed | best fixed - MPC [CI] | oracle gain [CI] "
             "| gain % | >= 2 extrema | " + " | ".join(f"ceiling {PREDICTOR_LABELS[p]} [CI]" for p in shown) + " | qualifies |",
             "|" + "---|" * (12 + len(shown))]
    for s in summaries:
        sampler = s["env_kwargs"].get("scenario_sampler")
        sampler = sampler if isinstance(sampler, str) else ("default" if sampler in (None, True) else "custom")
        for reward, row in s["table"].items():
            if row is None:
                continue
            extrema = f"{row['two_or_more_extrema']:.0%}" if "two_or_more_extrema" in row else "—"
            lines.append("| " + " | ".join([
                controller_label(s), sampler, s["action"], feature_set(s), str(row["n"]), reward, arm_text(row["best_fixed"], s["action"]),
                format_interval(row["best_fixed_vs_mpc"], SIGNED), format_interval(row["oracle_gain"], SIGNED), f"{row['oracle_gain_pct']:.1f}", extrema,
                *(format_interval(row["ceilings"][p]["share"], "{:.2f}") if p in row["ceilings"] else "—" for p in shown),
                "yes" if qualifies(row) else "no"]) + " |")
    return "\n".join(lines) + "\n"
