"""The env configs: the keyword arguments an env config (YAML) or ``gymnasium.make`` may give the envs,
resolved and checked (a bad key or value is one ``ValueError`` naming it). Apart from the env classes
(:mod:`impc_gym.envs.base`), since the commands and the experiments use these and not the envs."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from impc_gym.controllers import MPCSettings, NMPCSettings, nmpc_settings_from, settings_from
from impc_gym.core.rewards import check_reward
from impc_gym.core.scenarios import ScenarioSampler
from impc_gym.utils.files import quoted, read_mapping

ACTIONS = ("t_o", "schedule")


def _known_fields(key: str, value: dict, cls: type, preset: bool = False) -> dict:
    """A copy of ``value``, the fields of the dataclass ``cls`` (and ``preset`` if ``preset``), or a
    ``ValueError`` naming ``key`` and the unknown fields."""
    known = {f.name for f in dataclasses.fields(cls)} | ({"preset"} if preset else set())
    unknown = sorted(set(value) - known)
    if unknown:
        raise ValueError(f"{key} has unknown field(s) {unknown}; {cls.__name__} fields: {sorted(known)}")
    return dict(value)


def resolve_sampler(value: Any) -> ScenarioSampler | None:
    """``None`` / ``False``: the paper's scenario every episode; ``True``: ``ScenarioSampler()``;
    a :class:`ScenarioSampler`; the name of a preset (``"default"``, ``"wide"``:
    :data:`~impc_gym.core.scenarios.SAMPLER_PRESETS`); or a dict of its fields, optionally with ``preset``
    that the fields change."""
    if value is None or value is False:
        return None
    if value is True:
        return ScenarioSampler()
    if isinstance(value, ScenarioSampler):
        return value
    if isinstance(value, str):
        return ScenarioSampler.preset(value)
    if isinstance(value, dict):
        fields = _known_fields("scenario_sampler", value, ScenarioSampler, preset=True)
        return ScenarioSampler.preset(fields.pop("preset", "default"), **fields)
    raise ValueError(f"scenario_sampler must be None, a bool, a preset name, a ScenarioSampler or a dict of its "
                     f"fields, got {type(value).__name__} {quoted(value)}")


CONTROLLER_FAMILIES = {"cascade": "impc", "nmpc": "nmpc-impc"}
"""The env's ``controller`` choices and the IMPC each flies: the paper's cascade (default) or the
full-state NMPC's IMPC (:class:`~impc_gym.controllers.NMPC`)."""


def resolve_controller(value: Any) -> str:
    """``None`` (``"cascade"``) or one of :data:`CONTROLLER_FAMILIES`."""
    if value is None:
        return "cascade"
    if not isinstance(value, str) or value not in CONTROLLER_FAMILIES:
        raise ValueError(f"controller must be one of {sorted(CONTROLLER_FAMILIES)}, got {quoted(value)}")
    return value


SETTINGS_FAMILIES = {
    "cascade": (MPCSettings, settings_from, "damped", TypeError, "controller_settings"),
    "nmpc": (NMPCSettings, nmpc_settings_from, "default", ValueError, "controller_settings of the nmpc controller"),
}
"""Per controller family: its settings class, the function that builds one from a preset, the default
preset, the error its construction raises that names no field itself (re-raised naming
``controller_settings``; the cascade's range checks name their field already), and how an error of the
wrong type names the argument."""


def resolve_settings(value: Any, controller: str = "cascade") -> MPCSettings | NMPCSettings | None:
    """``None`` (the defaults), an :class:`~impc_gym.controllers.MPCSettings`, or a dict of its fields,
    optionally with ``preset`` (``"damped"``, the default, or ``"paper_literal"``) that the fields change.
    With ``controller="nmpc"``: an :class:`~impc_gym.controllers.NMPCSettings` or a dict of its fields,
    optionally with ``preset`` (:data:`~impc_gym.controllers.NMPC_PRESETS`, ``"default"`` the default)."""
    family, from_preset, default_preset, unnamed_error, name = SETTINGS_FAMILIES[controller]
    if value is None or isinstance(value, family):
        return value
    if isinstance(value, dict):
        fields = _known_fields("controller_settings", value, family, preset=True)
        try:
            return from_preset(fields.pop("preset", default_preset), **fields)
        except unnamed_error as e:
            raise ValueError(f"controller_settings: {e}") from None
    raise ValueError(f"{name} must be None, an {family.__name__} or a dict of its fields, "
                     f"got {type(value).__name__} {quoted(value)}")


ENV_CONFIG_KEYS = ("scenario_sampler", "controller", "controller_settings", "reward", "action", "target_estimate")
ENV_SPECIFIC_KEYS = {"target_estimate": "impc_gym/FlightTimeAdaptive-v0"}
"""The env config keys that only one env takes, and that env's id."""
ENV_CONFIGS = Path(__file__).resolve().parent.parent / "env_configs"
"""The env configs shipped with the package (``--env-config NAME``)."""


def load_env_config(path: str | os.PathLike) -> dict:
    """The env keyword arguments of a YAML env config (``scenario_sampler``: a dict of
    :class:`~impc_gym.core.scenarios.ScenarioSampler` fields, a preset name or a bool;
    ``controller_settings``: a dict of :class:`~impc_gym.controllers.MPCSettings` fields; ``reward``:
    one of :data:`impc_gym.core.rewards.REWARDS`; ``action``: ``"t_o"`` or ``"schedule"``; ``target_estimate``:
    true or false, ``FlightTimeAdaptive-v0`` only), validated: a bad key or value raises
    ``ValueError`` naming it. ``train.py`` and ``evaluate.py`` read it with ``--env-config``. A bare
    name that is no file (``conservative``) is one of the package's ``env_configs/`` (:data:`ENV_CONFIGS`)."""
    path = Path(path)
    packaged = ENV_CONFIGS / f"{path}.yml"
    if not path.is_file() and path.name == str(path) and packaged.is_file():
        path = packaged
    if not path.is_file():
        names = sorted(p.stem for p in ENV_CONFIGS.glob("*.yml"))
        raise ValueError(f"env config {path}: no such file (nor one of the package's env configs {names})")
    return check_env_config(read_mapping(path, "env config", f"keys among {list(ENV_CONFIG_KEYS)} to values"),
                            f"env config {path}")


def check_env_config(data: Any, source: str) -> dict:
    """``data`` when it is a valid env config (see :func:`load_env_config`); ``ValueError`` starting
    with ``source`` (the file, or where in a file) and naming the key otherwise."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: must be a mapping with keys among {list(ENV_CONFIG_KEYS)}")
    unknown = sorted(set(data) - set(ENV_CONFIG_KEYS))
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {unknown}; allowed: {list(ENV_CONFIG_KEYS)}")
    try:
        resolve_sampler(data.get("scenario_sampler"))
        resolve_settings(data.get("controller_settings"), resolve_controller(data.get("controller")))
        if "reward" in data:
            check_reward(data["reward"])
        if "action" in data:
            check_action(data["action"])
        check_target_estimate(data.get("target_estimate", False))
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    return data


def check_action(action: object) -> str:
    """``action`` when it is one of :data:`ACTIONS`; ``ValueError`` otherwise."""
    if not isinstance(action, str) or action not in ACTIONS:
        raise ValueError(f"action must be one of {list(ACTIONS)}, got {quoted(action)}")
    return action


def check_flag(name: str, value: object) -> bool:
    """``value`` of the env argument ``name`` as a ``bool`` when it is one (Python's or NumPy's, as a
    vectorised env passes it); ``ValueError`` otherwise, so that a string such as ``"no"`` or ``"yes"``
    is not taken as true."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be true or false, got {type(value).__name__} {quoted(value)}")
    return bool(value)


def check_target_estimate(value: object) -> bool:
    """``target_estimate`` as a ``bool`` (:func:`check_flag`)."""
    return check_flag("target_estimate", value)


NORMALIZED_IDS = {"impc_gym/FlightTimeNormalized-v0": "impc_gym/FlightTime-v0",
                  "impc_gym/FlightTimeAdaptiveNormalized-v0": "impc_gym/FlightTimeAdaptive-v0"}
"""The normalised-action ids and the plain id each one is with ``normalize_action=True`` fixed: the
ids a client that passes no env kwargs (CleanRL, rl-zoo3's ``record_video``) uses as they are."""


def normalized_kwargs(env_id: str, kwargs: dict) -> dict:
    """``kwargs`` of the normalised-action id ``env_id`` (:data:`NORMALIZED_IDS`) with
    ``normalize_action=True``; ``ValueError`` in one line naming the plain id for
    ``normalize_action=False``, which that id is."""
    if kwargs.get("normalize_action", True) is not True:
        raise ValueError(f"{env_id}: the action is normalised to [-1, 1] by the id; for t_o in seconds make "
                         f"{NORMALIZED_IDS[env_id]} (normalize_action={kwargs['normalize_action']!r} is not taken)")
    return {**kwargs, "normalize_action": True}


def plain_env_id(env_id: str) -> tuple[str, bool]:
    """``(plain id, normalised)`` of a registered id: a normalised-action id's plain twin and ``True``,
    any other id itself and ``False``."""
    return (NORMALIZED_IDS[env_id], True) if env_id in NORMALIZED_IDS else (env_id, False)


