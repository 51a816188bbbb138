"""Search spaces of Optuna studies as YAML describes them (``{type: float|int, low, high, log}`` or
``{type: categorical, choices}``): checked when the file is read, drawn from in a trial. The
hyperparameter sweeps of ``train.py --tune`` and the controller tuning of ``impc-tune`` share them, so
one file format means the same in both.
"""

from __future__ import annotations

import math
from typing import Any

DISTRIBUTIONS = {"float": ("low", "high", "log"), "int": ("low", "high", "log"), "categorical": ("choices",)}


def check_distribution(where: str, spec: Any) -> None:
    """``ValueError`` starting with ``where`` unless ``spec`` is a distribution :func:`suggest` draws from:
    ``{type: float|int, low, high, log}`` or ``{type: categorical, choices}``."""
    if not isinstance(spec, dict) or spec.get("type") not in DISTRIBUTIONS:
        raise ValueError(f"{where}: must be a mapping with type one of {list(DISTRIBUTIONS)}, got {spec!r}")
    fields = DISTRIBUTIONS[spec["type"]]
    unknown = sorted(set(spec) - {"type", *fields})
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown} for type {spec['type']} (allowed: {list(fields)})")
    if spec["type"] == "categorical":
        if not isinstance(spec.get("choices"), list) or not spec["choices"]:
            raise ValueError(f"{where}: choices must be a non-empty list")
        return
    kind = int if spec["type"] == "int" else (int, float)
    low, high = spec.get("low"), spec.get("high")
    if not all(isinstance(v, kind) and not isinstance(v, bool) and math.isfinite(v) for v in (low, high)) \
            or not low < high:
        raise ValueError(f"{where}: low and high must be finite {spec['type']}s with low < high, got {low!r}, {high!r}")
    if not isinstance(spec.get("log", False), bool) or (spec.get("log") and low <= 0):
        raise ValueError(f"{where}: log must be true or false, and true needs low > 0")


def suggest(trial, space: dict) -> dict:
    """The parameters of an Optuna ``trial`` drawn from ``space``.

    Args:
        trial: an ``optuna.Trial``.
        space: ``{name: distribution}``, each checked by :func:`check_distribution`.
    """
    params = {}
    for name, spec in space.items():
        if spec["type"] == "categorical":
            params[name] = trial.suggest_categorical(name, spec["choices"])
        elif spec["type"] == "int":
            params[name] = trial.suggest_int(name, spec["low"], spec["high"], log=spec.get("log", False))
        else:
            params[name] = trial.suggest_float(name, float(spec["low"]), float(spec["high"]), log=spec.get("log", False))
    return params


def import_optuna():
    """Optuna, quietened, or an ``ImportError`` naming the extra that installs it."""
    try:
        import optuna
    except ImportError as e:
        raise ImportError("train.py --tune and impc-tune need Optuna: pip install 'impc-gym[tune]'") from e
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna
