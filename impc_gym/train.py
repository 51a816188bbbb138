"""Train an agent to choose the IMPC time parameter ``t_o`` (``impc-train``, or ``python train.py`` in a checkout).

    impc-train --agent ucb                                    # paper scenario, 300 flights
    impc-train --agent linucb --random-scenarios --steps 600 --out runs/linucb
    impc-train --agent ppo --random-scenarios --n-envs 2 --steps 600 --tensorboard --eval-every 200
    impc-train --algo ppo -n 600 -tb runs/tb -f runs           # rl-zoo3's spellings
    impc-train --agent ucb --out runs/ucb --resume            # continue a stopped run
    impc-train --agent linucb --env-config conservative --steps 3000
    impc-train --agent linucb --random-scenarios --seeds 0 1 2 3 --backend ray --workers 2   # a seed study
    impc-train --agent linucb --random-scenarios --tune 20 --backend ray --workers 2         # a hyperparameter search

``--seeds`` and ``--tune`` run many ordinary runs, each in its own folder, on a process pool or on Ray
(:mod:`impc_gym.sweeps` describes their outputs); the rest of this docstring is about one run.

Writes into ``--out``: ``config.yml`` (the resolved configuration), ``progress.csv`` (one row per
finished episode: ``step, reward, flight_time, t_o``; ``flight_time`` empty when not reached),
``eval.csv`` (with ``--eval-every``: one row per evaluation on the held-out scenarios: ``step,
mean_reward, success_rate, mean_flight_time, mean_t_o``), ``checkpoint/`` (every ``--checkpoint-every``
steps) and the final model (``model.json`` for bandits / policy search, ``model.zip`` for PPO / SAC:
JSON and tensors, nothing that loading would unpickle). PPO and SAC learn on SB3 vector envs made by
``stable_baselines3.common.env_util.make_vec_env`` (``Monitor`` inside, ``SubprocVecEnv`` for
``--n-envs`` > 1), so ``--tensorboard`` shows SB3's ``rollout/ep_rew_mean`` next to ``train/*``, and the
evaluations as ``eval/mean_reward``, ``eval/success_rate``, ``eval/mean_flight_time``, ``eval/mean_t_o``.

Periodic evaluation (``--eval-every K``; ``--eval-episodes N``, default 20): at the first checkpoint
at or past each multiple of ``K`` steps (checkpoints, so that a resumed run repeats it), and at the end, the
greedy policy (``predict(deterministic=True)``) flies a fixed held-out scenario set in a separate env:
``N`` random scenarios of the run's sampler from the EVAL seed stream, or the paper's scenario when the
run trains on it. The learning curve on unseen scenarios, for every agent kind; evaluations touch no
training random-number state, so they do not change what is learned.

Nothing of a run is lost or half written: an ``--out`` that holds anything is refused unless
``--resume`` continues it or ``--overwrite`` moves it aside to ``<out>.old-N`` (never deleted); every
file is written atomically (temp file + rename); ``progress.csv`` rows are appended and fsynced one
by one; a checkpoint is one unit: the model file of its step and ``checkpoint/state.json``, written
last, which names that file with its SHA-256, the step, the number of ``progress.csv`` rows and their
SHA-256, and the env's random-number state. All configuration errors surface before anything is
written. The run folder is held by one command at a time (``.<name>.lock`` beside it,
:func:`impc_gym.utils.files.output_lock`): a second command on it is refused at once, naming the first's
pid. Every count is bounded (:data:`LIMITS`: at most 10^9 steps, 100,000 held-out scenarios, 64 envs,
seeds below 2^64), and every user error is one line with exit code 2.

``--resume`` validates the run first (``config.yml``; ``state.json``; the model file's hash and its
step count against ``state.json``; the header, every row's fields and the contiguous steps of
``progress.csv`` and the checkpoint's rows against their hash; finite agent statistics): a damaged
run is a ``ValueError`` naming the file, the line and what is wrong, and nothing is changed. It then
drops the rows after the checkpoint (they are flown again), restores the agent and the env's
random-number state and continues (``--steps`` may raise the total): a run killed at any moment and
resumed writes the same ``progress.csv`` and final model as one never stopped. SB3 agents restart
their env episodes at every checkpoint (reseeded from ``(seed, step)``) so that a resumed run does
the same; episodic agents reseed their env from ``seed`` at the start only. ``eval.csv`` keeps the rows
up to the checkpoint (the later ones are flown again).

Seeds (:mod:`impc_gym.seeding`): the agent's seed is drawn from ``SeedSequence(seed,
spawn_key=(AGENT,))`` (unless the hyperparameters set ``seed``), the env's seed of a (re)start at
``step`` from ``SeedSequence(seed, spawn_key=(TRAIN, step))`` (SB3 gives vector env ``i`` that seed
``+ i``), the held-out evaluation scenarios from ``spawn_key=(EVAL,)``; ``evaluate.py``'s scenario
streams have their own keys, so no evaluation scenario comes from a training stream.

Hyperparameters: ``--config FILE`` or, by default, the package's ``hyperparams/<agent>.yml`` when it
exists; the file maps registered env ids to hyperparameter dicts, in rl-zoo3's format (the same files
serve ``python -m rl_zoo3.train -conf``), e.g. ``impc_gym/FlightTime-v0: {c: 1.0}``. rl-zoo3's own keys
mean the same here: ``n_timesteps`` is the default of ``--steps``, ``policy`` the SB3 policy,
``normalize`` must be false (no ``VecNormalize``), ``env_kwargs`` may only ask for
``normalize_action: true`` (what PPO and SAC get anyway; other env arguments come from
``--env-config``). Unknown env ids or keys, values of the wrong type or out of range and YAML syntax
errors raise ``ValueError`` naming the file, the env id and the key.

Env: ``--env-config FILE`` passes the YAML file's ``scenario_sampler`` (ranges of the random scenarios;
a dict implies random scenarios) and ``controller_settings`` (:class:`~impc_gym.controllers.MPCSettings`
fields of the IMPC) to the env; a bare name such as ``conservative`` is one of the package's
``env_configs/``. They are stored in ``config.yml``, and ``evaluate.py --policy`` flies its baselines
with the same ones.
"""

from __future__ import annotations

import argparse
import csv
import functools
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
from impc_gym import seeding
from impc_gym.envs.base import check_env_config, load_env_config
from impc_gym.envs.flight_time import N_CONTEXT
from impc_gym.scenarios import MAX_SCENARIOS
from impc_gym.utils.files import (
    RowAppender,
    atomic_write_text,
    check_output,
    check_writable_dir,
    folder_argument,
    os_error_text,
    output_lock,
    prepare_output,
    read_json,
    read_yaml,
    truncate_to,
)
from impc_gym.utils.progress import progress_bar

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
DEFAULT_ENV = "impc_gym/FlightTime-v0"
DEFAULT_STEPS = 300
DEFAULT_LOG_FOLDER = "runs"
DEFAULT_EVAL_EPISODES = 20
PROGRESS_COLUMNS = ("step", "reward", "flight_time", "t_o")
HEADER = ",".join(PROGRESS_COLUMNS)
EVAL_COLUMNS = ("step", "mean_reward", "success_rate", "mean_flight_time", "mean_t_o")
EVAL_HEADER = ",".join(EVAL_COLUMNS)
CONFIG_KEYS = ("agent", "env", "steps", "seed", "n_envs", "random_scenarios", "checkpoint_every", "tensorboard", "out",
               "eval_every", "eval_episodes", "env_config", "env_kwargs", "hyperparams", "config_file")
STATE_KEYS = ("step", "model", "model_sha256", "rows", "rows_sha256", "env_rng")
# rl-zoo3's keys of a hyperparameter section that are not arguments of the agent
ZOO_KEYS = ("n_timesteps", "normalize", "env_kwargs")
MAX_STEPS = 10**9
"""Most steps of a run (and of its checkpoint and evaluation periods): years of flights."""
MAX_N_ENVS = 64
"""Most envs of a PPO / SAC run (``--n-envs``: one process each)."""
LIMITS = {"steps": (1, MAX_STEPS), "seed": (0, seeding.MAX_SEED), "n_envs": (1, MAX_N_ENVS), "checkpoint_every": (1, MAX_STEPS),
          "eval_every": (0, MAX_STEPS), "eval_episodes": (1, MAX_SCENARIOS)}
"""The range of every count of a run's configuration (``--steps`` ... ``--eval-episodes``, and the same
fields of ``config.yml``), checked before anything is written."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agent", "--algo", choices=AGENT_NAMES, help="agent name (required unless --resume)")
    p.add_argument("--env", default=None, help=f"env id (default {DEFAULT_ENV})")
    p.add_argument("--steps", "-n", "--n-timesteps", type=int, default=None,
                   help=f"total steps = flights on FlightTime-v0 (default: n_timesteps of the hyperparameters, else "
                        f"{DEFAULT_STEPS})")
    p.add_argument("--seed", type=int, default=None, help="seed of agent and env (default 0)")
    p.add_argument("--n-envs", type=int, default=None, help="parallel envs for ppo/sac (SubprocVecEnv; default 1)")
    p.add_argument("--random-scenarios", action="store_true", default=None, help="scenario_sampler=True (default: the paper's scenario)")
    p.add_argument("--env-config", default=None, metavar="FILE",
                   help="YAML env keyword arguments (scenario_sampler, controller_settings), or the name of one of the "
                        "package's env_configs/, e.g. conservative")
    p.add_argument("--config", "-conf", "--conf-file", default=None,
                   help="YAML hyperparameters keyed by env id (default: the package's hyperparams/<agent>.yml)")
    p.add_argument("--out", type=folder_argument, default=None, help="run directory (default <log folder>/<agent>-<seed>)")
    p.add_argument("-f", "--log-folder", type=folder_argument, default=None,
                   help=f"folder of the default run directory <log folder>/<agent>-<seed> (default {DEFAULT_LOG_FOLDER})")
    p.add_argument("--tensorboard", action="store_true", default=None, help="tensorboard logs in <out>/tb (ppo/sac)")
    p.add_argument("-tb", "--tensorboard-log", type=folder_argument, default=None, metavar="DIR", help="tensorboard logs in DIR (ppo/sac)")
    p.add_argument("--eval-every", "--eval-freq", type=int, default=None, metavar="K",
                   help="fly the held-out scenarios at the first checkpoint past every K steps (default 0: never)")
    p.add_argument("--eval-episodes", type=int, default=None, metavar="N",
                   help=f"held-out scenarios of each evaluation (default {DEFAULT_EVAL_EPISODES})")
    p.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints (default 50)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in an --out that holds a run, after moving that run aside to <out>.old-N")
    p.add_argument("--no-progress-bar", action="store_true", help="no tqdm bar")
    many = p.add_argument_group("many runs (impc_gym.sweeps): a seed study or a hyperparameter search")
    many.add_argument("--seeds", type=int, nargs="+", default=None, metavar="SEED",
                      help="one run per seed, in <out>/seed-<SEED> (default out <log folder>/<agent>-seeds), and a "
                           "summary of their final evaluations (seeds.json, seeds.md)")
    many.add_argument("--tune", type=int, default=None, metavar="TRIALS",
                      help="an Optuna search of the agent's hyperparameters (impc_gym/search_spaces.yml) over TRIALS "
                           "runs, scored on held-out scenarios; writes trials.csv and best.yml into --out "
                           "(default <log folder>/<agent>-tune); --resume continues the study")
    many.add_argument("--backend", choices=("process", "ray"), default="process",
                      help="where the runs of --seeds / --tune go: a process pool of --workers, or Ray")
    many.add_argument("--workers", type=int, default=1,
                      help="runs at a time (processes, or the CPUs of a local Ray)")
    many.add_argument("--address", default=None, metavar="ADDR",
                      help="with --backend ray: a running Ray cluster's address (default: a local Ray)")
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
    every section must name a registered env, rl-zoo3's keys (:data:`ZOO_KEYS`) are checked by
    :func:`check_zoo_keys`, and the other keys build the agent."""
    if path is None:
        default = HYPERPARAMS_DIR / f"{agent}.yml"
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
    source = f"{path}: section {env_id!r}"
    check_zoo_keys(agent, section, source)
    check_hyperparams(agent, agent_hyperparams(section), source)
    return dict(section)


def agent_hyperparams(section: dict) -> dict:
    """A hyperparameter section without rl-zoo3's own keys: the agent's arguments."""
    return {k: v for k, v in section.items() if k not in ZOO_KEYS}


def check_zoo_keys(agent: str, section: dict, source: str) -> None:
    """rl-zoo3's keys mean here what they mean there (module docstring); ``ValueError`` starting with
    ``source`` for a value that train.py cannot honour."""
    if "n_timesteps" in section:
        n = section["n_timesteps"]
        if isinstance(n, float) and n.is_integer():  # rl-zoo3's files write budgets such as 1e5
            n = int(n)
        try:
            section["n_timesteps"] = check_int("n_timesteps", n, 1)
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None
    if section.get("normalize", False) is not False:
        raise ValueError(f"{source}: normalize must be false: train.py does not wrap the env in VecNormalize "
                         f"(got {section['normalize']!r})")
    if "env_kwargs" in section:
        wanted = {"normalize_action": True} if agent in SB3_NAMES else {}
        if section["env_kwargs"] != wanted:
            raise ValueError(f"{source}: env_kwargs must be {wanted} for agent {agent!r} (train.py makes the env with "
                             f"it; set other env arguments with --env-config), got {section['env_kwargs']!r}")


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
        for key, (low, high) in LIMITS.items():
            check_int(key, cfg[key], low, high)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    if not isinstance(cfg["random_scenarios"], bool):
        raise ValueError(f"{source}: random_scenarios must be true or false, got {cfg['random_scenarios']!r}")
    if cfg["tensorboard"] is not None and cfg["agent"] not in SB3_NAMES:
        raise ValueError(f"{source}: tensorboard: only ppo and sac log to TensorBoard; agent {cfg['agent']!r} writes "
                         f"progress.csv and eval.csv")
    for key in ("out", "env_config", "config_file", "tensorboard"):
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
    """The run configuration from the command line (or, with ``--resume``, the ``config.yml`` of the run
    in ``--out``, which :func:`run` requires), checked."""
    if args.resume:
        check_output(args.out, [], args.resume, args.overwrite, "the run")
        path = Path(args.out) / "config.yml"
        if not path.is_file():
            raise ValueError(f"--resume: {path} does not exist (no run in {args.out})")
        cfg = check_config(read_yaml(path, "run configuration"), str(path))
        cfg["out"] = str(args.out)
        if args.agent is not None and args.agent != cfg["agent"]:
            raise ValueError(f"--resume: the run in {args.out} trains {cfg['agent']!r}, not {args.agent!r}")
        if args.steps is not None:
            if not cfg["steps"] <= args.steps <= MAX_STEPS:
                raise ValueError(f"--steps {args.steps}: --resume may raise the run's total of {cfg['steps']} steps "
                                 f"(up to {MAX_STEPS}), not lower it")
            cfg["steps"] = args.steps
        return cfg
    if args.agent is None:
        raise ValueError("--agent is required (or --resume with --out)")

    def given(value, default):
        return default if value is None else value  # an explicit 0 must reach the checks below

    if args.out is not None and args.log_folder is not None:
        raise ValueError("--out names the run directory, -f/--log-folder the folder of the default one: choose one")
    if args.tensorboard and args.tensorboard_log is not None:
        raise ValueError("--tensorboard logs into <out>/tb, -tb/--tensorboard-log into the directory given: choose one")
    env_id = check_env_id(args.env or DEFAULT_ENV, "--env")
    section = load_hyperparams(args.config, args.agent, env_id)
    cfg = {"agent": args.agent, "env": env_id, "steps": given(args.steps, section.get("n_timesteps", DEFAULT_STEPS)),
           "seed": given(args.seed, 0), "n_envs": given(args.n_envs, 1), "random_scenarios": bool(args.random_scenarios),
           "checkpoint_every": given(args.checkpoint_every, 50)}
    cfg["out"] = args.out or str(Path(args.log_folder or DEFAULT_LOG_FOLDER) / f"{args.agent}-{cfg['seed']}")
    cfg["tensorboard"] = str(Path(cfg["out"]) / "tb") if args.tensorboard else args.tensorboard_log
    cfg["eval_every"] = given(args.eval_every, 0)
    cfg["eval_episodes"] = given(args.eval_episodes, DEFAULT_EVAL_EPISODES)
    cfg["env_config"] = None if args.env_config is None else str(args.env_config)
    cfg["env_kwargs"] = {} if args.env_config is None else load_env_config(args.env_config)
    cfg["hyperparams"] = agent_hyperparams(section)
    cfg["config_file"] = None if args.config is None else str(args.config)
    if cfg["agent"] not in SB3_NAMES and cfg["n_envs"] != 1:
        raise ValueError(f"agent {cfg['agent']!r} learns on one env: use --n-envs 1")
    for key, (low, high) in LIMITS.items():
        if not low <= cfg[key] <= high:
            raise ValueError(f"--{key.replace('_', '-')} must be an integer in [{low}, {high}], got {cfg[key]}")
    # the same checks as a resumed run's config.yml gets
    return check_config(cfg, "the command line")


# ---------------------------------------------------------------------------------------------- env
def env_kwargs(cfg: dict) -> dict:
    """The keyword arguments of the run's ``gymnasium.make``: scenarios, env config, and for PPO / SAC
    ``normalize_action=True``."""
    kwargs = {"scenario_sampler": bool(cfg["random_scenarios"]), **cfg.get("env_kwargs", {})}
    if cfg["agent"] in SB3_NAMES:
        kwargs["normalize_action"] = True
    return kwargs


def make_env(cfg: dict):
    """The training env: a gymnasium env for the episodic agents; for PPO / SAC an SB3 ``VecEnv`` of
    ``n_envs`` envs, each behind ``Monitor`` (``SubprocVecEnv`` for more than one)."""
    if cfg["agent"] not in SB3_NAMES:
        if cfg["n_envs"] != 1:
            raise ValueError(f"agent {cfg['agent']!r} learns on one env: use --n-envs 1")
        return gym.make(cfg["env"], **env_kwargs(cfg))
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kwargs = env_kwargs(cfg)
    gym.make(cfg["env"], **kwargs).close()  # a bad argument is a ValueError here, not a dead subprocess
    return make_vec_env(functools.partial(make_one_env, cfg["env"]), n_envs=cfg["n_envs"], env_kwargs=kwargs,
                        vec_env_cls=SubprocVecEnv if cfg["n_envs"] > 1 else DummyVecEnv)


def make_one_env(env_id: str, **kwargs) -> gym.Env:
    """``gymnasium.make``, as a function of this package: a ``SubprocVecEnv`` worker that unpickles it
    imports the package, which registers the env ids (a worker started by forkserver or spawn has
    not imported it otherwise)."""
    return gym.make(env_id, **kwargs)


def env_seed(cfg: dict, step: int) -> int:
    """The env seed of a (re)start at ``step``: stream ``(TRAIN, step)`` of the run's seed."""
    return seeding.stream_seed(cfg["seed"], seeding.TRAIN, step)


def agent_seed(cfg: dict) -> int:
    """The agent's seed: stream ``(AGENT,)`` of the run's seed (32 bits: SB3 seeds ``numpy.random`` with it)."""
    return seeding.stream_seed(cfg["seed"], seeding.AGENT, bits=32)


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
    return parse_rows(path, PROGRESS_COLUMNS, "contiguous" if episodic else "non-decreasing")


def parse_rows(path: Path, columns: tuple[str, ...], steps: str) -> tuple[list[dict], list[int], bool]:
    """:func:`parse_progress` for any of train.py's CSV files: ``columns`` (``step`` first, an integer;
    the others numbers, empty for none) whose steps are ``contiguous``, ``non-decreasing`` or
    ``increasing``."""
    header = ",".join(columns)
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start})") from None
    lines = text.split("\n")
    cut = lines[-1] != ""
    body = lines if cut else lines[:-1]
    if not body or body[0].rstrip("\r") != header:
        raise ValueError(f"{path}: line 1 must be the header {header!r}, got {body[0][:80] if body else ''!r}")
    rows, ends = [], []
    offset = len(body[0].encode()) + 1
    for number, line in enumerate(body[1:], start=2):
        last = number == len(body)
        fields = line.rstrip("\r").split(",")
        if last and cut:
            break  # kept out of the rows: resuming drops it (it lies after any checkpoint, checked by the caller)
        if len(fields) != len(columns):
            raise ValueError(f"{path}: line {number} has {len(fields)} fields, expected {len(columns)} ({header})")
        try:
            row = {"step": int(fields[0]), columns[1]: float(fields[1]),
                   **{c: None if f == "" else float(f) for c, f in zip(columns[2:], fields[2:])}}
        except ValueError:
            raise ValueError(f"{path}: line {number}: not numbers: {line[:80]!r}") from None
        if not all(np.isfinite(v) for v in row.values() if v is not None):
            raise ValueError(f"{path}: line {number}: non-finite value in {line[:80]!r}")
        previous = rows[-1]["step"] if rows else 0
        expected_ok = {"contiguous": row["step"] == previous + 1, "non-decreasing": row["step"] >= max(previous, 1),
                       "increasing": row["step"] > previous}[steps]
        if not expected_ok:
            raise ValueError(f"{path}: line {number}: step {row['step']} after step {previous} (steps must be {steps})")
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


# ---------------------------------------------------------------------------------------------- evaluation
def eval_scenarios(cfg: dict) -> list[dict]:
    """The run's held-out scenarios: ``eval_episodes`` of its sampler from the EVAL stream of its seed,
    or the paper's scenario when it trains on that one."""
    from impc_gym.envs.base import resolve_sampler
    from impc_gym.experiments.scenario_sets import random_scenarios
    from impc_gym.scenarios import paper_scenario

    sampler = resolve_sampler(env_kwargs(cfg)["scenario_sampler"])
    if sampler is None:
        return [paper_scenario().to_dict()]
    return random_scenarios(cfg["eval_episodes"], cfg["seed"], seeding.EVAL, sampler)


def evaluate_agent(agent, env, scenarios: list[dict], step: int) -> dict:
    """Fly every scenario once with the greedy policy on ``env`` (a gymnasium env of the run's id and
    arguments, not the training one): the row of ``eval.csv`` at ``step``. Episodic agents hold their
    first ``t_o`` for the whole episode, as they do in training; PPO / SAC choose at every step."""
    hold = agent.name not in SB3_NAMES
    rewards, reached, t_os = [], [], []
    for scenario in scenarios:
        obs, _ = env.reset(options={"scenario": scenario})
        action = agent.predict(obs, deterministic=True)[0]
        ret = 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(action)
            ret += float(reward)
            t_os.append(float(info["t_o"]))
            if terminated or truncated:
                break
            if not hold:
                action = agent.predict(obs, deterministic=True)[0]
        rewards.append(ret)
        if info.get("flight_time") is not None:
            reached.append(float(info["flight_time"]))
    return {"step": step, "mean_reward": float(np.mean(rewards)), "success_rate": len(reached) / len(scenarios),
            "mean_flight_time": float(np.mean(reached)) if reached else None, "mean_t_o": float(np.mean(t_os))}


def format_eval_row(rec: dict) -> str:
    """An ``eval.csv`` line of :func:`evaluate_agent`'s record (empty fields for none)."""
    return ",".join([str(rec["step"])] + ["" if rec[c] is None else f"{rec[c]:.6g}" for c in EVAL_COLUMNS[1:]])


def log_evaluation(agent, rec: dict) -> None:
    """The evaluation as ``eval/*`` scalars in the SB3 model's logger (TensorBoard when it has one)."""
    logger = agent.model.logger
    for key in EVAL_COLUMNS[1:]:
        if rec[key] is not None:
            logger.record(f"eval/{key}", rec[key])
    logger.dump(rec["step"])


def eval_due(cfg: dict, before: int, after: int) -> bool:
    """Whether the checkpoint at ``after`` (the previous one at ``before``) evaluates: it reached a
    multiple of ``eval_every`` or the end."""
    k = cfg["eval_every"]
    return k > 0 and (after // k > before // k or after >= cfg["steps"])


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
    returns ``(agent, state, bytes of progress.csv to keep, bytes of eval.csv to keep or None)``."""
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
    eval_keep = None
    if cfg["eval_every"]:
        evals = out / "eval.csv"
        if not evals.is_file():
            raise ValueError(f"{evals}: missing (the run's {out / 'config.yml'} evaluates every {cfg['eval_every']} "
                             f"steps)")
        erows, eends, _ = parse_rows(evals, EVAL_COLUMNS, "increasing")
        done = sum(r["step"] <= step for r in erows)  # later rows are flown again
        eval_keep = eends[done - 1] if done else len(EVAL_HEADER) + 1
    return agent, state, keep, eval_keep


def held_files(out: Path) -> list[str]:
    """The names of what ``--out`` holds (empty when it is empty or absent; a file there is an error:
    it is no run directory)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, not a run directory")
    try:
        return sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    except OSError as e:
        raise ValueError(f"--out {out}: cannot list it ({os_error_text(e)})") from None


def holds_run(out: Path) -> bool:
    """Whether ``--out`` holds anything (see :func:`held_files`)."""
    return bool(held_files(out))


# ---------------------------------------------------------------------------------------------- main
def main(argv=None) -> dict:
    """One run (or, with ``--seeds`` / ``--tune``, many: :mod:`impc_gym.sweeps`) from the command line."""
    args = parse_args(argv)
    if args.seeds is not None or args.tune is not None:
        from impc_gym import sweeps

        return sweeps.main(args)
    if args.backend != "process" or args.address is not None or args.workers != 1:
        raise ValueError("--backend, --address, --workers: options of --seeds / --tune (a single run learns in "
                         "one process; PPO / SAC take --n-envs)")
    return run(args)


def run(args: argparse.Namespace) -> dict:
    """One run of the parsed command line ``args`` (see the module docstring); returns its summary.
    The run folder is held (:func:`impc_gym.utils.files.output_lock`) from before its state is first read to
    the end, so a second command on it is refused instead of mixing its files with this one's."""
    # the command line's own errors first: they need no folder (a resumed run's config is in its folder)
    cfg = None if args.resume else resolve_config(args)
    if cfg is None and args.out is None:
        raise ValueError("--resume needs --out (the run directory)")
    with output_lock(args.out if cfg is None else cfg["out"]):
        return _run(args, cfg or resolve_config(args))


def _run(args: argparse.Namespace, cfg: dict) -> dict:
    """:func:`run` in its locked folder, ``cfg`` the resolved configuration."""
    out = Path(cfg["out"])
    name = cfg["agent"]
    # Everything that can fail on the input is done before the first write.
    if args.resume:
        agent, state, keep, eval_keep = load_run(out, cfg)
        check_writable_dir(out)
        for path in (out / "progress.csv", out / "eval.csv", out / "config.yml"):
            if path.exists() and not os.access(path, os.W_OK):
                raise ValueError(f"--resume: {path}: not writable")
    else:
        held = held_files(out)
        check_output(out, held, False, args.overwrite, "a run")
        hp = dict(cfg["hyperparams"])
        hp.setdefault("seed", agent_seed(cfg))
        if cfg["tensorboard"] is not None:
            hp.setdefault("tensorboard_log", cfg["tensorboard"])
        agent = make_agent(name, **hp)
    try:
        env = make_env(cfg)
    except TypeError as e:
        raise ValueError(f"env {cfg['env']!r}: {e}") from None
    if name in SB3_NAMES:
        agent.build(env)
        agent.model.tensorboard_log = cfg["tensorboard"]  # a loaded model does not store it
    elif args.resume:
        restore_env_rng(env, state["env_rng"], str(out / "checkpoint" / "state.json"))
    else:
        env.reset(seed=env_seed(cfg, 0))

    if cfg["eval_every"]:
        eval_env = gym.make(cfg["env"], **env_kwargs(cfg))
        held_out = eval_scenarios(cfg)
    if args.resume:
        truncate_to(out / "progress.csv", keep)
        if eval_keep is not None:
            truncate_to(out / "eval.csv", eval_keep)
    else:
        out = prepare_output(out, held, args.overwrite, "a run")  # absolute: "--out ." may have just moved
        atomic_write_text(out / "progress.csv", HEADER + "\n")
        if cfg["eval_every"]:
            atomic_write_text(out / "eval.csv", EVAL_HEADER + "\n")
    atomic_write_text(out / "config.yml", yaml.safe_dump(cfg, sort_keys=False))
    writer = ProgressWriter(out / "progress.csv")
    eval_rows = RowAppender(out / "eval.csv") if cfg["eval_every"] else None

    bar = progress_bar(cfg["steps"], f"{name} {cfg['env']}", "step", enabled=not args.no_progress_bar)
    last = [min(agent.num_steps, cfg["steps"])]
    bar.update(last[0])

    def on_episode(rec):
        writer(rec)
        done = min(rec["step"], cfg["steps"])
        if done > last[0]:
            bar.update(done - last[0])
            last[0] = done
        bar.set_postfix_str(f"reward={rec['reward']:.2f}, t_o=" + (f"{rec['t_o']:.2f}" if rec["t_o"] is not None else "-"))

    t0 = time.time()
    try:
        while agent.num_steps < cfg["steps"]:
            if name in SB3_NAMES:  # the same restart as a resumed run makes (module docstring)
                env.seed(env_seed(cfg, agent.num_steps))
                agent.restart_episodes()
            before = agent.num_steps
            chunk = min(cfg["checkpoint_every"] - agent.num_steps % cfg["checkpoint_every"], cfg["steps"] - agent.num_steps)
            agent.learn(env, chunk, callback=on_episode)
            if eval_due(cfg, before, agent.num_steps):
                rec = evaluate_agent(agent, eval_env, held_out, agent.num_steps)
                eval_rows.write(format_eval_row(rec))
                if name in SB3_NAMES:
                    log_evaluation(agent, rec)
            save_checkpoint(agent, out, cfg, env)
    finally:
        bar.close()
        writer.close()
        env.close()
        if eval_rows is not None:
            eval_rows.close()
            eval_env.close()
    agent.save(out / model_name(name))
    wall = time.time() - t0
    with open(out / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    tail = [float(r["reward"]) for r in rows[-50:]]
    summary = {"agent": name, "steps": agent.num_steps, "wall_time_s": round(wall, 2), "rows": len(rows),
               "mean_reward_last_50": float(np.mean(tail)) if tail else None, "out": cfg["out"]}
    if name not in SB3_NAMES and not agent.contextual:
        summary["greedy_t_o"] = float(agent.action_map.to_seconds(agent.predict(np.zeros(N_CONTEXT))[0])[0]) \
            if agent.obs_dim in (None, N_CONTEXT) else None
    print(json.dumps(summary))
    return summary


def prog() -> str:
    """The command's name as typed (``impc-train``, ``train.py``)."""
    return Path(sys.argv[0]).name or "impc-train"


def cli(argv: list[str] | None = None) -> int:
    """The ``impc-train`` command: :func:`main`, with a ``ValueError`` reported as a usage error (exit 2)."""
    try:
        main(argv)
    except (ValueError, ImportError) as e:
        print(f"{prog()}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the disk: permissions, space, a file-size limit
        print(f"{prog()}: error: {os_error_text(e)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli())
