"""Policies trained outside this package, flown by ``evaluate.py policies --policy`` beside ``train.py``'s runs.

A ``--policy`` may name, besides a ``train.py`` run (:func:`agents.load_agent`):

* an **rl-zoo3 log folder** (``logs/ppo/impc_gym-FlightTime-v0_1``), or any zip in one
  (``best_model.zip``): the folder's ``<env>.zip`` by default; the env id from its ``<env>/args.yml``,
  the env kwargs from its ``<env>/config.yml`` (else ``args.yml``), as rl-zoo3 made the training env;
  ``<env>/vecnormalize.pkl``, when present, through the restricted reader of
  :mod:`agents.vecnormalize`;
* a **stable-baselines3 zip** (``model.save(...)``), read by :mod:`agents.sb3_zip`; no file says
  which env it learned on, so that is the env whose observation space is the zip's
  (:data:`ENV_IDS`), and the env config is ``--env-config``'s. A zip trained behind SB3's
  ``VecNormalize`` (its ``data`` holds the ``_last_original_obs`` SB3 keeps only then) acts on the
  statistics of ``model.zip?vecnormalize=FILE``, else of a ``vecnormalize.pkl`` beside it (both read
  by the restricted reader of :mod:`agents.vecnormalize`); without either it acts on raw
  observations, and a one-line warning says so;
* ``module:NAME`` or ``FILE.py:NAME``, optionally with ``?key=value&...``: a function mapping one
  observation to an action, or a class whose instance (made with the query's keys as string keyword
  arguments, ``FILE.py:Actor?path=actor.pt`` makes ``Actor(path="actor.pt")``) does. This is the
  user's own code, imported and run because the user named it: nothing here can vouch for it. The
  named object may say ``env_id`` (default ``impc_gym/FlightTime-v0``; a normalised-action id
  means ``normalize_action=True``), ``env_kwargs`` (only the action's: ``normalize_action``,
  ``t_o_range``), and ``observation_space`` / ``action_space`` to be checked; the env config is
  ``--env-config``'s. ``examples/cleanrl_ppo.py`` (its ``CleanRLActor``) and
  ``examples/cleanrl_policy.py`` bring CleanRL agents in this way.

Every file a query names that exists (a checkpoint, a ``vecnormalize.pkl``) is part of the policy's
content (:func:`model_files`): a resumed evaluation flies a changed one again.

:func:`foreign_model` finds the model of such a ``--policy``, :func:`foreign_config` says what it
needs (env id, env kwargs where its files state them, action map) after checking its spaces against
that env's, and :func:`load_policy` loads any model into an object with ``predict`` and
``action_map``, as :class:`agents.base.Agent`.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import inspect
import logging
import os
import re
import sys
import urllib.parse
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

import impc_gym  # noqa: F401  (registers the ids)
from agents import load_agent
from agents.base import ActionMap
from agents.sb3_zip import data_spaces, is_sb3_zip, read_data, read_sb3_zip
from agents.vecnormalize import read_vecnormalize
from impc_gym.core.schedule import T_O_RANGE
from impc_gym.envs.config import ENV_CONFIG_KEYS, NORMALIZED_IDS, check_env_config, plain_env_id
from impc_gym.utils.files import BoundedLoader, quoted, read_mapping

ENV_IDS = ("impc_gym/FlightTime-v0", "impc_gym/FlightTimeAdaptive-v0")
ACTION_KWARGS = ("normalize_action", "t_o_range")
ZOO_FILES = ("args.yml", "config.yml")
ZOO_WRAPPERS = ("env_wrapper", "vec_env_wrapper", "frame_stack")
"""rl-zoo3 hyperparameters that change what the policy sees: such a run is refused."""
VECNORMALIZE = "vecnormalize.pkl"
CALLABLE_SPEC = re.compile(r"(?P<module>[\w.\-/]+?):(?P<name>[A-Za-z_]\w*)")
ZIP_QUERY_KEYS = ("vecnormalize",)
"""The query keys of an SB3 zip's ``--policy`` (``model.zip?vecnormalize=FILE``)."""
LOG = logging.getLogger("impc_gym.policies")


def split_query(spec: str | os.PathLike) -> tuple[str, dict[str, str]]:
    """``(source, {key: value})`` of ``SOURCE?key=value&...`` (``(spec, {})`` without a query, or when
    ``spec`` is an existing path); ``ValueError`` naming ``spec`` for a malformed or repeated key."""
    text = str(spec)
    if "?" not in text or Path(text).exists():
        return text, {}
    source, _, query = text.partition("?")
    try:
        pairs = urllib.parse.parse_qsl(query, keep_blank_values=True, strict_parsing=True)
    except ValueError:
        raise ValueError(f"--policy {spec}: {query!r} is not key=value[&key=value...]") from None
    keys = [k for k, _ in pairs]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    bad = [k for k in keys if not k.isidentifier()]
    if repeated or bad:
        raise ValueError(f"--policy {spec}: query keys must be distinct Python names, got {keys}")
    return source, dict(pairs)


def is_callable_spec(spec: str | os.PathLike) -> bool:
    """Whether ``spec`` is ``module:NAME`` or ``FILE.py:NAME`` (with an optional ``?query``) rather than a path."""
    source, _ = split_query(spec)
    return not Path(source).exists() and CALLABLE_SPEC.fullmatch(source) is not None


def model_files(model: str | os.PathLike) -> list[Path]:
    """The files the actions of ``model`` (what :func:`foreign_model` gives, or a ``train.py`` model)
    depend on, as far as this package can tell: the model file, a ``FILE.py`` named, every file a query
    names, and the statistics an SB3 zip acts on."""
    source, query = split_query(model)
    files = [Path(source)] if Path(source).is_file() else []
    if is_callable_spec(model):
        module = CALLABLE_SPEC.fullmatch(source)["module"]
        files = [Path(module)] if module.endswith(".py") and Path(module).is_file() else []
    files += [Path(v) for v in query.values() if v and Path(v).is_file()]
    config = foreign_config(model)
    if config is not None and config.get("vecnormalize"):
        files.append(Path(config["vecnormalize"]))
    return list(dict.fromkeys(files))


def zoo_params_dir(folder: Path) -> Path | None:
    """The subfolder of an rl-zoo3 log folder that holds ``args.yml`` and ``config.yml`` (``None`` when
    ``folder`` is none)."""
    found = [d for d in sorted(folder.iterdir()) if d.is_dir() and all((d / f).is_file() for f in ZOO_FILES)] \
        if folder.is_dir() else []
    if len(found) > 1:
        raise ValueError(f"--policy {folder}: more than one rl-zoo3 run in it ({[d.name for d in found]})")
    return found[0] if found else None


def foreign_model(spec: str | os.PathLike) -> Path | str | None:
    """The model of a ``--policy`` that is no ``train.py`` run: an rl-zoo3 folder's ``<env>.zip``, an
    SB3 zip itself (a ``model.zip?vecnormalize=FILE`` spec as given), or a ``module:NAME`` spec as
    given; ``None`` for anything else."""
    if is_callable_spec(spec):
        return str(spec)
    source, query = split_query(spec)
    if query:
        unknown = sorted(set(query) - set(ZIP_QUERY_KEYS))
        if not (Path(source).is_file() and is_sb3_zip(source)):
            raise ValueError(f"--policy {spec}: a ?query follows an SB3 zip or module:NAME / FILE.py:NAME only")
        if unknown:
            raise ValueError(f"--policy {spec}: unknown query key(s) {unknown}; an SB3 zip takes {list(ZIP_QUERY_KEYS)}")
        return str(spec)
    path = Path(spec)
    params = zoo_params_dir(path) if path.is_dir() else None
    if params is not None:
        model = path / f"{params.name}.zip"
        if not model.is_file():
            raise ValueError(f"--policy {spec}: an rl-zoo3 folder without its final model {model.name}; name one "
                             f"of its zips instead ({sorted(p.name for p in path.glob('*.zip'))})")
        return model
    return path if path.is_file() and is_sb3_zip(path) else None


class ZooLoader(BoundedLoader):
    """The package's bounded safe loader with the one Python tag rl-zoo3 writes,
    ``!!python/object/apply:collections.OrderedDict``, read as a plain dict (every other Python tag is
    refused, as by ``yaml.safe_load``)."""


def _ordered_dict(loader: ZooLoader, node: yaml.Node) -> dict:
    args = loader.construct_sequence(node, deep=True)
    if len(args) != 1 or not isinstance(args[0], list) or not all(isinstance(p, list) and len(p) == 2 for p in args[0]):
        raise yaml.constructor.ConstructorError(None, None, "an OrderedDict of [key, value] pairs expected",
                                                node.start_mark)
    return dict(args[0])


ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def read_zoo_yaml(path: Path) -> dict:
    """rl-zoo3's ``args.yml`` / ``config.yml`` (:class:`ZooLoader`), bounded as every YAML file the
    package reads (:func:`impc_gym.utils.files.read_mapping`); ``ValueError`` naming the file."""
    return read_mapping(path, "rl-zoo3 file", "option names to values", ZooLoader)


@functools.cache
def _env_spaces(env_id: str, normalized: bool, low: float, high: float) -> tuple[gym.spaces.Space, gym.spaces.Space]:
    env = gym.make(env_id, normalize_action=normalized, t_o_range=(low, high))
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def same_space(a: gym.spaces.Space, b: gym.spaces.Space) -> bool:
    """Equal spaces: type, shape, dtype and (to float32 precision) bounds, or ``n`` and ``start``."""
    if type(a) is not type(b) or a.shape != b.shape:
        return False
    if isinstance(a, gym.spaces.Box):
        return a.dtype == b.dtype and all(np.allclose(x, y, rtol=1e-6, atol=0.0) for x, y in
                                          ((a.low, b.low), (a.high, b.high)))
    return a == b


def check_spaces(spaces: tuple, env_id: str, action_map: ActionMap, source: str) -> None:
    """``ValueError`` naming both when the policy's ``(observation, action)`` spaces (either may be
    ``None``: not said) differ from those of ``env_id`` with ``action_map``."""
    env = _env_spaces(env_id, action_map.normalized, action_map.low, action_map.high)
    for what, mine, theirs in zip(("observation", "action"), spaces, env):
        if mine is not None and not same_space(mine, theirs):
            raise ValueError(f"--policy {source}: its {what} space {mine} is not that of {env_id} "
                             f"(with {_action_kwargs(action_map)}): {theirs}")


def _action_kwargs(action_map: ActionMap) -> dict:
    """The env kwargs that give ``action_map``."""
    return {"normalize_action": action_map.normalized, "t_o_range": (action_map.low, action_map.high)}


def split_env_kwargs(kwargs: Any, source: str) -> tuple[ActionMap | None, dict]:
    """``(action map, env config)`` of a policy's env kwargs: ``normalize_action`` / ``t_o_range`` make
    the action map (``None`` when neither is given), the keys of an env config
    (:data:`impc_gym.envs.config.ENV_CONFIG_KEYS`) the rest; ``ValueError`` for any other key."""
    if not isinstance(kwargs, dict):
        raise ValueError(f"{source}: env_kwargs must be a mapping, got {quoted(kwargs)}")
    unknown = sorted(set(kwargs) - set(ACTION_KWARGS) - set(ENV_CONFIG_KEYS))
    if unknown:
        raise ValueError(f"{source}: env kwargs {unknown} are not evaluated here; allowed: "
                         f"{[*ACTION_KWARGS, *ENV_CONFIG_KEYS]}")
    action_map = None
    if any(k in kwargs for k in ACTION_KWARGS):
        try:
            low, high = kwargs.get("t_o_range", T_O_RANGE)
            action_map = ActionMap(low, high, kwargs.get("normalize_action", False))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: env kwargs {dict((k, kwargs[k]) for k in ACTION_KWARGS if k in kwargs)}: "
                             f"{e}") from None
    return action_map, check_env_config({k: v for k, v in kwargs.items() if k in ENV_CONFIG_KEYS}, source)


def space_action_map(space: gym.spaces.Space, source: str) -> ActionMap:
    """The action map an action space implies: ``Box(-1, 1)`` the normalized default range, another
    ``Box(1)`` seconds within its bounds."""
    if not isinstance(space, gym.spaces.Box) or space.shape != (1,):
        raise ValueError(f"--policy {source}: its action space {space} is not the envs' t_o, a Box of shape (1,)")
    low, high = float(space.low[0]), float(space.high[0])
    try:
        return ActionMap(*T_O_RANGE, True) if (low, high) == (-1.0, 1.0) else ActionMap(low, high, False)
    except ValueError as e:
        raise ValueError(f"--policy {source}: its action space {space} is not one of t_o ({e})") from None


def _zoo_config(params: Path, model: Path) -> dict:
    args, hyper = (read_zoo_yaml(params / f) for f in ZOO_FILES)
    source = str(params / "config.yml")
    wrapped = [k for k in ZOO_WRAPPERS if hyper.get(k)]
    if wrapped:
        raise ValueError(f"{source}: {wrapped} change the observations the policy saw; such runs are not "
                         f"evaluated here")
    if hyper.get("normalize") and not (params / VECNORMALIZE).is_file():
        raise ValueError(f"{source}: normalize is set but {params / VECNORMALIZE} is missing")
    env_id, normalized = plain_env_id(str(args.get("env", "")).removeprefix("impc_gym:"))
    if env_id not in ENV_IDS:
        raise ValueError(f"{params / 'args.yml'}: env {args.get('env')!r} is not one of "
                         f"{[*ENV_IDS, *NORMALIZED_IDS]}")
    kwargs = hyper["env_kwargs"] if "env_kwargs" in hyper else (args.get("env_kwargs") or {})
    kwargs = {**kwargs, "normalize_action": True} if normalized else kwargs
    if isinstance(kwargs, dict) and isinstance(kwargs.get("scenario_sampler"), bool):
        # the default sampler or the paper's scenario: where training drew from, not what the
        # evaluation flies (its --scenarios), as train.py's --random-scenarios
        kwargs = {k: v for k, v in kwargs.items() if k != "scenario_sampler"}
    action_map, env_config = split_env_kwargs(kwargs, f"{source}: env_kwargs")
    spaces = data_spaces(read_data(model), str(model))
    action_map = action_map or ActionMap()
    check_spaces(spaces, env_id, action_map, str(model))
    stats = params / VECNORMALIZE
    return {"env": env_id, "env_kwargs": env_config, "action_map": action_map.to_dict(),
            **({"vecnormalize": str(stats)} if stats.is_file() else {})}


def trained_normalized(data: dict) -> bool:
    """Whether an SB3 zip's ``data`` says its training ran behind ``VecNormalize``: SB3 keeps the
    unnormalised last observation (``_last_original_obs``) then only."""
    return data.get("_last_original_obs") is not None


def zip_statistics(model: Path, query: dict[str, str], normalized: bool, spec: str) -> str | None:
    """The ``vecnormalize.pkl`` an SB3 zip acts on (module docstring), or ``None``; the warnings of a
    zip trained behind ``VecNormalize`` without one, and of statistics beside a zip trained without."""
    if query.get("vecnormalize"):
        stats = Path(query["vecnormalize"])
        if not stats.is_file():
            raise ValueError(f"--policy {spec}: no file {stats}")
        return str(stats)
    beside = model.parent / VECNORMALIZE
    if normalized and beside.is_file():
        return str(beside)
    if normalized:
        warn_once(f"--policy {spec}: trained behind VecNormalize, but no {VECNORMALIZE} beside it nor "
                  f"?vecnormalize=FILE: it acts on raw observations")
    elif beside.is_file():
        warn_once(f"--policy {spec}: {beside} is not used: the zip says its training did not normalise observations")
    return None


@functools.cache
def warn_once(message: str) -> None:
    """Log ``message`` as a warning, once per process (a policy is looked up many times)."""
    LOG.warning(message)


@functools.cache
def _trained_normalized(model: str) -> bool:
    return trained_normalized(read_data(model))


def _zip_config(model: Path) -> dict:
    spaces = data_spaces(read_data(model), str(model))
    envs = {env_id: _env_spaces(env_id, True, *T_O_RANGE)[0] for env_id in ENV_IDS}
    found = [env_id for env_id, space in envs.items() if same_space(spaces[0], space)]
    if not found:
        theirs = "; ".join(f"{env_id}: {space}" for env_id, space in envs.items())
        raise ValueError(f"--policy {model}: its observation space {spaces[0]} is that of neither env ({theirs})")
    action_map = space_action_map(spaces[1], str(model))
    check_spaces(spaces, found[0], action_map, str(model))
    return {"env": found[0], "action_map": action_map.to_dict()}


@functools.cache
def resolve_callable(spec: str) -> Any:
    """The object ``NAME`` of ``module:NAME`` (imported) or ``FILE.py:NAME`` (loaded from the file,
    once per process): the user's code runs here."""
    match = CALLABLE_SPEC.fullmatch(split_query(spec)[0])
    module_name, name = match["module"], match["name"]
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise ValueError(f"--policy {spec}: no file {path}")
        module_spec = importlib.util.spec_from_file_location(f"policy_{path.stem}", path)
        module = importlib.util.module_from_spec(module_spec)
        # registered first, as an import would: dataclasses and pickling look their module up there
        sys.modules[module_spec.name] = module
        module_spec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            raise ValueError(f"--policy {spec}: cannot import {module_name} ({e})") from None
    if not hasattr(module, name):
        raise ValueError(f"--policy {spec}: {module_name} has no {name}")
    obj = getattr(module, name)
    if not callable(obj):
        raise ValueError(f"--policy {spec}: {name} is neither a function nor a class")
    return obj


def _callable_config(spec: str) -> dict:
    obj = resolve_callable(spec)
    env_id, normalized = plain_env_id(getattr(obj, "env_id", ENV_IDS[0]))
    if env_id not in ENV_IDS:
        raise ValueError(f"--policy {spec}: env_id {env_id!r} is not one of {[*ENV_IDS, *NORMALIZED_IDS]}")
    if split_query(spec)[1] and not inspect.isclass(obj):
        raise ValueError(f"--policy {spec}: a ?query gives keyword arguments to a class; "
                         f"{getattr(obj, '__name__', obj)!r} is none")
    kwargs = getattr(obj, "env_kwargs", {})
    kwargs = {**kwargs, "normalize_action": True} if normalized and isinstance(kwargs, dict) else kwargs
    action_map, env_config = split_env_kwargs(kwargs, f"--policy {spec}")
    if env_config:
        raise ValueError(f"--policy {spec}: env kwargs {sorted(env_config)} are the env config's: pass them "
                         f"with --env-config")
    action_map = action_map or ActionMap()
    check_spaces((getattr(obj, "observation_space", None), getattr(obj, "action_space", None)), env_id, action_map,
                 spec)
    return {"env": env_id, "action_map": action_map.to_dict()}


@functools.cache
def _foreign_config(model: str) -> dict | None:
    if is_callable_spec(model):
        return _callable_config(model)
    path = Path(split_query(model)[0])
    if not (path.is_file() and is_sb3_zip(path)):
        return None
    params = zoo_params_dir(path.parent)
    return _zoo_config(params, path) if params is not None else _zip_config(path)


def foreign_config(model: str | os.PathLike) -> dict | None:
    """What the model of a foreign ``--policy`` (:func:`foreign_model`) needs: ``{"env": env id,
    "action_map": ActionMap fields}``, where its files state them (rl-zoo3), ``"env_kwargs"``: the
    env config it was trained with, and for an SB3 zip that acts on ``VecNormalize`` statistics,
    ``"vecnormalize"``: their file. Its spaces are checked against that env's first. ``None`` for a
    ``train.py`` model."""
    found = _foreign_config(str(model))
    if found is None:
        return None
    config = dict(found)
    source, query = split_query(model)
    if not is_callable_spec(model) and zoo_params_dir(Path(source).parent) is None:
        # looked up on every call: statistics put beside a zip (or removed) count at once
        stats = zip_statistics(Path(source), query, _trained_normalized(source), str(model))
        config.update({"vecnormalize": stats} if stats else {})
    return config


class CallablePolicy:
    """A user's function (or instance) behind ``predict``: ``fn(obs) -> action`` for one observation."""

    def __init__(self, fn, action_map: ActionMap):
        self.fn, self.action_map = fn, action_map

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """``(fn(obs) as a float array, state)``; ``deterministic`` is the user's to honour."""
        return np.asarray(self.fn(obs), dtype=np.float64), state


def load_policy(model: str | os.PathLike):
    """The policy of ``model`` (what :func:`impc_gym.experiments.evaluation.policy_eval.find_model` gives): a user's callable,
    an SB3 zip (with its rl-zoo3 folder's ``vecnormalize.pkl``, when there is one) or a ``train.py``
    agent; each has ``predict`` and ``action_map``."""
    config = foreign_config(model)
    if config is None:
        return load_agent(model)
    action_map = ActionMap(**config["action_map"])
    if is_callable_spec(model):
        obj = resolve_callable(str(model))
        kwargs = split_query(model)[1]
        try:
            instance = obj(**kwargs) if inspect.isclass(obj) else obj
        except TypeError as e:
            raise ValueError(f"--policy {model}: {e}") from None
        return CallablePolicy(instance, action_map)
    stats = config.get("vecnormalize")
    observations = _env_spaces(config["env"], action_map.normalized, action_map.low, action_map.high)[0]
    policy = read_sb3_zip(split_query(model)[0], read_vecnormalize(stats, observations) if stats else None)
    policy.action_map = action_map
    return policy


__all__ = ["CallablePolicy", "check_spaces", "foreign_config", "foreign_model", "is_callable_spec", "load_policy",
           "model_files", "read_zoo_yaml", "resolve_callable", "split_query"]
