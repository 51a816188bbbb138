#!/usr/bin/env python
"""Train an agent to choose the IMPC time parameter ``t_o`` (issue 6).

    python train.py --agent ucb                                    # paper scenario, 300 flights
    python train.py --agent linucb --random-scenarios --steps 600 --out runs/linucb
    python train.py --agent ppo --random-scenarios --n-envs 2 --steps 600 --tensorboard
    python train.py --agent ucb --out runs/ucb --resume            # continue a stopped run
    python train.py --agent linucb --env-config env_configs/conservative.yml --steps 3000

Writes into ``--out``: ``config.yml`` (the resolved configuration), ``progress.csv`` (one row per
finished episode: ``step, reward, flight_time, t_o``; ``flight_time`` empty when not reached),
``checkpoint/`` (model + ``state.json``, every ``--checkpoint-every`` steps) and the final model
(``model.json`` for bandits / policy search, ``model.zip`` for PPO / SAC: SB3's zip, load trusted
files only). ``--resume`` reloads the checkpoint and the stored ``config.yml`` (``--steps`` may raise
the total), keeps the ``progress.csv`` rows up to the checkpoint's step (rows after it are flown
again) and continues. The env is reseeded from ``(seed, step)`` at every (re)start.

Hyperparameters: ``--config FILE`` or, by default, ``hyperparams/<agent>.yml`` when it exists; the
file maps env ids to hyperparameter dicts (as rl-zoo3), e.g.
``impc_gym/FlightTime-v0: {c: 1.0}``. Unknown keys raise ``ValueError`` naming the key and the
allowed ones.

Env: ``--env-config FILE`` passes the YAML file's ``scenario_sampler`` (ranges of the random scenarios;
a dict implies random scenarios) and ``controller_settings`` (:class:`~impc_gym.controllers.MPCSettings`
fields of the IMPC) to the env, e.g. ``env_configs/conservative.yml``; they are stored in
``config.yml``, and ``evaluate.py --policy`` flies its baselines with the same ones.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import yaml

import impc_gym  # noqa: F401  (registers the envs)
from agents import AGENT_NAMES, SB3_NAMES, agent_class, make_agent, validate_hyperparams
from impc_gym.envs.base import load_env_config
from impc_gym.envs.flight_time import N_CONTEXT

HERE = Path(__file__).resolve().parent
DEFAULT_ENV = "impc_gym/FlightTime-v0"
DEFAULT_STEPS = 300
PROGRESS_COLUMNS = ("step", "reward", "flight_time", "t_o")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agent", choices=AGENT_NAMES, help="agent name (required unless --resume)")
    p.add_argument("--env", default=None, help=f"env id (default {DEFAULT_ENV})")
    p.add_argument("--steps", type=int, default=None, help=f"total steps = flights on FlightTime-v0 (default {DEFAULT_STEPS})")
    p.add_argument("--seed", type=int, default=None, help="seed of agent and env (default 0)")
    p.add_argument("--n-envs", type=int, default=None, help="parallel async envs for ppo/sac (default 1)")
    p.add_argument("--random-scenarios", action="store_true", default=None, help="scenario_sampler=True (default: the paper's scenario)")
    p.add_argument("--env-config", default=None, metavar="FILE",
                   help="YAML env keyword arguments (scenario_sampler, controller_settings), e.g. env_configs/conservative.yml")
    p.add_argument("--config", default=None, help="YAML hyperparameters keyed by env id (default hyperparams/<agent>.yml)")
    p.add_argument("--out", default=None, help="run directory (default runs/<agent>-<seed>)")
    p.add_argument("--tensorboard", action="store_true", default=None, help="tensorboard logs in <out>/tb (ppo/sac)")
    p.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints (default 50)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--no-progress-bar", action="store_true", help="no tqdm bar")
    return p.parse_args(argv)


def load_hyperparams(path: str | os.PathLike | None, agent: str, env_id: str) -> dict:
    """The ``env_id`` section of the YAML file (``{}`` when the file or section is absent); validated."""
    if path is None:
        default = HERE / "hyperparams" / f"{agent}.yml"
        if not default.exists():
            return {}
        path = default
    if not Path(path).is_file():
        raise ValueError(f"--config {path}: no such file")
    with open(path, encoding="utf-8") as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: must map env ids to hyperparameter dicts, got {type(data).__name__}")
    section = data.get(env_id) or {}
    if not isinstance(section, dict):
        raise ValueError(f"{path}: section {env_id!r} must be a dict of hyperparameters")
    validate_hyperparams(agent, section)
    return dict(section)


def make_env(cfg: dict):
    kwargs = {"scenario_sampler": bool(cfg["random_scenarios"]), **cfg.get("env_kwargs", {})}
    if cfg["agent"] in SB3_NAMES:
        kwargs["normalize_action"] = True
        if cfg["n_envs"] > 1:
            from agents.sb3 import make_vec_env
            return make_vec_env(cfg["env"], cfg["n_envs"], **kwargs)
    elif cfg["n_envs"] != 1:
        raise ValueError(f"agent {cfg['agent']!r} learns on one env: use --n-envs 1")
    return gym.make(cfg["env"], **kwargs)


def seed_env(env, cfg: dict, step: int):
    """``(env, seed)``: episodic agents' env reset with the seed of ``step``; SB3's as a VecEnv."""
    seed = cfg["seed"] + 1_000_003 * step
    if cfg["agent"] in SB3_NAMES:
        from agents.sb3 import as_sb3_vec_env
        return as_sb3_vec_env(env), seed
    env.reset(seed=seed)
    return env, seed


class ProgressWriter:
    def __init__(self, path: Path, keep_until: int | None):
        self.path = path
        rows = []
        if keep_until is not None and path.exists():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= keep_until]
        self.f = open(path, "w", newline="")
        self.w = csv.DictWriter(self.f, fieldnames=PROGRESS_COLUMNS)
        self.w.writeheader()
        self.w.writerows(rows)
        self.f.flush()
        self.kept = len(rows)

    def __call__(self, rec: dict) -> None:
        self.w.writerow({"step": rec["step"], "reward": f"{rec['reward']:.6g}",
                         "flight_time": "" if rec["flight_time"] is None else f"{rec['flight_time']:.6g}",
                         "t_o": "" if rec["t_o"] is None else f"{rec['t_o']:.6g}"})

    def flush(self):
        self.f.flush()

    def close(self):
        self.f.close()


def model_name(agent: str) -> str:
    return "model.zip" if agent in SB3_NAMES else "model.json"


def save_checkpoint(agent, out: Path, cfg: dict, writer: ProgressWriter) -> None:
    ck = out / "checkpoint"
    ck.mkdir(exist_ok=True)
    writer.flush()
    agent.save(ck / model_name(cfg["agent"]))
    if hasattr(agent, "save_replay_buffer"):
        agent.save_replay_buffer(ck / "replay_buffer.pkl")
    tmp = ck / "state.json.tmp"
    tmp.write_text(json.dumps({"step": agent.num_steps}))
    os.replace(tmp, ck / "state.json")


def resolve_config(args) -> dict:
    if args.resume:
        if args.out is None:
            raise ValueError("--resume needs --out (the run directory)")
        path = Path(args.out) / "config.yml"
        if not path.exists():
            raise ValueError(f"--resume: {path} does not exist")
        cfg = yaml.safe_load(path.read_text())
        if args.agent is not None and args.agent != cfg["agent"]:
            raise ValueError(f"--resume: the run in {args.out} trains {cfg['agent']!r}, not {args.agent!r}")
        if args.steps is not None:
            if args.steps < 1:
                raise ValueError(f"--steps must be an integer >= 1, got {args.steps}")
            cfg["steps"] = args.steps
        return cfg
    if args.agent is None:
        raise ValueError("--agent is required (or --resume with --out)")
    def given(value, default):
        return default if value is None else value  # an explicit 0 must reach the checks below

    cfg = {"agent": args.agent, "env": args.env or DEFAULT_ENV, "steps": given(args.steps, DEFAULT_STEPS),
           "seed": given(args.seed, 0), "n_envs": given(args.n_envs, 1),
           "random_scenarios": bool(args.random_scenarios), "checkpoint_every": given(args.checkpoint_every, 50),
           "tensorboard": bool(args.tensorboard)}
    cfg["out"] = args.out or f"runs/{args.agent}-{cfg['seed']}"
    cfg["env_config"] = None if args.env_config is None else str(args.env_config)
    cfg["env_kwargs"] = {} if args.env_config is None else load_env_config(args.env_config)
    cfg["hyperparams"] = load_hyperparams(args.config, args.agent, cfg["env"])
    cfg["config_file"] = None if args.config is None else str(args.config)
    if cfg["agent"] not in SB3_NAMES and cfg["n_envs"] != 1:
        raise ValueError(f"agent {cfg['agent']!r} learns on one env: use --n-envs 1")
    for option, key in (("--steps", "steps"), ("--n-envs", "n_envs"), ("--checkpoint-every", "checkpoint_every")):
        if cfg[key] < 1:
            raise ValueError(f"{option} must be an integer >= 1, got {cfg[key]}")
    return cfg


def main(argv=None) -> dict:
    args = parse_args(argv)
    cfg = resolve_config(args)
    out = Path(args.out if args.resume else cfg["out"])
    out.mkdir(parents=True, exist_ok=True)
    name = cfg["agent"]
    hp = dict(cfg["hyperparams"])
    hp.setdefault("seed", cfg["seed"])
    if name in SB3_NAMES and cfg.get("tensorboard"):
        hp.setdefault("tensorboard_log", str(out / "tb"))

    done = 0
    if args.resume:
        state = json.loads((out / "checkpoint" / "state.json").read_text())
        done = int(state["step"])
        agent = agent_class(name).load(out / "checkpoint" / model_name(name))
        if hasattr(agent, "load_replay_buffer"):
            agent.load_replay_buffer(out / "checkpoint" / "replay_buffer.pkl")
        writer = ProgressWriter(out / "progress.csv", keep_until=done)
    else:
        agent = make_agent(name, **hp)
        writer = ProgressWriter(out / "progress.csv", keep_until=None)
    (out / "config.yml").write_text(yaml.safe_dump(cfg, sort_keys=False))

    env = make_env(cfg)
    env, env_seed = seed_env(env, cfg, done)
    if name in SB3_NAMES:
        env.seed(env_seed)
    bar = None
    if not args.no_progress_bar:
        from tqdm import tqdm
        bar = tqdm(total=cfg["steps"], initial=min(done, cfg["steps"]), desc=f"{name} {cfg['env']}", unit="step")
    last = [done]

    def on_episode(rec):
        writer(rec)
        if bar is not None:
            bar.update(max(0, min(rec["step"], cfg["steps"]) - last[0]))
            last[0] = max(last[0], min(rec["step"], cfg["steps"]))
            bar.set_postfix(reward=f"{rec['reward']:.2f}", t_o=f"{rec['t_o']:.2f}" if rec["t_o"] is not None else "-")

    t0 = time.time()
    try:
        while agent.num_steps < cfg["steps"]:
            chunk = min(cfg["checkpoint_every"] - agent.num_steps % cfg["checkpoint_every"], cfg["steps"] - agent.num_steps)
            agent.learn(env, chunk, callback=on_episode)
            save_checkpoint(agent, out, cfg, writer)
    finally:
        if bar is not None:
            bar.close()
        writer.close()
        env.close()
    agent.save(out / model_name(name))
    wall = time.time() - t0
    with open(out / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    tail = [float(r["reward"]) for r in rows[-50:]]
    summary = {"agent": name, "steps": agent.num_steps, "wall_time_s": round(wall, 2), "rows": len(rows),
               "mean_reward_last_50": float(np.mean(tail)) if tail else None, "out": str(out)}
    if name not in SB3_NAMES and not agent.contextual:
        summary["greedy_t_o"] = float(agent.action_map.to_seconds(agent.predict(np.zeros(N_CONTEXT))[0])[0]) \
            if agent.obs_dim in (None, N_CONTEXT) else None
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    try:
        main()
    except ValueError as e:
        print(f"train.py: error: {e}", file=sys.stderr)
        sys.exit(2)
