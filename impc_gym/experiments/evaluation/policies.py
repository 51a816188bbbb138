"""The learned policies an evaluation flies (``--policy``): where each one's model is, what it was
trained with, the name its rows carry, and the ``t_o`` a one-shot policy chooses per scenario.

A policy is a run directory of ``train.py`` (``model.json`` or ``model.zip``) or one trained
elsewhere (:mod:`agents.foreign`: an rl-zoo3 folder, an SB3 zip, a callable). Its observation is the
one ``FlightTime-v0`` returns from ``reset(options={"scenario": ...})`` and its action becomes
``t_o`` through the env's own ``t_o_from_action`` (clipping included), so it sees and acts exactly
as in training.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from agents.foreign import foreign_config, foreign_model, is_callable_spec, load_policy, model_files, split_query
from agents.sb3_zip import is_sb3_zip
from impc_gym.envs.config import ENV_SPECIFIC_KEYS
from impc_gym.envs.flight_time import FlightTimeEnv
from impc_gym.experiments.common.run_config import RunConfig
from impc_gym.utils.files import read_mapping

ADAPTIVE_ENV = "impc_gym/FlightTimeAdaptive-v0"


def resolve_env_config(run_dirs: list[str], env_kwargs: dict | None) -> dict:
    """The env keyword arguments to evaluate with: ``env_kwargs`` (``--env-config``) or, when ``None``,
    the ``env_kwargs`` the runs were trained with (their ``config.yml``). Runs trained with other
    env kwargs than the evaluation's raise ``ValueError``: their baselines would not be comparable.
    Keys that shape only one env's observation (:data:`~impc_gym.envs.config.ENV_SPECIFIC_KEYS`, such as
    the adaptive env's ``target_estimate``) are neither compared nor returned: they change no scenario
    and no controller, and each policy flies with its own (:func:`observes_target_estimate`)."""
    # a policy whose files do not state its env config (an SB3 zip, a callable, a model without config.yml)
    # takes the evaluation's
    configs = {str(run): run_config(run) for run in run_dirs}
    trained = {run: _shared_kwargs(cfg.get("env_kwargs") or {}) for run, cfg in configs.items() if "env_kwargs" in cfg}
    chosen = _shared_kwargs(env_kwargs) if env_kwargs is not None else next(iter(trained.values()), {})
    differ = [run for run, kw in trained.items() if kw != chosen]
    if differ:
        raise ValueError(f"--policy {', '.join(differ)}: trained with env kwargs {[trained[r] for r in differ]}, "
                         f"not the evaluation's {chosen}; evaluate runs of one env config together "
                         f"(or pass the same --env-config)")
    return dict(chosen)


def _shared_kwargs(env_kwargs: dict) -> dict:
    return {key: value for key, value in env_kwargs.items() if key not in ENV_SPECIFIC_KEYS}


def observes_target_estimate(run_dir: str | os.PathLike, env_kwargs: dict | None) -> bool:
    """Whether the adaptive policy of ``run_dir`` sees the target-estimate rows: as its run was trained
    (its ``config.yml``'s env kwargs), or, for a policy whose files do not say, as the evaluation's
    ``--env-config`` (``env_kwargs``) says.

    Args:
        run_dir: a ``--policy``.
        env_kwargs: the ``--env-config``'s env kwargs, or ``None``.
    """
    trained = run_config(run_dir).get("env_kwargs")
    source = trained if trained is not None else (env_kwargs or {})
    return bool(source.get("target_estimate", False))



def find_model(run_dir: str | os.PathLike) -> Path | str:
    """The model of a ``--policy``: a ``train.py`` run's ``model.json`` / ``model.zip`` (or the file
    named), an rl-zoo3 folder's zip, an SB3 zip, or a ``module:NAME`` spec as given
    (:func:`agents.foreign.foreign_model`)."""
    foreign = foreign_model(run_dir)
    if foreign is not None:
        return foreign
    run = Path(run_dir)
    if run.is_file():
        return run
    for name in ("model.json", "model.zip"):
        if (run / name).is_file():
            return run / name
    raise ValueError(f"--policy {run_dir}: no model.json or model.zip in it")



def run_config(run_dir: str | os.PathLike) -> dict:
    """The resolved configuration ``train.py`` wrote beside the run's model (``{}`` when there is none),
    or for a policy from elsewhere its env id, action map and, where its files state them, env kwargs
    (:func:`agents.foreign.foreign_config`); a run's ``config.yml`` is checked as ``train.py`` checks it
    (:meth:`impc_gym.experiments.common.run_config.RunConfig.from_dict`): one that ``train.py --resume`` would
    refuse is refused here too."""
    model = find_model(run_dir)
    foreign = foreign_config(model)
    if foreign is not None:
        return foreign
    cfg_path = model.parent / "config.yml"
    if not cfg_path.is_file():
        return {}
    return RunConfig.from_dict(read_mapping(cfg_path, "run configuration", "its fields to values"), str(cfg_path)).to_dict()


def content_hash(value: Any) -> str:
    """The SHA-256 of a file's bytes (``value`` a :class:`~pathlib.Path`) or of a JSON value: what a
    resumed evaluation compares, so that a retrained policy or a changed configuration is flown again."""
    data = value.read_bytes() if isinstance(value, Path) else json.dumps(value, sort_keys=True).encode()
    return hashlib.sha256(data).hexdigest()


def policy_content_hash(model: Path | str) -> str:
    """The SHA-256 of a policy's model (:func:`find_model`): of the model file itself for a
    ``train.py`` run or a plain SB3 zip (:func:`content_hash`), else of its spec and every file its
    actions depend on (:func:`agents.foreign.model_files`: a checkpoint named by a query, the
    ``FILE.py``, the ``VecNormalize`` statistics)."""
    files = model_files(model)
    if isinstance(model, Path) and files == [model]:
        return content_hash(model)
    return content_hash({"spec": str(model), "files": {str(f): content_hash(f) for f in files}})


def run_env_id(run_dir: str | os.PathLike) -> str:
    """The env id a run was trained on (``FlightTime-v0`` when its configuration does not say)."""
    return run_config(run_dir).get("env", "impc_gym/FlightTime-v0")


def policy_names(run_dirs: list[str]) -> list[str]:
    """One name per run: its directory's name (or the model file's directory; an SB3 zip's own name,
    a ``module:NAME`` spec's ``NAME``), primed when repeated."""
    names: list[str] = []
    for run in run_dirs:
        source = split_query(run)[0]
        if is_callable_spec(run):
            name = source.rsplit(":", 1)[1]
        elif Path(source).is_dir() or is_sb3_zip(source):
            name = Path(source).stem
        else:
            name = Path(run).parent.name
        while name in names:
            name += "'"
        names.append(name)
    return names


def policy_t_os(runs: dict[str, str], scenarios: list[dict]) -> dict[str, list[float]]:
    """``{policy name: [t_o per scenario]}`` for ``{policy name: run dir}`` of ``FlightTime-v0`` runs,
    with that env's observation and action handling."""
    out: dict[str, list[float]] = {}
    envs: dict[tuple, Any] = {}
    for name, run in runs.items():
        agent = load_policy(find_model(run))
        am = agent.action_map
        key = (am.low, am.high, am.normalized)
        if key not in envs:
            envs[key] = FlightTimeEnv(normalize_action=am.normalized, t_o_range=(am.low, am.high))
        env = envs[key]
        t_os = []
        for s in scenarios:
            obs, _ = env.reset(options={"scenario": s})
            action, _ = agent.predict(obs, deterministic=True)
            t_os.append(env.t_o_from_action(np.asarray(action, dtype=np.float64).reshape(-1))[0])
        out[name] = t_os
    for env in envs.values():
        env.close()
    return out

