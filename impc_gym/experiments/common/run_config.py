"""The configuration of one training run: what ``config.yml`` of a run folder holds, typed and checked.

A run is fully described by its :class:`RunConfig`: the command line resolves into one (defaults,
the hyperparameter file, the env config) before anything is written, a resumed run reads its
``config.yml`` back into one, and sweeps build one per run. All of them pass the same checks
(:meth:`RunConfig.from_dict`), so a configuration that ``--resume`` would refuse is refused at the
start too.

Hyperparameter files map registered env ids to hyperparameter dicts in rl-zoo3's format, so the
same files serve ``python -m rl_zoo3.train -conf``; rl-zoo3's own keys (:data:`ZOO_KEYS`) mean here
what they mean there, or are refused when this package cannot honour them.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

import impc_gym  # noqa: F401  (registers the envs)
from agents import AGENT_NAMES, SB3_NAMES, make_agent, validate_hyperparams
from agents.base import check_int
from impc_gym.core import seeding
from impc_gym.core.scenarios import MAX_SCENARIOS
from impc_gym.envs.config import ENV_SPECIFIC_KEYS, check_env_config, load_env_config
from impc_gym.utils.files import quoted, read_mapping

HYPERPARAMS_DIR = Path(__file__).resolve().parents[2] / "hyperparams"
DEFAULT_ENV = "impc_gym/FlightTime-v0"
DEFAULT_STEPS = 300
DEFAULT_LOG_FOLDER = "runs"
DEFAULT_EVAL_EPISODES = 20
DEFAULT_CHECKPOINT_EVERY = 50
CONFIG_FILE = "config.yml"
# rl-zoo3's keys of a hyperparameter section that are not arguments of the agent
ZOO_KEYS = ("n_timesteps", "normalize", "env_kwargs")
MAX_STEPS = 10**9
"""Most steps of a run (and of its checkpoint and evaluation periods): years of flights."""
MAX_N_ENVS = 64
"""Most envs of a PPO / SAC run (``--n-envs``: one process each)."""
LIMITS = {"steps": (1, MAX_STEPS), "seed": (0, seeding.MAX_SEED), "n_envs": (1, MAX_N_ENVS), "checkpoint_every": (1, MAX_STEPS),
          "eval_every": (0, MAX_STEPS), "eval_episodes": (1, MAX_SCENARIOS)}
"""The range of every count of a run's configuration, checked before anything is written."""


@dataclass(frozen=True)
class RunConfig:
    """One training run, as its ``config.yml`` stores it (the fields in the file's order)."""

    agent: str
    """The agent's name, one of :data:`agents.AGENT_NAMES`."""
    env: str
    """The registered env id the agent learns on."""
    steps: int
    """Total steps (= flights on ``FlightTime-v0``); a resumed run may raise it."""
    seed: int
    """Root of the run's seed streams (:mod:`impc_gym.core.seeding`): agent, training env, held-out scenarios."""
    n_envs: int
    """Parallel envs of PPO / SAC; the episodic agents learn on one."""
    random_scenarios: bool
    """Random scenarios of the env's sampler instead of the paper's scenario."""
    checkpoint_every: int
    """Steps between checkpoints: the unit a resumed run continues from."""
    out: str
    """The run folder."""
    tensorboard: str | None
    """TensorBoard log folder of PPO / SAC, or none."""
    eval_every: int
    """Steps between evaluations on the held-out scenarios (0: never)."""
    eval_episodes: int
    """Held-out scenarios of each evaluation."""
    env_config: str | None
    """The ``--env-config`` given (a file or a shipped name), recorded for the reader."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """The env config's keyword arguments (scenario sampler, controller settings)."""
    hyperparams: dict[str, Any] = field(default_factory=dict)
    """The agent's arguments (rl-zoo3's keys removed)."""
    config_file: str | None = None
    """The hyperparameter file given, or none (the package's default file)."""

    @classmethod
    def from_dict(cls, data: Any, source: str) -> RunConfig:
        """The checked configuration of ``data`` (a mapping as ``config.yml`` holds it); ``ValueError``
        starting with ``source`` (the file, or "the command line") and naming the field."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: must be a mapping of the run configuration, got {type(data).__name__}")
        keys = [f.name for f in dataclasses.fields(cls)]
        missing = [k for k in keys if k not in data]
        unknown = sorted(set(data) - set(keys))
        if missing or unknown:
            raise ValueError(f"{source}: " + (f"missing field(s) {missing}" if missing else f"unknown field(s) {unknown}"))
        _check_fields(data, source)
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        """The mapping ``config.yml`` stores."""
        return dataclasses.asdict(self)

    def gym_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of the run's ``gymnasium.make``: scenarios, env config, and for PPO / SAC
        ``normalize_action=True``."""
        kwargs = {"scenario_sampler": bool(self.random_scenarios), **self.env_kwargs}
        if self.agent in SB3_NAMES:
            kwargs["normalize_action"] = True
        return kwargs


def _check_fields(data: dict, source: str) -> None:
    """The field checks of :meth:`RunConfig.from_dict`."""
    if data["agent"] not in AGENT_NAMES:
        raise ValueError(f"{source}: agent {data['agent']!r} is not one of {list(AGENT_NAMES)}")
    check_env_id(data["env"], f"{source}: env")
    try:
        for key, (low, high) in LIMITS.items():
            check_int(key, data[key], low, high)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    if not isinstance(data["random_scenarios"], bool):
        raise ValueError(f"{source}: random_scenarios must be true or false, got {quoted(data['random_scenarios'])}")
    if data["tensorboard"] is not None and data["agent"] not in SB3_NAMES:
        raise ValueError(f"{source}: tensorboard: only ppo and sac log to TensorBoard; agent {data['agent']!r} writes "
                         f"progress.csv and eval.csv")
    for key in ("out", "env_config", "config_file", "tensorboard"):
        if data[key] is not None and not isinstance(data[key], str):
            raise ValueError(f"{source}: {key} must be a string or null, got {quoted(data[key])}")
    check_n_envs(data["agent"], data["n_envs"], f"{source}: ")
    check_env_config(data["env_kwargs"], f"{source}: env_kwargs")
    for key, env_id in ENV_SPECIFIC_KEYS.items():
        if key in data["env_kwargs"] and data["env"] != env_id:
            raise ValueError(f"{source}: env_kwargs: {key} is an argument of {env_id} only, not of {data['env']}")
    if not isinstance(data["hyperparams"], dict):
        raise ValueError(f"{source}: hyperparams must be a mapping")
    check_hyperparams(data["agent"], data["hyperparams"], f"{source}: hyperparams")


def check_n_envs(agent: str, n_envs: int, prefix: str = "") -> None:
    """``ValueError`` (starting with ``prefix``) unless ``agent`` learns on ``n_envs`` envs: the
    episodic agents learn on exactly one."""
    if agent not in SB3_NAMES and n_envs != 1:
        raise ValueError(f"{prefix}agent {agent!r} learns on one env: n_envs must be 1")


def check_env_id(env_id: Any, source: str) -> str:
    """``env_id`` when gymnasium has it registered; ``ValueError`` naming ``source`` otherwise."""
    if not isinstance(env_id, str) or env_id not in gym.registry:
        ours = sorted(k for k in gym.registry if k.startswith("impc_gym/"))
        raise ValueError(f"{source}: env id {env_id!r} is not a registered env; the impc_gym ones: {ours}")
    return env_id


def load_hyperparams(path: str | os.PathLike | None, agent: str, env_id: str) -> dict:
    """The ``env_id`` section of the YAML hyperparameter file ``path`` (by default the package's
    ``hyperparams/<agent>.yml``; ``{}`` when the file or section is absent); validated: every section
    must name a registered env, rl-zoo3's keys (:data:`ZOO_KEYS`) are checked by :func:`check_zoo_keys`,
    and the other keys build ``agent``."""
    if path is None:
        default = HYPERPARAMS_DIR / f"{agent}.yml"
        if not default.exists():
            return {}
        path = default
    if not Path(path).is_file():
        raise ValueError(f"--config {path}: no such file")
    data = read_mapping(path, "hyperparameter file", "env ids to hyperparameter dicts")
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
    """rl-zoo3's keys of ``agent``'s hyperparameter ``section`` mean here what they mean there;
    ``ValueError`` starting with ``source`` for a value that training cannot honour. ``n_timesteps``
    written as a whole float (``1e5``) becomes an int in ``section``."""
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
                         f"(got {quoted(section['normalize'])})")
    if "env_kwargs" in section:
        wanted = {"normalize_action": True} if agent in SB3_NAMES else {}
        kwargs = section["env_kwargs"]
        sampler = kwargs.get("scenario_sampler", False) if isinstance(kwargs, dict) else None
        if not isinstance(kwargs, dict) or not isinstance(sampler, bool) \
                or {k: v for k, v in kwargs.items() if k != "scenario_sampler"} != wanted:
            raise ValueError(f"{source}: env_kwargs must be {wanted}, optionally with scenario_sampler: true or false "
                             f"(rl-zoo3's spelling of --random-scenarios), for agent {agent!r} (train.py makes the env "
                             f"with it; set other env arguments with --env-config), got {quoted(kwargs)}")


def check_hyperparams(agent: str, hyperparams: dict, source: str) -> None:
    """Build ``agent`` once from ``hyperparams`` (cheap: SB3 models are made later): unknown keys, wrong
    types and out-of-range values raise ``ValueError`` starting with ``source``."""
    try:
        validate_hyperparams(agent, hyperparams)
        make_agent(agent, **hyperparams)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None


@dataclasses.dataclass(frozen=True)
class RunRequest:
    """What ``impc-train`` was asked for a new run: each field ``None`` when not given, then its default
    applies (:func:`new_config` checks them)."""

    agent: str | None = None
    """The agent's name (required)."""
    env: str | None = None
    """The env id (default :data:`DEFAULT_ENV`)."""
    steps: int | None = None
    """Total steps (default: ``n_timesteps`` of the hyperparameters, else :data:`DEFAULT_STEPS`)."""
    seed: int | None = None
    """Root seed (default 0)."""
    n_envs: int | None = None
    """Parallel envs of PPO / SAC (default 1)."""
    random_scenarios: bool | None = None
    """Random scenarios instead of the paper's (default: the hyperparameters'
    ``env_kwargs.scenario_sampler``, true in the shipped PPO and SAC files, else false)."""
    env_config: str | os.PathLike | None = None
    """A YAML env config, or the name of one the package ships."""
    config: str | os.PathLike | None = None
    """The hyperparameter file (default the package's ``hyperparams/<agent>.yml``)."""
    out: str | None = None
    """The run folder (default ``<log_folder>/<agent>-<seed>``); not with ``log_folder``."""
    log_folder: str | None = None
    """The folder of the default run folder (default :data:`DEFAULT_LOG_FOLDER`)."""
    tensorboard: bool | None = None
    """Log PPO / SAC to ``<out>/tb``; not with ``tensorboard_log``."""
    tensorboard_log: str | None = None
    """Log PPO / SAC to this folder."""
    eval_every: int | None = None
    """Steps between held-out evaluations (default 0: never)."""
    eval_episodes: int | None = None
    """Held-out scenarios (default :data:`DEFAULT_EVAL_EPISODES`)."""
    checkpoint_every: int | None = None
    """Steps between checkpoints (default :data:`DEFAULT_CHECKPOINT_EVERY`)."""


def new_config(request: RunRequest) -> RunConfig:
    """The configuration of the new run ``request`` asks for, checked as a resumed run's ``config.yml``
    is; ``ValueError`` naming the option otherwise.

    Args:
        request: the options of ``impc-train`` that configure a run.
    """
    if request.agent is None:
        raise ValueError("--agent is required (or --resume with --out)")

    def given(value, default):
        return default if value is None else value  # an explicit 0 must reach the checks below

    if request.out is not None and request.log_folder is not None:
        raise ValueError("--out names the run directory, -f/--log-folder the folder of the default one: choose one")
    if request.tensorboard and request.tensorboard_log is not None:
        raise ValueError("--tensorboard logs into <out>/tb, -tb/--tensorboard-log into the directory given: choose one")
    env_id = check_env_id(request.env or DEFAULT_ENV, "--env")
    section = load_hyperparams(request.config, request.agent, env_id)
    cfg = {"agent": request.agent, "env": env_id, "steps": given(request.steps, section.get("n_timesteps", DEFAULT_STEPS)),
           "seed": given(request.seed, 0), "n_envs": given(request.n_envs, 1),
           # the hyperparameters' env_kwargs.scenario_sampler (rl-zoo3's spelling) is --random-scenarios' default
           "random_scenarios": bool(request.random_scenarios) or (section.get("env_kwargs") or {}).get("scenario_sampler", False),
           "checkpoint_every": given(request.checkpoint_every, DEFAULT_CHECKPOINT_EVERY)}
    cfg["out"] = request.out or str(Path(request.log_folder or DEFAULT_LOG_FOLDER) / f"{request.agent}-{cfg['seed']}")
    cfg["tensorboard"] = str(Path(cfg["out"]) / "tb") if request.tensorboard else request.tensorboard_log
    cfg["eval_every"] = given(request.eval_every, 0)
    cfg["eval_episodes"] = given(request.eval_episodes, DEFAULT_EVAL_EPISODES)
    cfg["env_config"] = None if request.env_config is None else str(request.env_config)
    cfg["env_kwargs"] = {} if request.env_config is None else load_env_config(request.env_config)
    cfg["hyperparams"] = agent_hyperparams(section)
    cfg["config_file"] = None if request.config is None else str(request.config)
    check_n_envs(request.agent, cfg["n_envs"])
    for key, (low, high) in LIMITS.items():
        if not low <= cfg[key] <= high:
            raise ValueError(f"--{key.replace('_', '-')} must be an integer in [{low}, {high}], got {cfg[key]}")
    # the same checks as a resumed run's config.yml gets
    return RunConfig.from_dict(cfg, "the command line")


def resumed_config(out: str | os.PathLike, agent: str | None = None, steps: int | None = None) -> RunConfig:
    """The configuration of the run in the folder ``out``, read from its ``config.yml``, checked.

    Args:
        out: the run folder (recorded as the run's ``out``).
        agent: when given, the agent the caller expects the run to train (``ValueError`` otherwise).
        steps: when given, the run's new total of steps (it may only rise).
    """
    path = Path(out) / CONFIG_FILE
    if not path.is_file():
        raise ValueError(f"--resume: {path} does not exist (no run in {out})")
    cfg = RunConfig.from_dict(read_mapping(path, "run configuration", "its fields to values"), str(path))
    if agent is not None and agent != cfg.agent:
        raise ValueError(f"--resume: the run in {out} trains {cfg.agent!r}, not {agent!r}")
    if steps is not None:
        if not cfg.steps <= steps <= MAX_STEPS:
            raise ValueError(f"--steps {steps}: --resume may raise the run's total of {cfg.steps} steps "
                             f"(up to {MAX_STEPS}), not lower it")
        cfg = dataclasses.replace(cfg, steps=steps)
    return dataclasses.replace(cfg, out=str(out))
