#!/usr/bin/env python
"""Train an agent to choose the IMPC time parameter ``t_o``.

    python train.py --agent ucb                                    # paper scenario, 300 flights
    python train.py --agent linucb --random-scenarios --steps 600 --out runs/linucb
    python train.py --agent ppo --random-scenarios --n-envs 2 --steps 600 --tensorboard
    python train.py --agent ucb --out runs/ucb --resume            # continue a stopped run
    python train.py --agent linucb --env-config env_configs/conservative.yml --steps 3000

Writes into ``--out``: ``config.yml`` (the resolved configuration), ``progress.csv`` (one row per
finished episode: ``step, reward, flight_time, t_o``; ``flight_time`` empty when not reached),
``checkpoint/`` (every ``--checkpoint-every`` steps) and the final model (``model.json`` for bandits /
policy search, ``model.zip`` for PPO / SAC: JSON and tensors, nothing that loading would unpickle).

Nothing of a run is lost or half written: an ``--out`` that holds anything is refused unless
``--resume`` continues it or ``--overwrite`` moves it aside to ``<out>.old-N`` (never deleted); every
file is written atomically (temp file + rename); ``progress.csv`` rows are appended and fsynced one
by one; a checkpoint is one unit: the model file of its step and ``checkpoint/state.json``, written
last, which names that file with its SHA-256, the step, the number of ``progress.csv`` rows and their
SHA-256, and the env's random-number state. All configuration errors surface before anything is
written.

``--resume`` validates the run first (``config.yml``; ``state.json``; the model file's hash and its
step count against ``state.json``; the header, every row's fields and the contiguous steps of
``progress.csv`` and the checkpoint's rows against their hash; finite agent statistics): a damaged
run is a ``ValueError`` naming the file, the line and what is wrong, and nothing is changed. It then
drops the rows after the checkpoint (they are flown again), restores the agent and the env's
random-number state and continues (``--steps`` may raise the total): a run killed at any moment and
resumed writes the same ``progress.csv`` and final model as one never stopped. SB3 agents restart
their env episodes at every checkpoint (reseeded from ``(seed, step)``) so that a resumed run does
the same; episodic agents reseed their env from ``seed`` at the start only.

Hyperparameters: ``--config FILE`` or, by default, ``hyperparams/<agent>.yml`` when it exists; the
file maps registered env ids to hyperparameter dicts (as rl-zoo3), e.g.
``impc_gym/FlightTime-v0: {c: 1.0}``. Unknown env ids or keys, values of the wrong type or out of
range and YAML syntax errors raise ``ValueError`` naming the file, the env id and the key.

Env: ``--env-config FILE`` passes the YAML file's ``scenario_sampler`` (ranges of the random scenarios;
a dict implies random scenarios) and ``controller_settings`` (:class:`~impc_gym.controllers.MPCSettings`
fields of the IMPC) to the env, e.g. ``env_configs/conservative.yml``; they are stored in
``config.yml``, and ``evaluate.py --policy`` flies its baselines with the same ones.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

import impc_gym  # noqa: F401  (registers the envs)
from agents import AGENT_NAMES, SB3_NAMES, agent_class, make_agent, validate_hyperparams
from agents.base import check_int
from impc_gym.envs.base import check_env_config, load_env_config
from impc_gym.envs.flight_time import N_CONTEXT
from impc_gym.io import (
    RowAppender,
    atomic_write_text,
    check_writable_dir,
    move_aside,
    read_json,
    read_yaml,
    truncate_to,
)

HERE = Path(__file__).resolve().parent
DEFAULT_ENV = "impc_gym/FlightTime-v0"
DEFAULT_STEPS = 300
PROGRESS_COLUMNS = ("step", "reward", "flight_time", "t_o")
HEADER = ",".join(PROGRESS_COLUMNS)
CONFIG_KEYS = ("agent", "env", "steps", "seed", "n_envs", "random_scenarios", "checkpoint_every", "tensorboard", "out",
               "env_config", "env_kwargs", "hyperparams", "config_file")
STATE_KEYS = ("step", "model", "model_sha256", "rows", "rows_sha256", "env_rng")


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
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in an --out that holds a run, after moving that run aside to <out>.old-N")
    p.add_argument("--no-progress-bar", action="store_true", help="no tqdm bar")
    return p.parse_args(argv)


# ---------------------------------------------------------------------------------------------- configuration
def check_env_id(env_id: Any, source: str) -> str:
    """``env_id`` when gymnasium has it registered; ``ValueError`` naming ``source`` otherwise."""
    if not isinstance(env_id, str) or env_id not in gym.registry:
        ours = sorted(k for k in gym.registry if k.startswith("impc_gym/"))
        raise ValueError(f"{source}: env id {env_id!r} is not a registered env; the impc_gym ones: {ours}")
    return env_id


def load_hyperparams(path: str | os.PathLike | None, agent: str, env_id: str) -> dict:
    """The ``env_id`` section of the YAML file (``{}`` when the file or section is absent); validated:
    every section must name a registered env, and the ``env_id`` one builds the agent."""
    if path is None:
        default = HERE / "hyperparams" / f"{agent}.yml"
        if not default.exists():
            return {}
        path = default
    if not Path(path).is_file():
        raise ValueError(f"--config {path}: no such file")
    data = read_yaml(path, "hyperparameter file") or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: must map env ids to hyperparameter dicts, got {type(data).__name__}")
    for key in data:
        check_env_id(key, f"{path}: section {key!r}")
    section = data.get(env_id) or {}
    if not isinstance(section, dict):
        raise ValueError(f"{path}: section {env_id!r} must be a dict of hyperparameters")
    check_hyperparams(agent, section, f"{path}: section {env_id!r}")
    return dict(section)


def check_hyperparams(agent: str, hyperparams: dict, source: str) -> None:
    """Build the agent once from ``hyperparams`` (cheap: SB3 models are made later): unknown keys, wrong
    types and out-of-range values raise ``ValueError`` starting with ``source``."""
    try:
        validate_hyperparams(agent, hyperparams)
        make_agent(agent, **hyperparams)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None


def check_config(cfg: Any, source: str) -> dict:
    """A run configuration (as written to ``config.yml``) with every field checked; ``ValueError``
    starting with ``source`` and naming the field."""
    if not isinstance(cfg, dict):
        raise ValueError(f"{source}: must be a mapping of the run configuration, got {type(cfg).__name__}")
    missing = [k for k in CONFIG_KEYS if k not in cfg]
    unknown = sorted(set(cfg) - set(CONFIG_KEYS))
    if missing or unknown:
        raise ValueError(f"{source}: " + (f"missing field(s) {missing}" if missing else f"unknown field(s) {unknown}"))
    if cfg["agent"] not in AGENT_NAMES:
        raise ValueError(f"{source}: agent {cfg['agent']!r} is not one of {list(AGENT_NAMES)}")
    check_env_id(cfg["env"], f"{source}: env")
    try:
        for key, low in (("steps", 1), ("seed", 0), ("n_envs", 1), ("checkpoint_every", 1)):
            check_int(key, cfg[key], low)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    for key in ("random_scenarios", "tensorboard"):
        if not isinstance(cfg[key], bool):
            raise ValueError(f"{source}: {key} must be true or false, got {cfg[key]!r}")
    for key in ("out", "env_config", "config_file"):
        if cfg[key] is not None and not isinstance(cfg[key], str):
            raise ValueError(f"{source}: {key} must be a string or null, got {cfg[key]!r}")
    if cfg["agent"] not in SB3_NAMES and cfg["n_envs"] != 1:
        raise ValueError(f"{source}: agent {cfg['agent']!r} learns on one env: n_envs must be 1")
    check_env_config(cfg["env_kwargs"], f"{source}: env_kwargs")
    if not isinstance(cfg["hyperparams"], dict):
        raise ValueError(f"{source}: hyperparams must be a mapping")
    check_hyperparams(cfg["agent"], cfg["hyperparams"], f"{source}: hyperparams")
    return cfg


def resolve_config(args) -> dict:
    """The run configuration from the command line (or, with ``--resume``, the run's ``config.yml``), checked."""
    if args.resume:
        if args.out is None:
            raise ValueError("--resume needs --out (the run directory)")
        if args.overwrite:
            raise ValueError("--resume continues the run in --out, --overwrite moves it aside: choose one")
        path = Path(args.out) / "config.yml"
        if not path.is_file():
            raise ValueError(f"--resume: {path} does not exist (no run in {args.out})")
        cfg = check_config(read_yaml(path, "run configuration"), str(path))
        cfg["out"] = str(args.out)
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

    cfg = {"agent": args.agent, "env": check_env_id(args.env or DEFAULT_ENV, "--env"),
           "steps": given(args.steps, DEFAULT_STEPS), "seed": given(args.seed, 0), "n_envs": given(args.n_envs, 1),
           "random_scenarios": bool(args.random_scenarios), "checkpoint_every": given(args.checkpoint_every, 50),
           "tensorboard": bool(args.tensorboard)}
    cfg["out"] = args.out or f"runs/{args.agent}-{cfg['seed']}"
    cfg["env_config"] = None if args.env_config is None else str(args.env_config)
    cfg["env_kwargs"] = {} if args.env_config is None else load_env_config(args.env_config)
    cfg["hyperparams"] = load_hyperparams(args.config, args.agent, cfg["env"])
    cfg["config_file"] = None if args.config is None else str(args.config)
    if cfg["agent"] not in SB3_NAMES and cfg["n_envs"] != 1:
        raise ValueError(f"agent {cfg['agent']!r} learns on one env: use --n-envs 1")
    for option, key, low in (("--steps", "steps", 1), ("--seed", "seed", 0), ("--n-envs", "n_envs", 1),
                             ("--checkpoint-every", "checkpoint_every", 1)):
        if cfg[key] < low:
            raise ValueError(f"{option} must be an integer >= {low}, got {cfg[key]}")
    return cfg


# ---------------------------------------------------------------------------------------------- env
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


def env_seed(cfg: dict, step: int) -> int:
    """The env seed of a (re)start at ``step``."""
    return cfg["seed"] + 1_000_003 * step


def env_rng_state(env, cfg: dict) -> dict | None:
    """The episodic agents' env random-number state (what the next scenario is drawn from); ``None``
    for SB3, whose env restarts from :func:`env_seed` at every checkpoint."""
    if cfg["agent"] in SB3_NAMES:
        return None
    return env.unwrapped.np_random.bit_generator.state


def restore_env_rng(env, state: Any, source: str) -> None:
    try:
        bit_generator = getattr(np.random, state["bit_generator"])()
        bit_generator.state = state
    except (TypeError, KeyError, ValueError, AttributeError) as e:
        raise ValueError(f"{source}: env_rng is not a numpy bit generator state ({type(e).__name__}: {e})") from None
    env.unwrapped.np_random = np.random.Generator(bit_generator)


# ---------------------------------------------------------------------------------------------- progress.csv
def format_row(rec: dict) -> str:
    def num(v):
        return "" if v is None else f"{v:.6g}"

    return ",".join((str(rec["step"]), f"{rec['reward']:.6g}", num(rec["flight_time"]), num(rec["t_o"])))


def parse_progress(path: Path, episodic: bool) -> tuple[list[dict], list[int], bool]:
    """The rows of a ``progress.csv`` (``{"step": int, "reward": float, ...}``), the byte offset after
    each row, and whether the last line was cut short (no newline: a kill mid-row). ``ValueError``
    naming the file, the line and what is wrong for a bad header, a malformed row or steps that do
    not follow on (episodic agents: 1, 2, 3, ...; SB3: non-decreasing, the vector env's counter)."""
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start})") from None
    lines = text.split("\n")
    cut = lines[-1] != ""
    body = lines if cut else lines[:-1]
    if not body or body[0].rstrip("\r") != HEADER:
        raise ValueError(f"{path}: line 1 must be the header {HEADER!r}, got {body[0][:80] if body else ''!r}")
    rows, ends = [], []
    offset = len(body[0].encode()) + 1
    for number, line in enumerate(body[1:], start=2):
        last = number == len(body)
        fields = line.rstrip("\r").split(",")
        if last and cut:
            break  # kept out of the rows: resuming drops it (it lies after any checkpoint, checked by the caller)
        if len(fields) != len(PROGRESS_COLUMNS):
            raise ValueError(f"{path}: line {number} has {len(fields)} fields, expected {len(PROGRESS_COLUMNS)} "
                             f"({HEADER})")
        try:
            row = {"step": int(fields[0]), "reward": float(fields[1]),
                   "flight_time": None if fields[2] == "" else float(fields[2]),
                   "t_o": None if fields[3] == "" else float(fields[3])}
        except ValueError:
            raise ValueError(f"{path}: line {number}: not numbers: {line[:80]!r}") from None
        if not all(np.isfinite(v) for v in row.values() if v is not None):
            raise ValueError(f"{path}: line {number}: non-finite value in {line[:80]!r}")
        previous = rows[-1]["step"] if rows else 0
        expected_ok = row["step"] == previous + 1 if episodic else row["step"] >= max(previous, 1)
        if not expected_ok:
            raise ValueError(f"{path}: line {number}: step {row['step']} after step {previous} "
                             f"({'steps must be contiguous' if episodic else 'steps must not decrease'})")
        rows.append(row)
        offset += len(line.encode()) + 1
        ends.append(offset)
    return rows, ends, cut


class ProgressWriter:
    """Appends one fsynced row per finished episode to ``progress.csv``."""

    def __init__(self, path: Path):
        self.path = path
        self.rows = RowAppender(path)

    def __call__(self, rec: dict) -> None:
        self.rows.write(format_row(rec))

    def close(self) -> None:
        self.rows.close()


# ---------------------------------------------------------------------------------------------- checkpoints
def model_name(agent: str) -> str:
    return "model.zip" if agent in SB3_NAMES else "model.json"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def save_checkpoint(agent, out: Path, cfg: dict, env) -> None:
    """Write the checkpoint of ``agent.num_steps`` as one unit: its own model file first, then
    ``state.json`` naming it (atomic rename: the commit), then the older model files are removed."""
    ck = out / "checkpoint"
    ck.mkdir(exist_ok=True)
    step = agent.num_steps
    name = f"model-{step:09d}{Path(model_name(cfg['agent'])).suffix}"
    agent.save(ck / name)
    progress = (out / "progress.csv").read_bytes()
    rows = progress.count(b"\n") - 1
    state = {"step": step, "model": name, "model_sha256": sha256((ck / name).read_bytes()), "rows": rows,
             "rows_sha256": sha256(progress), "env_rng": env_rng_state(env, cfg)}
    atomic_write_text(ck / "state.json", json.dumps(state, allow_nan=False))
    for old in ck.iterdir():
        if old.name != name and old.name != "state.json":
            old.unlink()


def load_run(out: Path, cfg: dict):
    """Validate the run in ``out`` for ``--resume`` (module docstring) without changing anything;
    returns ``(agent, state, bytes of progress.csv to keep)``."""
    ck = out / "checkpoint"
    state_path = ck / "state.json"
    if not state_path.is_file():
        raise ValueError(f"{state_path}: missing (the run stopped before its first checkpoint?); start it again "
                         f"with --overwrite")
    state = read_json(state_path, "checkpoint state")
    if not isinstance(state, dict) or sorted(state) != sorted(STATE_KEYS):
        raise ValueError(f"{state_path}: must be an object with the fields {list(STATE_KEYS)}")
    try:
        step, rows = check_int("step", state["step"], 1), check_int("rows", state["rows"])
    except ValueError as e:
        raise ValueError(f"{state_path}: {e}") from None
    name = state["model"]
    if not isinstance(name, str) or Path(name).name != name or not name.startswith("model-"):
        raise ValueError(f"{state_path}: model must name a model-* file in {ck}, got {name!r}")
    model_path = ck / name
    if not model_path.is_file():
        raise ValueError(f"{model_path}: missing (named by {state_path})")
    if sha256(model_path.read_bytes()) != state["model_sha256"]:
        raise ValueError(f"{model_path}: its SHA-256 differs from the one in {state_path} (the file was changed)")
    try:
        agent = agent_class(cfg["agent"]).load(model_path)
    except ValueError as e:
        raise ValueError(f"{e} (the run's {out / 'config.yml'} trains {cfg['agent']!r})") from None
    if agent.num_steps != step:
        raise ValueError(f"{model_path}: the model has learned {agent.num_steps} steps, {state_path} says {step}")
    progress = out / "progress.csv"
    if not progress.is_file():
        raise ValueError(f"{progress}: missing")
    parsed, ends, cut = parse_progress(progress, cfg["agent"] not in SB3_NAMES)
    if len(parsed) < rows:
        line = len(parsed) + 2
        raise ValueError(f"{progress}: {len(parsed)} complete rows, the checkpoint at step {step} ({state_path}) "
                         f"needs {rows}: rows from line {line} on are missing" + (" (cut mid-row)" if cut else ""))
    keep = ends[rows - 1] if rows else len(HEADER) + 1
    if sha256(progress.read_bytes()[:keep]) != state["rows_sha256"]:
        raise ValueError(f"{progress}: lines 1-{rows + 1} differ from what the checkpoint recorded in {state_path} "
                         f"(edited after the checkpoint)")
    last = parsed[rows - 1]["step"] if rows else 0
    if last > step or (cfg["agent"] not in SB3_NAMES and last != step):
        raise ValueError(f"{progress}: line {rows + 1} is step {last}, the checkpoint is at step {step}")
    return agent, state, keep


def holds_run(out: Path) -> bool:
    """Whether ``--out`` holds anything (a file there is an error: it is no run directory)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, not a run directory")
    return out.is_dir() and any(out.iterdir())


# ---------------------------------------------------------------------------------------------- main
def main(argv=None) -> dict:
    args = parse_args(argv)
    cfg = resolve_config(args)
    out = Path(args.out if args.resume else cfg["out"])
    name = cfg["agent"]
    # Everything that can fail on the input is done before the first write.
    if args.resume:
        agent, state, keep = load_run(out, cfg)
    else:
        if holds_run(out) and not args.overwrite:
            raise ValueError(f"--out {out}: holds a run already; continue it with --resume, or pass --overwrite to "
                             f"move it aside (to {out}.old-N) and start afresh")
        hp = dict(cfg["hyperparams"])
        hp.setdefault("seed", cfg["seed"])
        if name in SB3_NAMES and cfg["tensorboard"]:
            hp.setdefault("tensorboard_log", str(out / "tb"))
        agent = make_agent(name, **hp)
    try:
        env = make_env(cfg)
    except TypeError as e:
        raise ValueError(f"env {cfg['env']!r}: {e}") from None
    if name in SB3_NAMES:
        from agents.sb3 import as_sb3_vec_env
        env = as_sb3_vec_env(env)
        agent.build(env)
    elif args.resume:
        restore_env_rng(env, state["env_rng"], str(out / "checkpoint" / "state.json"))
    else:
        env.reset(seed=env_seed(cfg, 0))

    if args.resume:
        truncate_to(out / "progress.csv", keep)
    else:
        if holds_run(out):
            print(f"train.py: moved the old run in {out} to {move_aside(out)}", file=sys.stderr)
        check_writable_dir(out)
        atomic_write_text(out / "progress.csv", HEADER + "\n")
    atomic_write_text(out / "config.yml", yaml.safe_dump(cfg, sort_keys=False))
    writer = ProgressWriter(out / "progress.csv")

    bar = None
    if not args.no_progress_bar:
        from tqdm import tqdm
        bar = tqdm(total=cfg["steps"], initial=min(agent.num_steps, cfg["steps"]), desc=f"{name} {cfg['env']}",
                   unit="step")
    last = [agent.num_steps]

    def on_episode(rec):
        writer(rec)
        if bar is not None:
            bar.update(max(0, min(rec["step"], cfg["steps"]) - last[0]))
            last[0] = max(last[0], min(rec["step"], cfg["steps"]))
            bar.set_postfix(reward=f"{rec['reward']:.2f}", t_o=f"{rec['t_o']:.2f}" if rec["t_o"] is not None else "-")

    t0 = time.time()
    try:
        while agent.num_steps < cfg["steps"]:
            if name in SB3_NAMES:  # the same restart as a resumed run makes (module docstring)
                env.seed(env_seed(cfg, agent.num_steps))
                agent.restart_episodes()
            chunk = min(cfg["checkpoint_every"] - agent.num_steps % cfg["checkpoint_every"], cfg["steps"] - agent.num_steps)
            agent.learn(env, chunk, callback=on_episode)
            save_checkpoint(agent, out, cfg, env)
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
