"""The full-information ceiling: how much of a per-scenario oracle's gain a predictor that sees only a
scenario's features could capture, an upper bound for every policy that sees those features and
learns from as many scenarios (up to the predictor's model class).

The scenarios are split into two halves (seeded); on each half a predictor is fitted on the other
half's whole reward curves (each curve minus its scenario's mean, so that long and short chases weigh
alike) and chooses, per held-out scenario, the arm of the best predicted reward; the best fixed arm is
chosen on the other half too (:func:`cross_fitted_choices`). The share captured, ``(mean chosen -
mean fixed) / (mean oracle - mean fixed)``, comes with a paired 95 % BCa interval over scenarios
(:func:`ceiling`). Predictors (:data:`PREDICTORS`, scikit-learn, the ``study`` extra): ``knn`` (k
nearest neighbours on standardised features), ``forest`` (a random forest) and ``gp`` (Gaussian-process
regression on standardised features with the contextual GP agent's kernel,
:func:`agents.contextual_gp.gp_kernel`, fitted by maximum marginal likelihood).

Used by the landscape study and by the evaluation's contextual ceilings; :func:`qualifies` is the
rule by which a setting is worth an agent study.
"""

from __future__ import annotations

import warnings

import numpy as np

from agents.contextual_gp import gp_kernel
from impc_gym.experiments.common.stats import above_zero, bootstrap_mean, gain_share

PREDICTORS = ("knn", "forest", "gp")
PREDICTOR_LABELS = {"knn": "k-NN", "forest": "forest", "gp": "GP"}
KNN_NEIGHBOURS = 10
FOREST = {"n_estimators": 200, "min_samples_leaf": 3}
QUALIFYING_GAIN_PCT = 5.0
"""Oracle gain (% of the best fixed arm) from which a cell is worth an agent study (with a ceiling
share whose CI lies above 0)."""


def make_predictor(name: str, seed: int, n_fit: int, n_features: int):
    """A fresh scikit-learn regressor of :data:`PREDICTORS` (multi-output: a whole curve per scenario).

    Args:
        name: one of :data:`PREDICTORS`.
        seed: of the forest.
        n_fit: the scenarios it is fitted on (k-NN's k is at most that).
        n_features: the features per scenario (the GP's length scales).
    """
    try:
        from sklearn.ensemble import RandomForestRegressor
        from sklearn.neighbors import KNeighborsRegressor
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler
    except ImportError as e:
        raise ImportError("the landscape's predictors need scikit-learn: pip install 'impc-gym[study]'") from e
    if name == "knn":
        return make_pipeline(StandardScaler(), KNeighborsRegressor(n_neighbors=min(KNN_NEIGHBOURS, n_fit)))
    if name == "forest":
        return RandomForestRegressor(**FOREST, random_state=seed, n_jobs=1)
    if name == "gp":
        from sklearn.gaussian_process import GaussianProcessRegressor

        return make_pipeline(StandardScaler(), GaussianProcessRegressor(gp_kernel(n_features), normalize_y=True,
                                                                        n_restarts_optimizer=0))
    raise ValueError(f"predictor must be one of {list(PREDICTORS)}, got {name!r}")


def fit_predictor(name: str, seed: int, features: np.ndarray, targets: np.ndarray):
    """:func:`make_predictor` ``name`` fitted on ``features`` ``(n, d)`` -> ``targets`` ``(n, arms)``.

    Args:
        name: one of :data:`PREDICTORS`.
        seed: of the forest.
        features: the scenarios' features.
        targets: their reward curves.
    """
    model = make_predictor(name, seed, features.shape[0], features.shape[1])
    with warnings.catch_warnings():
        # a GP length scale at its bound (a feature without influence) is an answer, not a failure
        warnings.filterwarnings("ignore", message=".*close to the specified (upper|lower) bound.*")
        return model.fit(features, targets)


def cross_fitted_choices(features: np.ndarray, rewards: np.ndarray, predictor: str,
                         seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(chosen arm, best fixed arm)`` per scenario, each fitted on the other half of a seeded
    split (module docstring). ``features`` ``(n, d)``, ``rewards`` ``(n, arms)``, higher is better."""
    features, rewards = np.asarray(features, float), np.asarray(rewards, float)
    n = rewards.shape[0]
    if n < 4:
        raise ValueError(f"the ceiling needs at least 4 scenarios (two halves of 2), got {n}")
    order = np.random.default_rng(seed).permutation(n)
    halves = (order[: n // 2], order[n // 2:])
    chosen, fixed = np.zeros(n, int), np.zeros(n, int)
    for fit, held in (halves, halves[::-1]):
        fixed[held] = int(np.argmax(rewards[fit].mean(axis=0)))
        centred = rewards[fit] - rewards[fit].mean(axis=1, keepdims=True)
        model = fit_predictor(predictor, seed, features[fit], centred)
        chosen[held] = np.argmax(np.asarray(model.predict(features[held])).reshape(held.size, -1), axis=1)
    return chosen, fixed


def ceiling(features: np.ndarray, rewards: np.ndarray, predictor: str, seed: int = 0) -> dict:
    """The full-information ceiling of ``predictor``: the share of the oracle's gain captured on
    held-out halves with its paired 95 % BCa CI (``share``), and the held-out gain of the choices over
    the fixed arm in reward units (``gain``, paired CI)."""
    rewards = np.asarray(rewards, float)
    chosen, fixed = cross_fitted_choices(features, rewards, predictor, seed)
    rows = np.arange(rewards.shape[0])
    pol, best, orc = rewards[rows, chosen], rewards[rows, fixed], rewards.max(axis=1)
    return {"predictor": predictor, "share": gain_share(pol, best, orc, seed=seed),
            "gain": bootstrap_mean(pol - best, seed=seed), "held_out_oracle_gain": bootstrap_mean(orc - best, seed=seed),
            "chosen": chosen.tolist()}


def qualifies(row: dict) -> bool:
    """Whether a table row has an oracle gain of at least :data:`QUALIFYING_GAIN_PCT` % and a
    predictor whose ceiling share has a CI above 0."""
    return (row["oracle_gain_pct"] or 0.0) >= QUALIFYING_GAIN_PCT and any(above_zero(c["share"]) for c in row["ceilings"].values())
