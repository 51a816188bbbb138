"""stable-baselines3's own model zips (``model.save()``, rl-zoo3's logs), read without unpickling.

An SB3 zip holds ``data`` (JSON: every value JSON cannot hold is a base64 cloudpickle under
``:serialized:``, beside the readable first-level attributes SB3 writes for humans), ``policy.pth``
(the policy's state dict) and optimizer states. SB3's own ``load`` unpickles ``data``, so a crafted
file runs code in whoever loads it. :func:`read_sb3_zip` never decodes a ``:serialized:`` value:

* the policy class is read from the readable name of ``policy_class`` and must be one of
  :data:`POLICY_CLASSES` (the ``MlpPolicy`` of PPO / A2C, SAC, TD3, DQN); the class itself comes from
  the installed stable-baselines3, never from the file;
* the observation and action spaces are rebuilt from their readable attributes (``Box``: dtype, shape,
  low, high; ``Discrete``: n, start); the caller compares them with its env's
  (:func:`agents.foreign.check_spaces`);
* ``policy_kwargs`` are taken as JSON or, when SB3 had to pickle them (a class among them), from
  their readable items: ``activation_fn`` by its name among :data:`ACTIVATIONS`,
  ``features_extractor_class`` only ``FlattenExtractor``; the optimizer's class and arguments are left
  out, as are the pickled schedules: acting never steps the optimizer, which is built with a constant
  learning rate of 0;
* ``policy.pth`` is read with ``torch.load(weights_only=True)`` and put in place with
  ``load_state_dict(strict=True)``; the other members are not read.

Every member is inflated at most up to its limit (:data:`MEMBER_LIMITS`), whatever its header says.
The policy then acts through SB3's own ``policy.predict``, as ``model.predict`` does after SB3's
``load``, so its actions are the same.
"""

from __future__ import annotations

import io
import math
import os
import re
import zipfile
from typing import Any

import gymnasium as gym
import numpy as np

from impc_gym.utils.files import parse_json, quoted

DATA_NAME = "data"
POLICY_NAME = "policy.pth"
MEMBER_LIMITS = {DATA_NAME: 16 << 20, POLICY_NAME: 512 << 20}
"""Largest inflated size, in bytes, of the members read: far above any MLP policy, far below a zip bomb."""
POLICY_CLASSES = {
    ("stable_baselines3.common.policies", "ActorCriticPolicy"): True,
    ("stable_baselines3.sac.policies", "SACPolicy"): False,
    ("stable_baselines3.td3.policies", "TD3Policy"): False,
    ("stable_baselines3.dqn.policies", "DQNPolicy"): False,
}
"""The policy classes read, by module and name: ``True`` for the on-policy ones (PPO, A2C), which SB3
builds with the algorithm's ``use_sde`` beside ``policy_kwargs``."""
ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Softplus", "Mish", "SELU", "Identity")
DROPPED_POLICY_KWARGS = ("optimizer_class", "optimizer_kwargs")


def is_sb3_zip(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a zip with SB3's ``data`` and ``policy.pth`` members."""
    if not zipfile.is_zipfile(path):
        return False
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False
    return {DATA_NAME, POLICY_NAME} <= names


def read_member(z: zipfile.ZipFile, name: str, limit: int, source: str) -> bytes:
    """Member ``name`` of ``z``, inflated at most to ``limit`` bytes; ``ValueError`` naming ``source``
    and the member when it is missing or larger."""
    try:
        with z.open(name) as f:
            data = f.read(limit + 1)
    except KeyError:
        raise ValueError(f"{source}: no {name!r} member") from None
    if len(data) > limit:
        raise ValueError(f"{source}: member {name!r} inflates to more than {limit} bytes; refused")
    return data


def _readable(entry: Any, key: str, source: str) -> Any:
    """The readable attribute ``key`` of a pickled entry of ``data`` (never its ``:serialized:`` part)."""
    if not isinstance(entry, dict) or key not in entry:
        raise ValueError(f"{source}: has no readable {key!r}")
    return entry[key]


def _array(text: Any, shape: tuple[int, ...], dtype: str, source: str) -> np.ndarray:
    """A NumPy array from SB3's ``str()`` of it (``[-1. 2.5 inf]``): numbers only."""
    if not isinstance(text, str) or "..." in text:
        raise ValueError(f"{source}: expected the printed array, got {text!r:.120}")
    try:
        values = np.array([float(v) for v in text.replace("[", " ").replace("]", " ").split()])
    except ValueError:
        raise ValueError(f"{source}: not an array of numbers: {text!r:.120}") from None
    if values.size != math.prod(shape):
        raise ValueError(f"{source}: {values.size} numbers for the shape {shape}")
    return values.reshape(shape).astype(dtype)


def space_from_data(entry: Any, source: str) -> gym.spaces.Space:
    """A ``Box`` or ``Discrete`` rebuilt from the readable attributes SB3 stores beside its pickle."""
    kind = entry.get(":type:") if isinstance(entry, dict) else None
    if kind == "<class 'gymnasium.spaces.box.Box'>":
        dtype = _readable(entry, "dtype", source)
        shape = _readable(entry, "_shape", source)
        if dtype not in ("float32", "float64") or not (isinstance(shape, list) and all(
                isinstance(n, int) and n >= 1 for n in shape)):
            raise ValueError(f"{source}: a Box needs dtype float32/float64 and a shape of positive ints, "
                             f"got {quoted(dtype)}, {quoted(shape)}")
        shape = tuple(shape)
        low = _array(_readable(entry, "low", source), shape, dtype, f"{source}.low")
        high = _array(_readable(entry, "high", source), shape, dtype, f"{source}.high")
        return gym.spaces.Box(low, high, shape, dtype=dtype)
    if kind == "<class 'gymnasium.spaces.discrete.Discrete'>":
        try:
            n, start = int(_readable(entry, "n", source)), int(_readable(entry, "start", source))
        except (TypeError, ValueError):
            raise ValueError(f"{source}: a Discrete needs integer n and start") from None
        if n < 1:
            raise ValueError(f"{source}: a Discrete needs n >= 1, got {n}")
        return gym.spaces.Discrete(n, start=start)
    raise ValueError(f"{source}: only Box and Discrete spaces are read, got {quoted(kind)}")


def policy_class_from_data(entry: Any, source: str) -> tuple[type, bool]:
    """``(class, on_policy)`` of the readable module and name of ``policy_class``, among
    :data:`POLICY_CLASSES`."""
    module = _readable(entry, "__module__", source)
    match = re.fullmatch(r"<function (\w+)\.__init__ at 0x[0-9a-f]+>", str(_readable(entry, "__init__", source)))
    key = (module, match.group(1) if match else None)
    if key not in POLICY_CLASSES:
        known = [f"{m}.{n}" for m, n in POLICY_CLASSES]
        raise ValueError(f"{source}: policy class {key[0]}.{key[1]} is not read here; known: {known}")
    import importlib

    return getattr(importlib.import_module(key[0]), key[1]), POLICY_CLASSES[key]


def policy_kwargs_from_data(entry: Any, source: str) -> dict:
    """SB3's ``policy_kwargs`` without unpickling (see the module docstring)."""
    if entry is None:
        return {}
    if not isinstance(entry, dict):
        raise ValueError(f"{source}: must be a mapping, got {entry!r:.120}")
    if ":serialized:" not in entry:
        return dict(entry)
    import torch

    out = {}
    for key, value in entry.items():
        if key.startswith(":") or key in DROPPED_POLICY_KWARGS:
            continue
        if key == "activation_fn":
            match = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(value))
            if not match or match.group(1) not in ACTIVATIONS:
                raise ValueError(f"{source}.activation_fn: {quoted(value)} is not one of torch.nn's {list(ACTIVATIONS)}")
            out[key] = getattr(torch.nn, match.group(1))
        elif key == "features_extractor_class":
            if value != "<class 'stable_baselines3.common.torch_layers.FlattenExtractor'>":
                raise ValueError(f"{source}.features_extractor_class: only FlattenExtractor is read, got {quoted(value)}")
        elif isinstance(value, str) and value.startswith("<"):
            raise ValueError(f"{source}.{key}: {quoted(value)} exists only pickled; refused")
        else:
            out[key] = value
    return out


def read_data(path: str | os.PathLike) -> dict:
    """The ``data`` member of the SB3 zip ``path`` parsed as JSON (nothing in it decoded further)."""
    source = os.fspath(path)
    try:
        with zipfile.ZipFile(source) as z:
            data = parse_json(read_member(z, DATA_NAME, MEMBER_LIMITS[DATA_NAME], source), f"{source}:{DATA_NAME}")
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, NotImplementedError) as e:
        raise ValueError(f"{source}: cannot read the zip ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{source}:{DATA_NAME}: must be a JSON object")
    return data


def data_spaces(data: dict, source: str) -> tuple[gym.spaces.Space, gym.spaces.Space]:
    """The observation and action spaces ``data`` (of the zip ``source``) says the policy was trained on."""
    return (space_from_data(data.get("observation_space"), f"{source}:{DATA_NAME}.observation_space"),
            space_from_data(data.get("action_space"), f"{source}:{DATA_NAME}.action_space"))


class SB3ZipPolicy:
    """The policy of an SB3 zip (:func:`read_sb3_zip`), acting as SB3's ``model.predict``.

    ``observation_space`` / ``action_space``: the spaces it was trained on; ``normalizer``: a
    callable applied to each observation first (rl-zoo3's ``VecNormalize`` statistics,
    :func:`agents.vecnormalize.read_vecnormalize`), or ``None``."""

    def __init__(self, policy, normalizer=None):
        self.policy, self.normalizer = policy, normalizer
        self.observation_space, self.action_space = policy.observation_space, policy.action_space

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """``(action, state)`` of SB3's ``predict`` for the (normalized) observation ``obs``."""
        if self.normalizer is not None:
            obs = self.normalizer(obs)
        return self.policy.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)


def read_sb3_zip(path: str | os.PathLike, normalizer=None) -> SB3ZipPolicy:
    """The policy of the SB3 zip ``path``, read without unpickling (module docstring); ``normalizer``
    as :class:`SB3ZipPolicy`'s. ``ValueError`` naming the file for anything it cannot read safely."""
    import pickle

    import torch

    source = os.fspath(path)
    data = read_data(source)
    try:
        with zipfile.ZipFile(source) as z:
            weights = read_member(z, POLICY_NAME, MEMBER_LIMITS[POLICY_NAME], source)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, NotImplementedError) as e:
        raise ValueError(f"{source}: cannot read the zip ({type(e).__name__}: {e})") from None
    where = f"{source}:{DATA_NAME}"
    policy_class, on_policy = policy_class_from_data(data.get("policy_class"), f"{where}.policy_class")
    observation_space, action_space = data_spaces(data, source)
    kwargs = policy_kwargs_from_data(data.get("policy_kwargs"), f"{where}.policy_kwargs")
    if on_policy:
        if not isinstance(data.get("use_sde", False), bool):
            raise ValueError(f"{where}.use_sde: must be true or false")
        kwargs["use_sde"] = data.get("use_sde", False)
    try:
        policy = policy_class(observation_space, action_space, lambda _: 0.0, **kwargs)
    except (TypeError, ValueError, AssertionError, KeyError) as e:
        raise ValueError(f"{where}: stable-baselines3 cannot build {policy_class.__name__} from it "
                         f"({type(e).__name__}: {e})") from None
    try:
        state = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise ValueError(f"{source}:{POLICY_NAME}: holds more than tensors (refused by "
                         f"torch.load(weights_only=True): {str(e).splitlines()[0]})") from None
    except Exception as e:  # torch raises many kinds on a damaged file
        raise ValueError(f"{source}:{POLICY_NAME}: not a torch state dict ({type(e).__name__}: {e})") from None
    try:
        policy.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError, AttributeError) as e:
        raise ValueError(f"{source}:{POLICY_NAME}: does not fit {policy_class.__name__} "
                         f"({str(e).splitlines()[0]})") from None
    policy.set_training_mode(False)
    return SB3ZipPolicy(policy, normalizer)


__all__ = ["SB3ZipPolicy", "data_spaces", "is_sb3_zip", "read_data", "read_member", "read_sb3_zip"]
