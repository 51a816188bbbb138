#!/usr/bin/env python
"""Held-out evaluation of trained t_o agents on random scenarios (issue 6's "must show").

    python benchmarks/bench_agents.py runs/linucb/model.json runs/ppo/model.zip --n-test 100 --test-seed 12345

Draws ``--n-test`` scenarios of ``FlightTime-v0(scenario_sampler=True)`` from ``--test-seed`` (use a
seed other than the training one), flies every t_o of ``--grid`` on each (the fixed-t_o table), and
reports for each fixed t_o, the best single fixed t_o (chosen on this test set: an optimistic
baseline), the per-scenario oracle over the grid, and each model (its deterministic prediction
flown on each scenario): mean reward (= -flight time, or the env's penalty) with a 95% bootstrap CI,
and the paired difference model - best fixed with its CI. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import impc_gym  # noqa: E402,F401
from agents import load_agent  # noqa: E402
from agents.bandits import DEFAULT_GRID  # noqa: E402
from impc_gym.policy_eval import bootstrap_mean  # noqa: E402


def bootstrap_ci(x):
    """``[mean, lo, hi]``: the evaluation's bootstrap (:func:`impc_gym.policy_eval.bootstrap_mean`)."""
    ci = bootstrap_mean(x)
    return [ci["mean"], ci["lo"], ci["hi"]]


def table_duration_bound(scenarios):
    """Rewards below ``-duration`` are unreached flights (the env's penalty ``-(duration + 1 + d)``)."""
    return np.array([s["duration"] for s in scenarios])


def fly(env, scenario, t_o):
    env.reset(options={"scenario": scenario})
    return float(env.step(np.array([t_o], np.float64))[1])


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("models", nargs="*")
    p.add_argument("--n-test", type=int, default=100)
    p.add_argument("--test-seed", type=int, default=12345)
    p.add_argument("--grid", type=float, nargs="+", default=list(DEFAULT_GRID))
    args = p.parse_args(argv)
    env = gym.make("impc_gym/FlightTime-v0", scenario_sampler=True)
    env.reset(seed=args.test_seed)
    scenarios, feats = [], []
    for _ in range(args.n_test):
        obs, info = env.reset()
        scenarios.append(info["scenario"])
        feats.append(obs)
    feats = np.array(feats)
    t0 = time.time()
    table = np.array([[fly(env, s, t) for t in args.grid] for s in scenarios])  # (n, k)
    out = {"n_test": args.n_test, "test_seed": args.test_seed, "grid": args.grid,
           "table_wall_s": round(time.time() - t0, 1)}
    out["fixed"] = {f"{t:g}": bootstrap_ci(table[:, j]) for j, t in enumerate(args.grid)}
    jb = int(np.argmax(table.mean(axis=0)))
    best = table[:, jb]
    out["best_fixed_t_o"] = args.grid[jb]
    out["best_fixed"] = bootstrap_ci(best)
    out["oracle_per_scenario"] = bootstrap_ci(table.max(axis=1))
    out["unreached_fraction_per_fixed"] = {f"{t:g}": float((table[:, j] < -table_duration_bound(scenarios)).mean())
                                           for j, t in enumerate(args.grid)}
    out["models"] = {}
    for path in args.models:
        agent = load_agent(path)
        actions, _ = agent.predict(feats.astype(np.float32))
        t_o = agent.action_map.to_seconds(actions).reshape(-1)
        rewards = []
        for s, t in zip(scenarios, t_o):
            hit = [j for j, g in enumerate(args.grid) if abs(g - t) < 1e-6]
            rewards.append(table[len(rewards), hit[0]] if hit else fly(env, s, float(t)))
        rewards = np.array(rewards)
        diff = rewards - best
        out["models"][path] = {"mean_ci": bootstrap_ci(rewards), "minus_best_fixed_ci": bootstrap_ci(diff),
                               "median_minus_best_fixed": float(np.median(diff)),
                               "better_worse_tied": [int((diff > 1e-9).sum()), int((diff < -1e-9).sum()),
                                                     int((abs(diff) <= 1e-9).sum())],
                               "minus_oracle_mean": float((rewards - table.max(axis=1)).mean()),
                               "t_o_mean": float(t_o.mean()), "t_o_std": float(t_o.std())}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
