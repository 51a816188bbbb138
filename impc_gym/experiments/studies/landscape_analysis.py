"""The landscape's table from its flights: per reward of :data:`impc_gym.core.rewards.REWARDS` (every
arm's reward from the same flights), the best fixed arm (highest mean reward over the scenarios), the
oracle (the best arm per scenario) and its gain over the best fixed arm (paired BCa CI over scenarios,
absolute and in % of the best fixed mean), the curves' smoothness along ``t_o``
(:func:`interior_extrema`), and the full-information ceilings of
:mod:`impc_gym.experiments.common.ceilings` on the scenarios' features (t = 0, or in flight at the
switch)."""

from __future__ import annotations

from typing import Any

import numpy as np

from impc_gym.core.rewards import REWARDS, reward_value
from impc_gym.core.scenarios import Scenario
from impc_gym.envs.flight_time import context_features
from impc_gym.experiments.common.ceilings import (
    PREDICTORS,
    ceiling,
)
from impc_gym.experiments.common.stats import bootstrap_mean


def interior_extrema(curve: np.ndarray, rel_tol: float = 0.05) -> int:
    """Turning points strictly inside ``curve`` (a 1-D array along ``t_o``), counted with
    hysteresis: a reversal counts once the curve has retraced more than ``rel_tol`` of its range
    from the last extreme, so that the 0.01-s quantisation of the flight times and slow drifts on a
    plateau are no extrema while a genuine dip or bump is one."""
    curve = np.asarray(curve, float)
    tol = rel_tol * float(np.ptp(curve)) if curve.size else 0.0
    if tol == 0.0:
        return 0
    count, direction = 0, 0  # direction: +1 rising, -1 falling, 0 not yet decided
    low = high = extreme = curve[0]
    for value in curve[1:]:
        if direction == 0:
            low, high = min(low, value), max(high, value)
            if value - low > tol or high - value > tol:
                direction, extreme = (1 if value - low > tol else -1), value
        elif (value - extreme) * direction > 0:
            extreme = value
        elif (extreme - value) * direction > tol:
            count, direction, extreme = count + 1, -direction, value
    return count


def analyse(arms: list[dict], features: np.ndarray, rewards: np.ndarray, mpc: np.ndarray | None = None,
            seed: int = 0, predictors: tuple[str, ...] = PREDICTORS) -> dict:
    """The table row of one reward (module docstring).

    Args:
        arms: the arms (``{"t_o", "alpha", "q_i"}``), one per column of ``rewards``.
        features: ``(n, d)`` t = 0 features per scenario.
        rewards: ``(n, arms)`` rewards, higher is better.
        mpc: ``(n,)`` the MPC's rewards (the reference), or ``None``.
        seed: of the split and of the bootstrap.
        predictors: names of :data:`PREDICTORS`.
    """
    rewards = np.asarray(rewards, float)
    means = rewards.mean(axis=0)
    best = int(np.argmax(means))
    oracle = rewards.max(axis=1)
    oracle_arm = np.argmax(rewards, axis=1)
    gain = bootstrap_mean(oracle - rewards[:, best], seed=seed)
    out: dict[str, Any] = {
        "n": int(rewards.shape[0]), "best_fixed": arms[best], "best_fixed_reward": float(means[best]),
        "oracle_reward": float(oracle.mean()), "oracle_gain": gain,
        "oracle_gain_pct": 100.0 * gain["mean"] / abs(float(means[best])) if means[best] != 0 else None,
        "oracle_t_o_median": float(np.median([arms[i]["t_o"] for i in oracle_arm])),
        "oracle_at_grid_ends": float(np.mean([arms[i]["t_o"] in (arms[0]["t_o"], arms[-1]["t_o"]) for i in oracle_arm])),
        "mpc_reward": None if mpc is None else float(np.mean(mpc)),
        "best_fixed_vs_mpc": None if mpc is None else bootstrap_mean(rewards[:, best] - np.asarray(mpc), seed=seed),
    }
    groups = t_o_groups(arms)
    if len(groups) == 1:  # the t_o action: smoothness along t_o, and the paper's "best t_o near the flight time"
        extrema = [interior_extrema(row) for row in rewards]
        out["interior_extrema_mean"] = float(np.mean(extrema))  # per scenario, along t_o
        out["two_or_more_extrema"] = float(np.mean([e >= 2 for e in extrema]))
        if mpc is not None and np.ptp(mpc) > 0 and np.ptp(oracle_arm) > 0:
            from scipy.stats import spearmanr  # heavy to import (impc_gym.experiments.common.stats)

            out["spearman_best_t_o_vs_mpc"] = float(spearmanr([arms[i]["t_o"] for i in oracle_arm], -np.asarray(mpc))[0])
    out["ceilings"] = {name: ceiling(features, rewards, name, seed) for name in predictors}
    return out


def t_o_groups(arms: list[dict]) -> dict[tuple, list[int]]:
    """Column indices of the arms grouped by ``(alpha, q_i)``, each group in the order of ``t_o``."""
    groups: dict[tuple, list[int]] = {}
    for i, arm in enumerate(arms):
        groups.setdefault((arm["alpha"], arm["q_i"]), []).append(i)
    return {k: sorted(v, key=lambda i: arms[i]["t_o"]) for k, v in groups.items()}


def complete(result: dict) -> bool:
    """Whether every flight of a landscape task's ``result`` succeeded (else its scenario is left out)."""
    return "arms" in result and "error" not in result["mpc"] and all("error" not in m for m in result["arms"])


def ceiling_features(scenarios: list[dict], kept: list[dict], switch_at: float | None) -> np.ndarray:
    """``(n, d)`` features of the complete scenarios ``kept`` for the ceiling: the t = 0 features of
    ``FlightTime-v0`` without a switch, else the in-flight features each task recorded at the switch."""
    if switch_at is None:
        return np.array([context_features(Scenario.from_dict(scenarios[r["index"]])) for r in kept], float)
    return np.array([r["features"] for r in kept], float).reshape(len(kept), -1)


def reward_matrix(entries: list[list[dict]], reward: str, crash_distance: float) -> np.ndarray:
    """``(n, arms)`` rewards of ``reward`` from the measures of complete scenarios."""
    return np.array([[reward_value(reward, m, crash_distance) for m in row] for row in entries], float)


def reward_table(arms: list[dict], features: np.ndarray, kept: list[dict], crash_distance: float,
                 seed: int, count_flat: bool = False) -> dict:
    """Per reward of :data:`impc_gym.core.rewards.REWARDS`, :func:`analyse`'s row of the complete scenarios'
    results ``kept`` (``None`` with fewer than 4 of them).

    Args:
        arms: the arms.
        features: ``(len(kept), d)`` the ceiling's features (:func:`ceiling_features`).
        kept: the complete scenarios' task results.
        crash_distance: of the rewards' crash penalty, m.
        seed: of the split and of the bootstrap.
        count_flat: add ``flat_rows``, the scenarios whose reward is the same in every arm.
    """
    entries = [r["arms"] for r in kept]
    table = {}
    for reward in REWARDS:
        rewards = reward_matrix(entries, reward, crash_distance)
        mpc = np.array([reward_value(reward, r["mpc"], crash_distance) for r in kept], float)
        table[reward] = analyse(arms, features, rewards, mpc, seed) if len(kept) >= 4 else None
        if count_flat and table[reward] is not None:
            table[reward]["flat_rows"] = int(np.sum(np.ptp(rewards, axis=1) == 0))
    return table
