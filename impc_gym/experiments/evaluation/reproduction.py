"""Reproduction of the paper's experiment: Tables I and II, Figs. 4-5 and a time-optimal bound.

:func:`reproduce_paper` flies the paper's scenario (a 5 m circle of period 5 s at 0.5 m altitude,
start at the origin at rest) with LQR, standard MPC and IMPC at each ``t_o`` of the paper, for each
controller preset (``damped``, the default, and ``paper_literal``, the paper's cascade read
literally; :mod:`impc_gym.controllers.cascade.settings`) and for the full-state NMPC and its IMPC (row group
``nmpc``: its MPC and IMPC columns are ``make_controller("nmpc")`` and ``"nmpc-impc"``, no LQR), sweeps IMPC's ``t_o`` on a fine grid (0.25 s), solves
the two readings of the time-optimal bound (:mod:`impc_gym.simulation.bound`), and writes to ``out_dir``:

* ``results.json``: ``rows`` (one per run: ``preset``; ``controller`` in ``lqr``, ``mpc``, ``impc``,
  ``bound_intercept``, ``bound_rendezvous``; ``t_o``; the flight metrics of
  :mod:`impc_gym.simulation.flight` with ``iae``; ``solver_failures``), ``sweep`` (per preset, IMPC's first
  crossing, settling time and IAE on the fine ``t_o`` grid), ``best_impc_t_o`` (per preset),
  ``scenario``, ``paper`` (the published numbers), ``notes`` and ``wall_time_s``;
* ``results.md``: Table I (total and min error per axis, MPC vs the best IMPC, per preset) and Table II
  (flight times, one row per preset), each beside the paper's numbers;
* ``errors.png`` (Fig. 4), ``inputs.png`` (Fig. 5) and ``paths3d.png`` for the default preset, and
  ``flight_time_vs_t_o.png`` (first crossing, settling time and IAE against ``t_o``, every preset).

Choices (the paper gives none of them):

* Duration 10 s instead of the 8 s default of :func:`~impc_gym.core.scenarios.paper_scenario`: with our
  model some controllers need more than 8 s to get within 1 cm, and a flight that is cut off reports
  no flight time at all. The total errors are sums over every 0.01-s control step of the whole flight,
  so they grow with the duration and with the step count; the paper's sampling is unknown and its
  totals are not comparable in absolute terms, only MPC against IMPC.
* The best IMPC (Table I, Figs. 4-5) is the ``t_o`` with the smallest flight time; ties go to the
  smaller summed total error; when no IMPC flight reaches the target, the smallest total error wins.
* ``alpha`` is the :class:`~impc_gym.controllers.MPCSettings` default (the paper's 0.5).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from impc_gym.controllers import PRESETS, MPCSettings, NMPCSettings, make_controller
from impc_gym.core.codegen import on_compile
from impc_gym.core.plant import PAPER_INPUT_SCALE, QuadrotorParams
from impc_gym.core.scenarios import Scenario, as_scenario, paper_scenario
from impc_gym.experiments.common.warmup import compiled_ahead
from impc_gym.experiments.evaluation import baselines
from impc_gym.simulation.bound import BoundResult, time_optimal_bound
from impc_gym.simulation.flight import FlightLog, run_flight
from impc_gym.utils.progress import CompileSteps, progress_bar, save_figure

PAPER_T_OS = (1.0, 2.0, 2.4, 5.0, 10.0)
SWEEP_T_OS = tuple(0.25 * k for k in range(1, 41))
"""The fine ``t_o`` grid of the sweep, s: 0.25 to 10."""
FULL_STATE = "nmpc"
"""The row group of the full-state NMPC (beside the cascade's presets)."""
REPRODUCTION_PRESETS = ("damped", "paper_literal", FULL_STATE)
ROLES = {"nmpc": "mpc", "nmpc-impc": "impc"}
"""The full-state controllers' columns in the tables: the NMPC is its group's MPC, its IMPC the IMPC."""
SHARED_T_O = 2.4
"""The shared-weights IMPCs' ``t_o`` on the paper circle: the paper's own choice, not one tuned here."""
PAPER_DURATION = 10.0
"""Flight duration of the reproduction, s (see the module docstring)."""
BOUND_INTERVALS = 50

PAPER = {
    "table_i": {
        "mpc": {"total_error": [401.43, 404.00, 10.70], "min_error": [0.009, 2.64e-3, 4.84e-12]},
        "impc": {"total_error": [348.43, 348.43, 8.19], "min_error": [2.86e-3, 2.89e-3, 2.55e-15]},
    },
    "table_ii": {"lqr": 2.83, "mpc": 2.75, "impc": {"1": 2.53, "2": 2.45, "2.4": 2.42, "5": 2.49, "10": 2.59}},
}
"""The paper's published numbers (Tables I and II)."""

BOUND_MODES = ("intercept", "rendezvous")


def reproduction_scenario(duration: float = PAPER_DURATION) -> Scenario:
    """The paper's scenario with the given flight duration."""
    return dataclasses.replace(paper_scenario(), duration=float(duration))


def _t_o_key(t_o: float) -> str:
    """``2.4 -> "2.4"``, ``2.0 -> "2"`` (the keys of the paper's Table II)."""
    return f"{float(t_o):g}"


def integrated_absolute_error(log: FlightLog) -> float:
    """IAE: the integral over the flight of the distance to the target, m s (trapezoidal)."""
    distance = np.linalg.norm(log.states[:, :3] - log.targets, axis=1)
    return float(np.trapezoid(distance, log.times))


def _flight_row(log: FlightLog, preset: str) -> dict[str, Any]:
    s = log.summary()
    controller = ROLES.get(s["controller"], s["controller"])
    # Only IMPC has a t_o: the MPC is the same class with q_i = 0 and still reports the default t_o.
    t_o = s["t_o"] if controller == "impc" else None
    return {"preset": preset, "controller": controller, "t_o": t_o, "flight_time": s["flight_time"],
            "reached": s["reached"], "iae": integrated_absolute_error(log),
            "total_error": s["total_error"], "min_error": s["min_error"], "settling_time": s["settling_time"],
            "final_distance": s["final_distance"], "crashed": bool(s["crashed"]),
            "solver_steps": s["solver_steps"], "solver_failures": s["solver_failures"]}


def _bound_row(result: BoundResult) -> dict[str, Any]:
    return {"preset": None, "controller": f"bound_{result.mode}", "t_o": None, "iae": None, "flight_time": result.flight_time,
            "reached": bool(result.success), "total_error": None, "min_error": None, "settling_time": None,
            "final_distance": None, "crashed": False, "solver_failures": 0 if result.success else 1,
            "bound": result.summary()}


def best_impc(rows: list[dict]) -> dict | None:
    """The IMPC row with the smallest flight time (ties: smaller summed total error)."""
    impc = [r for r in rows if r["controller"] == "impc"]
    if not impc:
        return None

    def key(r):
        ft = r["flight_time"]
        return (ft is None, ft if ft is not None else 0.0, sum(r["total_error"]))

    return min(impc, key=key)


# ------------------------------------------------------------------ tables


def _fmt(value, digits: int = 2) -> str:
    if value is None:
        return "—"
    if isinstance(value, str):
        return value
    if value == 0:
        return "0"
    if value != 0 and (abs(value) < 1e-2 or abs(value) >= 1e5):
        return f"{value:.2e}"
    return f"{value:.{digits}f}"


def table_i(rows: list[dict]) -> list[list[str]]:
    """Table I as rows of cells: quantity, ours MPC, ours IMPC (best t_o), change, paper MPC, paper IMPC, change."""
    mpc = next((r for r in rows if r["controller"] == "mpc"), None)
    impc = best_impc(rows)
    paper = PAPER["table_i"]
    out = []
    for metric, label in (("total_error", "total error"), ("min_error", "min error")):
        for axis, name in enumerate("xyz"):
            digits = 2 if metric == "total_error" else 4
            ours = (mpc[metric][axis] if mpc else None, impc[metric][axis] if impc else None)
            theirs = (paper["mpc"][metric][axis], paper["impc"][metric][axis])
            # A relative change of a minimum near zero says nothing; only totals get one.
            change = _change if metric == "total_error" else (lambda a, b: "—")
            out.append([f"{label} {name}", _fmt(ours[0], digits), _fmt(ours[1], digits), change(*ours),
                        _fmt(theirs[0], digits), _fmt(theirs[1], digits), change(*theirs)])
    return out


def table_i_header(rows: list[dict]) -> list[str]:
    impc = best_impc(rows)
    t_o = f" (t_o = {_t_o_key(impc['t_o'])})" if impc else ""
    return ["", "MPC (ours)", f"IMPC{t_o} (ours)", "change (ours)", "MPC (paper)", "IMPC (paper, t_o unstated)",
            "change (paper)"]


def _change(before, after) -> str:
    """Relative change from ``before`` to ``after`` in percent (``—`` when undefined)."""
    if before is None or after is None or before == 0:
        return "—"
    return f"{100.0 * (after - before) / abs(before):+.1f}%"


def flight_time_summary(rows: list[dict]) -> str:
    """One sentence: the best IMPC's flight time against MPC's, ours and the paper's."""
    mpc = next((r for r in rows if r["controller"] == "mpc"), None)
    impc = best_impc(rows)
    paper = PAPER["table_ii"]
    paper_best = min(paper["impc"].values())
    ours = "—"
    if mpc and impc and mpc["flight_time"] is not None and impc["flight_time"] is not None:
        ours = (f"{impc['flight_time']:.2f} s at t_o = {_t_o_key(impc['t_o'])} vs {mpc['flight_time']:.2f} s, "
                f"{_change(mpc['flight_time'], impc['flight_time'])}")
    return (f"Best IMPC vs MPC flight time: ours {ours}; paper {paper_best:.2f} s vs {paper['mpc']:.2f} s, "
            f"{_change(paper['mpc'], paper_best)} (its text says 11%).")


def presets_in(rows: list[dict]) -> list[str]:
    """The controller presets of ``rows``, in order of appearance."""
    return list(dict.fromkeys(r["preset"] for r in rows if r.get("preset") is not None))


def of_preset(rows: list[dict], preset: str) -> list[dict]:
    """The rows of one preset, with the bounds (which belong to none)."""
    return [r for r in rows if r.get("preset") in (preset, None)]


def table_ii(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Table II: header and one row per preset (ours) plus the paper's, flight times in seconds."""
    paper = PAPER["table_ii"]
    presets = presets_in(rows)
    header, lines = [""], []
    for k, preset in enumerate(presets):
        ours = [f"ours, `{preset}`"]
        mine = of_preset(rows, preset)
        for name in ("lqr", "mpc"):
            r = next((r for r in mine if r["controller"] == name), None)
            header += [name.upper()] if k == 0 else []
            ours.append(("not reached" if r["flight_time"] is None else _fmt(r["flight_time"])) if r else "—")
        for r in mine:
            if r["controller"] == "impc":
                header += [f"IMPC t_o = {_t_o_key(r['t_o'])}"] if k == 0 else []
                ours.append(_fmt(r["flight_time"]) if r["reached"] else "not reached")
        for mode in BOUND_MODES:
            r = next((r for r in mine if r["controller"] == f"bound_{mode}"), None)
            header += [f"bound ({mode})"] if k == 0 else []
            ours.append((_fmt(r["flight_time"], 3) if r["reached"] else "failed") if r else "—")
        lines.append(ours)
    theirs = ["paper", _fmt(paper["lqr"]), _fmt(paper["mpc"])]
    theirs += [_fmt(paper["impc"].get(_t_o_key(r["t_o"]))) for r in of_preset(rows, presets[0]) if r["controller"] == "impc"]
    theirs += ["—"] * len(BOUND_MODES)
    return header, lines + [theirs]


def structures_flown(presets: list[str]) -> list[tuple[str, MPCSettings | NMPCSettings]]:
    """One ``(make_controller name, settings)`` per compiled structure the reproduction flies, in the
    order its flights reach them (:func:`flight_order`), but for the first preset's (which the
    command compiles itself while the others compile ahead): the presets' MPCs, then both
    protocols' baselines. The LQRs' few small functions are left to the flights."""
    flown = [("nmpc" if preset == FULL_STATE else "mpc", _settings(preset)) for preset in flight_order(presets)[1:]]
    flown += [(baseline.controller, baseline.settings) for members in baselines.PROTOCOLS.values()
              for baseline in members.values() if baseline.controller != "lqr"]
    unique, structures = [], set()
    for name, settings in flown:
        if settings.structure not in structures:
            structures.add(settings.structure)
            unique.append((name, settings))
    return unique


def flight_order(presets: list[str]) -> list[str]:
    """The order the reproduction flies ``presets`` in: smallest structure first, the full-state NMPC
    last, so that on a cold cache the flights of a quickly compiled structure run while the larger
    ones compile ahead (the rows keep the presets' order)."""
    return sorted(presets, key=lambda preset: (preset == FULL_STATE, compile_size(_settings(preset))))


def compile_size(settings: MPCSettings | NMPCSettings) -> int:
    """How large a structure's compiled outer step is, roughly: the outer problems' decisions times
    their horizon (what the position problem's Gauss-Newton model grows with)."""
    return settings.horizon * getattr(settings, "control_horizon", settings.horizon)


def protocol_flights(scenario: Scenario) -> dict[str, dict[str, dict]]:
    """Every baseline of both protocols (:data:`impc_gym.experiments.evaluation.baselines.PROTOCOLS`) flown on ``scenario``:
    ``{protocol: {role: flight row}}``; the shared IMPCs at the paper's :data:`SHARED_T_O`."""
    flights: dict[str, dict[str, dict]] = {}
    for protocol, members in baselines.PROTOCOLS.items():
        flights[protocol] = {}
        for role, baseline in members.items():
            t_o = SHARED_T_O if protocol == "shared" and baseline.controller.endswith("impc") else None
            log = run_flight(scenario, make_controller(baseline.controller, t_o, settings=baseline.settings))
            flights[protocol][role] = {**_flight_row(log, baseline.preset), "controller": baseline.controller,
                                       "duration": scenario.duration,
                                       "t_o": log.t_o if baseline.controller.endswith("impc") else None}
    return flights


def table_iii(flights: dict[str, dict[str, dict]]) -> tuple[list[str], list[list[str]]]:
    """Table III: the baselines under both protocols, first crossing / settling time (s), beside the
    paper's flight times, then the paired differences of :data:`impc_gym.experiments.evaluation.baselines.COMPARISONS`."""

    def times(row: dict) -> str:
        first = "not reached" if row["flight_time"] is None else _fmt(row["flight_time"])
        return f"{first} / {'—' if row['settling_time'] is None else _fmt(row['settling_time'])}"

    def difference(protocol: str, first: str, second: str) -> str:
        a, b = flights[protocol][first], flights[protocol][second]
        return " / ".join(f"{baselines.flight_score(a[m], a['crashed'], a['duration']) - baselines.flight_score(b[m], b['crashed'], b['duration']):+.2f}"
                          for m in baselines.METRICS)

    header = ["protocol", *(baselines.ROLE_LABELS[role] for role in baselines.ROLES),
              *(f"{baselines.ROLE_LABELS[a]} − {baselines.ROLE_LABELS[b]}" for a, b in baselines.COMPARISONS)]
    lines = [[baselines.PROTOCOL_LABELS[protocol], *(times(rows[role]) for role in baselines.ROLES),
              *(difference(protocol, a, b) for a, b in baselines.COMPARISONS)] for protocol, rows in flights.items()]
    paper = PAPER["table_ii"]
    lines.append(["paper (flight time)", _fmt(paper["lqr"]), _fmt(paper["mpc"]), _fmt(paper["impc"]["2.4"]), "—", "—",
                  _fmt(paper["mpc"] - paper["lqr"]), "—", _fmt(paper["impc"]["2.4"] - paper["mpc"]), "—"])
    return header, lines


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _plain(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*header), fmt.format(*("-" * w for w in widths))] + [fmt.format(*r) for r in rows])


def render_tables(rows: list[dict], markdown: bool, flights: dict | None = None) -> str:
    render = _markdown if markdown else _plain
    h2, r2 = table_ii(rows)
    title = "## " if markdown else ""
    parts = []
    for preset in presets_in(rows):
        mine = of_preset(rows, preset)
        parts.append(f"{title}Table I (`{preset}`): tracking error, MPC vs IMPC (best t_o)\n\n"
                     f"{render(table_i_header(mine), table_i(mine))}\n")
    parts.append(f"{title}Table II: flight time (first time |error| < tolerance on x, y and z)\n\n{render(h2, r2)}\n")
    parts += [f"`{preset}`: {flight_time_summary(of_preset(rows, preset))}" for preset in presets_in(rows)]
    if flights:
        h3, r3 = table_iii(flights)
        parts.append(f"\n{title}Table III: the baselines under both protocols, first crossing / settling time (s); "
                     "differences scored as the tuning objective scores a flight (never reached or settled: "
                     "duration + 1 s; crash: 2 x duration)\n\n"
                     f"Shared weights: LQR and MPC `damped`, NMPC its defaults, IMPC at the paper's alpha, q_i and "
                     f"t_o = {SHARED_T_O:g}. Each tuned: the presets of `impc-tune` (impc_gym/tuned_presets.yml), "
                     f"none of them tuned on this circle.\n\n{render(h3, r3)}\n")
    return "\n".join(parts) + "\n"


# ------------------------------------------------------------------ figures


def _figures(out: Path, scenario: Scenario, logs: dict, bounds: dict[str, BoundResult], rows: list[dict],
             best_key, params: QuadrotorParams, sweep: dict) -> list[str]:
    """Figs. 4-5 (MPC against the best IMPC of the first preset), the 3-D paths and the sweep against
    ``t_o``, written into ``out``; returns their file names."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    mpc, impc = logs.get(("mpc", None)), logs.get(best_key)
    pair = [(log, label, color) for log, label, color in
            ((mpc, "MPC", "tab:blue"), (impc, f"IMPC (t_o = {_t_o_key(best_key[1])})" if impc else "", "tab:red"))
            if log is not None]
    return [_errors_figure(plt, out, pair), _inputs_figure(plt, out, pair, params),
            _paths_figure(plt, out, scenario, logs, bounds), _sweep_figure(plt, out, scenario, rows, sweep)]


def _errors_figure(plt, out: Path, pair: list[tuple]) -> str:
    """Fig. 4: per-axis errors and the attitude of the ``(log, label, color)`` flights of ``pair``."""
    # Fig. 4: per-axis errors and the attitude.
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for log, label, color in pair:
        err = log.states[:, :3] - log.targets
        for i in range(3):
            axes[0, i].plot(log.times, err[:, i], color=color, lw=1.2, label=label)
            axes[1, i].plot(log.times, np.degrees(log.states[:, 3 + i]), color=color, lw=1.2, label=label)
        if log.flight_time is not None:
            for ax in axes.ravel():
                ax.axvline(log.flight_time, color=color, ls=":", lw=0.9)
    for i, name in enumerate("xyz"):
        axes[0, i].set_title(f"{name} error (position - target)")
        axes[0, i].set_ylabel("m")
    for i, name in enumerate(("roll", "pitch", "yaw")):
        axes[1, i].set_title(f"{name} angle" + (" (error vs 0)" if name == "yaw" else " (angle itself)"))
        axes[1, i].set_ylabel("deg")
        axes[1, i].set_xlabel("time, s")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle("Errors and attitude, MPC vs IMPC (dotted: flight time); attitude references are not logged")
    return save_figure(fig, out, "errors.png")


def _inputs_figure(plt, out: Path, pair: list[tuple], params: QuadrotorParams) -> str:
    """Fig. 5: the rotor inputs of ``pair``'s flights in the paper's normalised units."""
    # Fig. 5: rotor inputs in the paper's normalised units.
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True)
    for log, label, color in pair:
        u_norm = PAPER_INPUT_SCALE * log.inputs / params.u_max
        for i, ax in enumerate(axes.ravel()):
            ax.step(log.control_times, u_norm[:, i], where="post", color=color, lw=1.0, label=label)
    for i, ax in enumerate(axes.ravel()):
        ax.axhline(PAPER_INPUT_SCALE * params.u_hover / params.u_max, color="gray", ls="--", lw=0.8,
                   label="hover" if i == 0 else None)
        ax.set_title(f"rotor {i + 1}: u_norm = 5 u / u_max")
        ax.set_ylim(-0.2, PAPER_INPUT_SCALE + 0.2)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time, s")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle("Rotor inputs (squared speeds, normalised to the paper's 0..5 range)")
    return save_figure(fig, out, "inputs.png")


def _paths_figure(plt, out: Path, scenario: Scenario, logs: dict, bounds: dict[str, BoundResult]) -> str:
    """The 3-D paths of every run of the first preset, with the target and the bounds' trajectories."""
    # 3D paths of every run, with the target and the bound trajectories.
    fig = plt.figure(figsize=(9, 7.5))
    ax = fig.add_subplot(projection="3d")
    t_fine = np.linspace(0.0, scenario.duration, 1000)
    target = scenario.target.kinematics(t_fine)[0]
    ax.plot(*target.T, color="black", lw=1.0, ls="--", label="target")
    cmap = plt.get_cmap("viridis")
    impc_logs = [(k, v) for k, v in logs.items() if k[0] == "impc"]
    for (name, t_o), log in logs.items():
        if name == "impc":
            idx = [k for k, _ in impc_logs].index((name, t_o))
            color, label = cmap(idx / max(len(impc_logs) - 1, 1)), f"IMPC t_o = {_t_o_key(t_o)}"
        else:
            color, label = {"lqr": "tab:green", "mpc": "tab:blue"}[name], name.upper()
        ax.plot(*log.states[:, :3].T, color=color, lw=1.0, label=label)
    for mode, res in bounds.items():
        if res.success:
            ax.plot(*res.states[:, :3].T, color={"intercept": "tab:orange", "rendezvous": "tab:purple"}[mode],
                    lw=2.0, label=f"bound ({mode}), T = {res.flight_time:.2f} s")
            ax.scatter(*res.states[-1, :3], color="k", marker="x", s=30)
    ax.scatter(*scenario.start, color="k", marker="o", s=25, label="start")
    ax.set_xlabel("x, m")
    ax.set_ylabel("y, m")
    ax.set_zlabel("z, m")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title("Paths of all controllers and the time-optimal bounds")
    return save_figure(fig, out, "paths3d.png")


def _sweep_figure(plt, out: Path, scenario: Scenario, rows: list[dict], sweep: dict) -> str:
    """First crossing, settling time and IAE against ``t_o``, per preset, on the fine sweep."""
    # First crossing, settling time and IAE against t_o, per preset, on the fine sweep.
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    metrics = (("flight_time", "first crossing (the paper's flight time), s"), ("settling_time", "settling time, s"),
               ("iae", "IAE, m s"))
    colors = {"damped": "tab:red", "paper_literal": "tab:gray", FULL_STATE: "tab:blue"}
    for preset, curve in sweep.items():
        color = colors.get(preset, "tab:brown")
        base = {r["controller"]: r for r in of_preset(rows, preset) if r["controller"] in ("lqr", "mpc")}
        for ax, (key, label) in zip(axes, metrics):
            values = [np.nan if v is None else v for v in curve[key]]
            ax.plot(curve["t_o"], values, ".-", color=color, lw=1.0, label=f"IMPC, `{preset}`")
            missing = [t for t, v in zip(curve["t_o"], curve[key]) if v is None]
            if missing:
                ax.scatter(missing, [scenario.duration] * len(missing), marker="v", color=color, s=12,
                           label=f"not reached in {scenario.duration:g} s, `{preset}`")
            for name, ls in (("mpc", "--"), ("lqr", ":")):
                value = base.get(name, {}).get(key)
                if value is not None:
                    ax.axhline(value, color=color, ls=ls, lw=1.0, label=f"{name.upper()}, `{preset}` ({value:.2f})")
            ax.set_xlabel("t_o, s")
            ax.set_title(label)
            ax.grid(alpha=0.3)
    paper_t = sorted(float(k) for k in PAPER["table_ii"]["impc"])
    axes[0].plot(paper_t, [PAPER["table_ii"]["impc"][_t_o_key(t)] for t in paper_t], "d", color="k", label="IMPC (paper)")
    axes[0].axhline(PAPER["table_ii"]["mpc"], color="k", ls="--", lw=0.8, label="MPC (paper)")
    for ax in axes:
        ax.set_ylim(bottom=0)
    axes[2].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("IMPC against t_o on the paper's circle (0.25-s grid)")
    fig.tight_layout()
    return save_figure(fig, out, "flight_time_vs_t_o.png")


# ------------------------------------------------------------------ the whole reproduction


def _settings(preset: str) -> MPCSettings | NMPCSettings:
    return NMPCSettings() if preset == FULL_STATE else PRESETS[preset]


@dataclasses.dataclass(frozen=True)
class PaperSetup:
    """What the paper reproduction flies: by default the paper's experiment (module docstring)."""

    duration: float = PAPER_DURATION
    """Flight duration, s (ignored when ``scenario`` is given)."""
    t_os: tuple[float, ...] = PAPER_T_OS
    """The IMPC ``t_o`` values of Table II, s."""
    bound_intervals: int = BOUND_INTERVALS
    """Shooting intervals of the time-optimal bounds."""
    scenario: Scenario | dict | None = None
    """Another scenario than the paper's (for tests and studies)."""
    presets: tuple[str, ...] = REPRODUCTION_PRESETS
    """Controller presets (:data:`~impc_gym.controllers.PRESETS` names, or :data:`FULL_STATE`), the first
    one's flights in Figs. 4-5."""
    sweep_t_os: tuple[float, ...] = SWEEP_T_OS
    """The fine ``t_o`` grid of the sweep, s (empty: no sweep)."""


def reproduce_paper(out_dir: str | Path = "results/paper", setup: PaperSetup = PaperSetup(), progress: bool = True,
                    echo: bool = False, figures: bool = True) -> dict:
    """Run the paper's experiment and write the results (see the module docstring). It flies in this
    process and has no ``resume``: it takes ``progress`` alone of
    :class:`~impc_gym.experiments.common.options.RunOptions`.

    Args:
        out_dir: output directory (created).
        setup: what is flown (:class:`PaperSetup`).
        progress: show a tqdm progress bar on stderr.
        echo: print the tables to stdout.
        figures: write the PNG figures.

    Returns:
        The content of ``results.json``.
    """
    started = time.perf_counter()
    scenario = as_scenario(setup.scenario) if setup.scenario is not None else reproduction_scenario(setup.duration)
    bound_intervals = setup.bound_intervals
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_os = [float(t) for t in setup.t_os]
    sweep_t_os = [float(t) for t in setup.sweep_t_os]
    presets = list(setup.presets)
    for preset in presets:
        if preset not in PRESETS and preset != FULL_STATE:
            raise ValueError(f"preset must be one of {sorted(PRESETS)} or {FULL_STATE!r}, got {preset!r}")
    runs = [("lqr", None), ("mpc", None)] + [("impc", t) for t in t_os]
    bar = progress_bar(len(presets) * (len(runs) + len(sweep_t_os)) + len(BOUND_MODES) + 1, "reproduction", "run",
                       progress)
    with on_compile(CompileSteps(bar)), compiled_ahead(structures_flown(presets)):
        rows, logs, sweep, params = fly_presets(scenario, presets, runs, sweep_t_os, bar)
        bounds = solve_bounds(scenario, params, bound_intervals, bar)
        rows += [_bound_row(bounds[mode]) for mode in BOUND_MODES]
        bar.set_postfix_str("both protocols' baselines")
        flights = protocol_flights(scenario)
    bar.update()
    bar.set_postfix_str("figures")

    best = {preset: best_impc(of_preset(rows, preset)) for preset in presets}
    best_key = ("impc", best[presets[0]]["t_o"]) if best[presets[0]] else None
    written = _figures(out, scenario, logs, bounds, rows, best_key, params, sweep) if figures else []
    bar.close()
    result = {
        "scenario": scenario.to_dict(),
        "t_os": t_os,
        "alpha": MPCSettings().alpha,
        "bound_intervals": bound_intervals,
        "presets": presets,
        "rows": rows,
        "sweep": sweep,
        "best_impc_t_o": {preset: (b["t_o"] if b else None) for preset, b in best.items()},
        "protocols": flights,
        "paper": PAPER,
        "notes": reproduction_notes(scenario, presets, bound_intervals),
        "figures": written,
        "wall_time_s": None,
    }
    return write_reproduction(out, result, scenario, started, echo)


def fly_presets(scenario: Scenario, presets: list[str], runs: list[tuple], sweep_t_os: list[float],
                bar) -> tuple[list[dict], dict, dict[str, dict], QuadrotorParams]:
    """Every run of Tables I and II and the fine sweep of ``t_o``, per preset.

    Args:
        scenario: the scenario flown.
        presets: the presets (the first one's logs are kept for Figs. 4-5).
        runs: ``(controller, t_o)`` pairs of the tables.
        sweep_t_os: the sweep's ``t_o`` grid.
        bar: the progress bar, moved once per flight.

    Returns:
        The rows, the first preset's logs by ``(controller, t_o)``, the sweep's curves by preset and the
        plant's parameters.
    """
    full_state = {"mpc": "nmpc", "impc": "nmpc-impc"}
    rows_of: dict[str, list[dict]] = {}
    logs: dict = {}
    sweep: dict[str, dict] = {}
    params = None
    for preset in flight_order(presets):
        settings = _settings(preset)
        rows = rows_of.setdefault(preset, [])
        for name, t_o in runs:
            bar.set_postfix_str(f"{preset} {name}" if t_o is None else f"{preset} {name} t_o={_t_o_key(t_o)}")
            if preset == FULL_STATE and name == "lqr":
                bar.update()
                continue
            controller = make_controller(full_state.get(name, name) if preset == FULL_STATE else name, t_o,
                                         settings=settings)
            params = controller.params
            log = run_flight(scenario, controller)
            if preset == presets[0]:
                logs[(name, t_o)] = log
            rows.append(_flight_row(log, preset))
            bar.update()
        curve = {"t_o": sweep_t_os, "flight_time": [], "settling_time": [], "iae": []}
        controller = make_controller("nmpc-impc" if preset == FULL_STATE else "impc", settings=settings)
        for t_o in sweep_t_os:
            bar.set_postfix_str(f"{preset} sweep t_o={_t_o_key(t_o)}")
            controller.t_o = t_o
            row = _flight_row(run_flight(scenario, controller), preset)
            for key in ("flight_time", "settling_time", "iae"):
                curve[key].append(row[key])
            bar.update()
        sweep[preset] = curve
    return [row for preset in presets for row in rows_of[preset]], logs, {p: sweep[p] for p in presets}, params


def solve_bounds(scenario: Scenario, params: QuadrotorParams, intervals: int, bar) -> dict[str, BoundResult]:
    """Both readings of the time-optimal bound. Rendezvous first: its solution warm-starts intercept and
    is feasible for it, so the intercept time is never above the rendezvous time."""
    bounds: dict[str, BoundResult] = {}
    for mode in reversed(BOUND_MODES):
        bar.set_postfix_str(f"bound {mode}")
        bounds[mode] = time_optimal_bound(scenario, mode, params=params, intervals=intervals,
                                          warm_start=bounds.get("rendezvous") if mode == "intercept" else None)
        bar.update()
    return bounds


def reproduction_notes(scenario: Scenario, presets: list[str], bound_intervals: int) -> list[str]:
    """The notes of ``results.{json,md}``: the choices the paper does not state."""
    return [
        f"Scenario: the paper's circle with duration {scenario.duration:g} s (paper_scenario() defaults to 8 s; "
        "10 s lets slower controllers finish).",
        "Total error: per-axis sum of |error| over every 0.01-s control step; the paper's sampling is unknown, "
        "so compare MPC with IMPC, not our totals with the paper's.",
        "Min error: per-axis minimum over the control steps, including t = 0; an axis on which the start "
        "coincides with the target at t = 0 (y on the paper's circle) has min error 0.",
        "Best IMPC: smallest flight time, ties to the smaller summed total error.",
        "Presets: " + "; ".join(f"{p} = {_settings(p)}" for p in presets) + ".",
        "IAE: integral of the distance to the target over the flight (m s).",
        "Bounds: open-loop minimum time on the true plant (known mass and wind), "
        f"{bound_intervals} shooting intervals; see impc_gym/simulation/bound.py for how close to a strict lower bound it is.",
    ]


def write_reproduction(out: Path, result: dict, scenario: Scenario, started: float, echo: bool) -> dict:
    """Write ``results.{md,json}`` of ``result`` into ``out`` (its wall time set from ``started``, a
    ``time.perf_counter()``) and print the tables with ``echo``; returns ``result``."""
    rows, flights = result["rows"], result["protocols"]
    tables_md = render_tables(rows, markdown=True, flights=flights)
    result["wall_time_s"] = round(time.perf_counter() - started, 3)
    md = ["# Paper reproduction", "",
          f"Scenario: `{json.dumps(scenario.to_dict())}`", "",
          tables_md, "## Notes", ""] + [f"- {n}" for n in result["notes"]] + [
          "", f"Wall time: {result['wall_time_s']:.1f} s.", ""]
    (out / "results.md").write_text("\n".join(md))
    (out / "results.json").write_text(json.dumps(result, indent=2, default=_json_default))
    if echo:
        print(render_tables(rows, markdown=False, flights=flights))
        print(f"wall time {result['wall_time_s']:.1f} s; results in {out}/")
    return result


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
