"""One training run: an agent learns to choose the IMPC time parameter ``t_o`` on an env of this
package, in a run folder (:mod:`impc_gym.experiments.common.run_dir`) described by a
:class:`~impc_gym.experiments.common.run_config.RunConfig`.

PPO and SAC learn on SB3 vector envs made by ``stable_baselines3.common.env_util.make_vec_env``
(``Monitor`` inside, ``SubprocVecEnv`` for more than one env), so TensorBoard shows SB3's own
``rollout/*`` and ``train/*`` beside this package's ``eval/*``.

Periodic evaluation: at the first checkpoint at or past each multiple of ``eval_every`` steps
(checkpoints, so that a resumed run repeats it), and at the end, the greedy policy flies a fixed
held-out scenario set in a separate env: ``eval_episodes`` random scenarios of the run's sampler from
the EVAL seed stream, or the paper's scenario when the run trains on it. This is the learning curve
on unseen scenarios for every agent kind; evaluations touch no training random-number state, so
they do not change what is learned.

Resuming: the run is validated first (:func:`impc_gym.experiments.common.run_dir.load_checkpoint`), then
the rows after the checkpoint are dropped (they are flown again), the agent and the env's
random-number state restored and the run continues, so a run killed at any moment and resumed
writes the same ``progress.csv`` and final model as one never stopped. SB3 agents restart their env
episodes at every checkpoint (reseeded from ``(seed, step)``) so that a resumed run does the same;
episodic agents reseed their env from ``seed`` at the start only. All configuration errors surface
before anything is written, and the run folder is held by one command at a time
(:func:`impc_gym.utils.files.output_lock`).

Seeds (:mod:`impc_gym.core.seeding`): the agent's seed is drawn from ``SeedSequence(seed,
spawn_key=(AGENT,))`` (unless the hyperparameters set ``seed``), the env's seed of a (re)start at
``step`` from ``SeedSequence(seed, spawn_key=(TRAIN, step))`` (SB3 gives vector env ``i`` that seed
``+ i``), the held-out evaluation scenarios from ``spawn_key=(EVAL,)``; the evaluation's scenario
streams have their own keys, so no evaluation scenario comes from a training stream.
"""

from __future__ import annotations

import csv
import functools
import json
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

from agents import SB3_NAMES, make_agent
from impc_gym.core import seeding
from impc_gym.core.scenarios import paper_scenario
from impc_gym.envs.config import resolve_sampler
from impc_gym.envs.flight_time import N_CONTEXT
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.common.run_config import CONFIG_FILE, RunConfig, resumed_config
from impc_gym.experiments.common.run_dir import (
    EVAL_COLUMNS,
    EVAL_FILE,
    EVAL_HEADER,
    PROGRESS_FILE,
    PROGRESS_HEADER,
    ProgressWriter,
    format_eval_row,
    held_files,
    load_checkpoint,
    model_name,
    save_checkpoint,
)
from impc_gym.experiments.common.scenario_sets import random_scenarios
from impc_gym.utils import files
from impc_gym.utils.files import RowAppender, atomic_write_text, truncate_to
from impc_gym.utils.progress import progress_bar


def train(cfg: RunConfig, run: RunOptions = RunOptions()) -> dict:
    """A new run of ``cfg`` (module docstring); returns its summary, also printed as one JSON line.

    Args:
        cfg: the run's checked configuration (:func:`impc_gym.experiments.common.run_config.new_config`).
        run: ``overwrite`` starts afresh in a ``cfg.out`` that holds a run, after moving that run aside;
            ``progress`` draws a bar; a run learns in one process (``ValueError`` for other workers, or
            ``resume``: continue a run with :func:`resume`).
    """
    run.single_process("a single training run (PPO / SAC take --n-envs; --seeds and --tune spread runs over workers)")
    if run.resume:
        raise ValueError("--resume continues the run in --out: training.resume, not training.train")
    with files.output_lock(cfg.out):
        return _run(cfg, False, run.overwrite, run.progress)


def resume(out: str | os.PathLike, agent: str | None = None, steps: int | None = None,
           run: RunOptions = RunOptions(resume=True)) -> dict:
    """Continue the run in the folder ``out`` from its checkpoint; returns its summary.

    The folder is held from before its state is first read to the end, so a second command on it is
    refused instead of mixing its files with this one's.

    Args:
        out: the run folder.
        agent: when given, the agent the run must train.
        steps: when given, the run's new total of steps (it may only rise).
        run: ``progress`` draws a bar; a run learns in one process, and a resumed one is not
            overwritten (``ValueError`` for other workers, or ``overwrite``).
    """
    run.single_process("a single training run (PPO / SAC take --n-envs; --seeds and --tune spread runs over workers)")
    if run.overwrite:
        raise ValueError("--resume continues the run in --out, --overwrite moves it aside: choose one")
    with files.output_lock(out):
        return _run(resumed_config(out, agent, steps), True, False, run.progress)


def _run(cfg: RunConfig, resume: bool, overwrite: bool, show_progress: bool) -> dict:
    """:func:`train` or :func:`resume` in the locked folder ``cfg.out``."""
    out = Path(cfg.out)
    # Everything that can fail on the input is done before the first write.
    if resume:
        agent, state, keep, eval_keep = load_checkpoint(cfg)
        files.check_writable_dir(out)
        for path in (out / PROGRESS_FILE, out / EVAL_FILE, out / CONFIG_FILE):
            if path.exists() and not os.access(path, os.W_OK):
                raise ValueError(f"--resume: {path}: not writable")
    else:
        state, held = None, held_files(out)
        files.check_output(out, held, False, overwrite, "a run")
        agent = new_agent(cfg)
    env = training_env(cfg, agent, state)
    evaluation = (gym.make(cfg.env, **cfg.gym_kwargs()), eval_scenarios(cfg)) if cfg.eval_every else None
    if resume:
        truncate_to(out / PROGRESS_FILE, keep)
        if eval_keep is not None:
            truncate_to(out / EVAL_FILE, eval_keep)
    else:
        out = files.prepare_output(out, held, overwrite, "a run")  # absolute: "--out ." may have just moved
        atomic_write_text(out / PROGRESS_FILE, PROGRESS_HEADER + "\n")
        if cfg.eval_every:
            atomic_write_text(out / EVAL_FILE, EVAL_HEADER + "\n")
    atomic_write_text(out / CONFIG_FILE, yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    wall = learn(agent, env, cfg, out, evaluation, show_progress)
    agent.save(out / model_name(cfg.agent))
    summary = run_summary(agent, cfg, out, wall)
    print(json.dumps(summary))
    return summary


def new_agent(cfg: RunConfig):
    """The untrained agent of ``cfg``: its hyperparameters, its seed from the AGENT stream unless they
    set one, and for PPO / SAC the run's TensorBoard folder."""
    hp = dict(cfg.hyperparams)
    hp.setdefault("seed", agent_seed(cfg.seed))
    if cfg.tensorboard is not None:
        hp.setdefault("tensorboard_log", cfg.tensorboard)
    return make_agent(cfg.agent, **hp)


def training_env(cfg: RunConfig, agent, state: dict | None):
    """The training env of ``cfg``, ready for ``agent``: built into an SB3 agent; for an episodic agent
    seeded from the TRAIN stream, or given the random-number state of the checkpoint ``state`` of a
    resumed run."""
    try:
        env = make_env(cfg)
    except TypeError as e:
        raise ValueError(f"env {cfg.env!r}: {e}") from None
    if cfg.agent in SB3_NAMES:
        agent.build(env)
        agent.model.tensorboard_log = cfg.tensorboard  # a loaded model does not store it
    elif state is not None:
        restore_env_rng(env, state["env_rng"], str(Path(cfg.out) / "checkpoint" / "state.json"))
    else:
        env.reset(seed=env_seed(cfg.seed, 0))
    return env


def learn(agent, env, cfg: RunConfig, out: Path, evaluation: tuple | None, show_progress: bool) -> float:
    """Train ``agent`` on ``env`` up to ``cfg.steps`` in checkpoint-sized chunks, appending to the run
    folder ``out``'s files and evaluating on ``evaluation`` (``(env, scenarios)``, or ``None``) when
    due; closes the envs and files. Returns the wall time in seconds."""
    writer = ProgressWriter(out / PROGRESS_FILE)
    eval_rows = RowAppender(out / EVAL_FILE) if evaluation is not None else None
    bar = progress_bar(cfg.steps, f"{cfg.agent} {cfg.env}", "step", enabled=show_progress)
    last = [min(agent.num_steps, cfg.steps)]
    bar.update(last[0])

    def on_episode(rec):
        writer(rec)
        done = min(rec["step"], cfg.steps)
        if done > last[0]:
            bar.update(done - last[0])
            last[0] = done
        bar.set_postfix_str(f"reward={rec['reward']:.2f}, t_o=" + (f"{rec['t_o']:.2f}" if rec["t_o"] is not None else "-"))

    t0 = time.time()
    try:
        while agent.num_steps < cfg.steps:
            if cfg.agent in SB3_NAMES:  # the same restart as a resumed run makes (module docstring)
                env.seed(env_seed(cfg.seed, agent.num_steps))
                agent.restart_episodes()
            before = agent.num_steps
            chunk = min(cfg.checkpoint_every - agent.num_steps % cfg.checkpoint_every, cfg.steps - agent.num_steps)
            agent.learn(env, chunk, callback=on_episode)
            if eval_due(cfg, before, agent.num_steps):
                rec = evaluate_agent(agent, evaluation[0], evaluation[1], agent.num_steps)
                eval_rows.write(format_eval_row(rec))
                if cfg.agent in SB3_NAMES:
                    log_evaluation(agent, rec)
            save_checkpoint(agent, out, env_rng_state(env, cfg))
    finally:
        bar.close()
        writer.close()
        env.close()
        if eval_rows is not None:
            eval_rows.close()
            evaluation[0].close()
    return time.time() - t0


def run_summary(agent, cfg: RunConfig, out: Path, wall: float) -> dict:
    """The finished run's summary: steps, rows, the mean reward of the last 50 episodes and, for a
    non-contextual episodic agent, its greedy ``t_o``."""
    with open(out / PROGRESS_FILE, newline="") as f:
        rows = list(csv.DictReader(f))
    tail = [float(r["reward"]) for r in rows[-50:]]
    summary = {"agent": cfg.agent, "steps": agent.num_steps, "wall_time_s": round(wall, 2), "rows": len(rows),
               "mean_reward_last_50": float(np.mean(tail)) if tail else None, "out": cfg.out}
    if cfg.agent not in SB3_NAMES and not agent.contextual:
        summary["greedy_t_o"] = float(agent.action_map.to_seconds(agent.predict(np.zeros(N_CONTEXT))[0])[0]) \
            if agent.obs_dim in (None, N_CONTEXT) else None
    return summary


# ---------------------------------------------------------------------------------------------- env
def make_env(cfg: RunConfig):
    """The training env: a gymnasium env for the episodic agents; for PPO / SAC an SB3 ``VecEnv`` of
    ``n_envs`` envs, each behind ``Monitor`` (``SubprocVecEnv`` for more than one)."""
    if cfg.agent not in SB3_NAMES:
        return gym.make(cfg.env, **cfg.gym_kwargs())
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kwargs = cfg.gym_kwargs()
    gym.make(cfg.env, **kwargs).close()  # a bad argument is a ValueError here, not a dead subprocess
    return make_vec_env(functools.partial(make_one_env, cfg.env), n_envs=cfg.n_envs, env_kwargs=kwargs,
                        vec_env_cls=SubprocVecEnv if cfg.n_envs > 1 else DummyVecEnv)


def make_one_env(env_id: str, **kwargs) -> gym.Env:
    """``gymnasium.make``, as a function of this package: a ``SubprocVecEnv`` worker that unpickles it
    imports the package, which registers the env ids (a worker started by forkserver or spawn has
    not imported it otherwise)."""
    return gym.make(env_id, **kwargs)


def env_seed(seed: int, step: int) -> int:
    """The env seed of a (re)start at ``step``: stream ``(TRAIN, step)`` of the run's ``seed``."""
    return seeding.stream_seed(seed, seeding.TRAIN, step)


def agent_seed(seed: int) -> int:
    """The agent's seed: stream ``(AGENT,)`` of the run's ``seed`` (32 bits: SB3 seeds ``numpy.random`` with it)."""
    return seeding.stream_seed(seed, seeding.AGENT, bits=32)


def env_rng_state(env, cfg: RunConfig) -> dict | None:
    """The episodic agents' env random-number state (what the next scenario is drawn from); ``None``
    for SB3, whose env restarts from :func:`env_seed` at every checkpoint."""
    if cfg.agent in SB3_NAMES:
        return None
    return env.unwrapped.np_random.bit_generator.state


def restore_env_rng(env, state: Any, source: str) -> None:
    """Give ``env`` the numpy bit generator ``state`` a checkpoint recorded; ``ValueError`` naming
    ``source`` when it is none."""
    try:
        bit_generator = getattr(np.random, state["bit_generator"])()
        bit_generator.state = state
    except (TypeError, KeyError, ValueError, AttributeError) as e:
        raise ValueError(f"{source}: env_rng is not a numpy bit generator state ({type(e).__name__}: {e})") from None
    env.unwrapped.np_random = np.random.Generator(bit_generator)


# ---------------------------------------------------------------------------------------------- evaluation
def eval_scenarios(cfg: RunConfig) -> list[dict]:
    """The run's held-out scenarios: ``eval_episodes`` of its sampler from the EVAL stream of its seed,
    or the paper's scenario when it trains on that one."""
    sampler = resolve_sampler(cfg.gym_kwargs()["scenario_sampler"])
    if sampler is None:
        return [paper_scenario().to_dict()]
    return random_scenarios(cfg.eval_episodes, cfg.seed, seeding.EVAL, sampler)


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


def log_evaluation(agent, rec: dict) -> None:
    """The evaluation as ``eval/*`` scalars in the SB3 model's logger (TensorBoard when it has one)."""
    logger = agent.model.logger
    for key in EVAL_COLUMNS[1:]:
        if rec[key] is not None:
            logger.record(f"eval/{key}", rec[key])
    logger.dump(rec["step"])


def eval_due(cfg: RunConfig, before: int, after: int) -> bool:
    """Whether the checkpoint at ``after`` (the previous one at ``before``) evaluates: it reached a
    multiple of ``eval_every`` or the end."""
    k = cfg.eval_every
    return k > 0 and (after // k > before // k or after >= cfg.steps)


