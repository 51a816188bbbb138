"""rl-zoo3's ``vecnormalize.pkl`` (SB3's pickled ``VecNormalize``), read through a restricted unpickler.

The file is a pickle, and a pickle names the functions it calls. :class:`_Reader` admits only:

* NumPy's array, dtype and scalar constructors (:data:`NUMPY_CALLS`), which build data and nothing else;
* the classes such a file holds (:data:`RECORD_CLASSES`: ``VecNormalize``, its ``RunningMeanStd``,
  the gymnasium spaces and NumPy random generators among its attributes), each replaced by
  :class:`_Record`, which keeps the attributes it is given and has no behaviour: the real classes are
  never called.

Any other name is refused with a ``ValueError`` naming the file and the name, before it is looked up,
so a crafted file cannot reach ``os.system`` or any other function. Of what is read only the
observation statistics are used (:class:`ObsNormalizer`), each checked for type, shape and finiteness.
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

MAX_BYTES = 64 << 20
"""Largest ``vecnormalize.pkl`` read (its statistics are a few arrays of the observation's size)."""
NUMPY_CALLS = {
    ("numpy", "dtype"): np.dtype,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy._core.multiarray", "_reconstruct"): np._core.multiarray._reconstruct,
    ("numpy.core.multiarray", "_reconstruct"): np._core.multiarray._reconstruct,
    ("numpy._core.multiarray", "scalar"): np._core.multiarray.scalar,
    ("numpy.core.multiarray", "scalar"): np._core.multiarray.scalar,
    ("numpy._core.numeric", "_frombuffer"): np._core.numeric._frombuffer,
    ("numpy.core.numeric", "_frombuffer"): np._core.numeric._frombuffer,
}
RECORD_CLASSES = {
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
    ("gymnasium.spaces.box", "Box"),
    ("gymnasium.spaces.discrete", "Discrete"),
    ("numpy.random._pickle", "__generator_ctor"),
    ("numpy.random._pickle", "__bit_generator_ctor"),
    ("numpy.random._pcg64", "PCG64"),
    ("numpy.random.bit_generator", "SeedSequence"),
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
}


class _Record:
    """What an admitted class of the file becomes: the arguments and the state it is given, nothing more."""

    def __init__(self, *args: Any, **kwargs: Any):
        self.args, self.state = args, None

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _Reader(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in NUMPY_CALLS:
            return NUMPY_CALLS[(module, name)]
        if (module, name) in RECORD_CLASSES:
            return _Record
        raise pickle.UnpicklingError(f"{module}.{name} is not admitted")


class ObsNormalizer:
    """SB3's ``VecNormalize.normalize_obs`` with fixed statistics:
    ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` as float32 (the identity when
    ``norm_obs`` is false)."""

    def __init__(self, mean: np.ndarray, var: np.ndarray, epsilon: float, clip_obs: float, norm_obs: bool):
        self.mean, self.var, self.epsilon, self.clip_obs, self.norm_obs = mean, var, epsilon, clip_obs, norm_obs

    def __call__(self, obs):
        if not self.norm_obs:
            return obs
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs
                       ).astype(np.float32)


def _number(state: dict, key: str, source: str, low: float) -> float:
    value = state.get(key)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not np.isfinite(value) or value < low:
        raise ValueError(f"{source}: {key} must be a finite number >= {low}, got {value!r:.80}")
    return float(value)


def read_vecnormalize(path: str | os.PathLike, observation_space: gym.spaces.Box) -> ObsNormalizer:
    """The observation normalization of rl-zoo3's ``vecnormalize.pkl`` at ``path`` (module docstring);
    ``ValueError`` naming the file and the field for a refused name, a damaged file or statistics that
    do not fit.

    Args:
        path: the file.
        observation_space: the space of the env the policy is flown on: ``obs_rms.mean`` and
            ``obs_rms.var`` must be float arrays of its shape (checked before their values are).
    """
    source = str(path)
    size = Path(path).stat().st_size
    if size > MAX_BYTES:
        raise ValueError(f"{source}: {size} bytes, more than the {MAX_BYTES} read; refused")
    try:
        top = _Reader(io.BytesIO(Path(path).read_bytes())).load()
    except pickle.UnpicklingError as e:
        raise ValueError(f"{source}: refused by the restricted reader ({e})") from None
    except Exception as e:  # a damaged pickle raises many kinds
        raise ValueError(f"{source}: not a readable VecNormalize ({type(e).__name__}: {e})") from None
    state = top.state if isinstance(top, _Record) else None
    rms = state.get("obs_rms") if isinstance(state, dict) else None
    stats = rms.state if isinstance(rms, _Record) else None
    if not isinstance(stats, dict):
        raise ValueError(f"{source}: no VecNormalize with one RunningMeanStd obs_rms in it")
    mean, var = stats.get("mean"), stats.get("var")
    for key, value in (("obs_rms.mean", mean), ("obs_rms.var", var)):
        if not isinstance(value, np.ndarray) or value.dtype.kind != "f":
            raise ValueError(f"{source}: {key} must be a float array (the observations are "
                             f"{observation_space.dtype}), got {type(value).__name__} "
                             f"{getattr(value, 'dtype', '')}".rstrip())
        if value.shape != observation_space.shape:
            raise ValueError(f"{source}: {key} has shape {value.shape}, not the observation space's "
                             f"{observation_space.shape}")
        if not np.isfinite(value).all():
            raise ValueError(f"{source}: {key} must be finite")
    if (var < 0).any():
        raise ValueError(f"{source}: obs_rms.var must be >= 0")
    norm_obs = state.get("norm_obs", True)
    if not isinstance(norm_obs, (bool, np.bool_)):
        raise ValueError(f"{source}: norm_obs must be true or false, got {norm_obs!r:.80}")
    return ObsNormalizer(mean, var, _number(state, "epsilon", source, 0.0), _number(state, "clip_obs", source, 0.0),
                         bool(norm_obs))


__all__ = ["ObsNormalizer", "read_vecnormalize"]
