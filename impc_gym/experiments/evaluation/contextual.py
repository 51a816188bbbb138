"""The ceilings a contextual policy could reach, fitted with full information on the evaluation's
tuning sweep (every fixed ``t_o`` flown on every tuning scenario).

* ``contextual_fit``: LinUCB's model, a per-arm ridge regression of the reward on the standardised
  ``FlightTime-v0`` observation (:data:`CONTEXTUAL_FIT`, the settings of ``hyperparams/linucb.yml``,
  :meth:`agents.bandits.LinUCB.fit_offline`), its greedy choice per evaluation scenario. If it does not
  beat the best fixed ``t_o``, no exploring agent of that class will.
* ``contextual_knn``: the nonlinear counterpart, per evaluation scenario the fixed ``t_o`` with the best
  mean reward over its ``k`` nearest tuning scenarios (:data:`CONTEXTUAL_KNN`; Euclidean distance
  between observations standardised on the tuning set): a local average that needs no model class.
* ``contextual_gpr``: Gaussian-process regression of the whole reward curve (each scenario's rewards
  minus their mean, as the landscape's ceilings) on the observation, the landscape's ``gp``
  predictor (:func:`impc_gym.experiments.common.ceilings.fit_predictor`), its best predicted fixed ``t_o``
  per evaluation scenario: the full-information counterpart of the ``contextual_gp`` agent.
"""

from __future__ import annotations

import numpy as np

from agents.bandits import LinUCB
from agents.base import Standardizer
from impc_gym.core.scenarios import Scenario
from impc_gym.envs.flight_time import context_features
from impc_gym.experiments.common.ceilings import fit_predictor

CONTEXTUAL_FIT = {"ridge": 1.0, "reward_floor": -15.0}
CONTEXTUAL_KNN = {"k": 25}
CEILINGS = ("contextual_fit", "contextual_knn", "contextual_gpr")


def contextual_fits(tune: list[dict], tune_rewards: list[dict], fixed: list[float],
                    scenarios: list[dict]) -> dict[str, dict]:
    """The full-information ceilings fitted on the tuning sweep (see the module docstring):
    ``{"contextual_fit": ..., "contextual_knn": ..., "contextual_gpr": ...}``, each ``{"t_o": [per evaluation scenario],
    "n_fit", "settings"}``; empty when fewer than two tuning scenarios have every fixed ``t_o`` flown.

    Args:
        tune: the tuning scenarios' dicts.
        tune_rewards: per tuning scenario ``{f"{t_o:g}": reward}`` of the fixed grid.
        fixed: the fixed ``t_o`` grid.
        scenarios: the evaluation scenarios' dicts, on which the fits choose.
    """
    keys = [f"{t:g}" for t in fixed]
    complete = [(s, d) for s, d in zip(tune, tune_rewards) if all(d.get(k) is not None for k in keys)]
    if len(complete) < 2:
        return {}
    obs = np.array([context_features(Scenario.from_dict(s)) for s, _ in complete], float)
    rewards = np.array([[d[k] for k in keys] for _, d in complete], float)
    test_obs = np.array([context_features(Scenario.from_dict(s)) for s in scenarios], float)

    model = LinUCB(grid=fixed, alpha=0.0, **CONTEXTUAL_FIT).fit_offline(obs, rewards)
    predicted = np.asarray(model.predict(test_obs)[0], float).reshape(-1)
    # back onto the grid value itself (predict rounds to float32 and clips into [0.5, 10] s)
    linear = [fixed[int(np.argmin(np.abs(np.asarray(fixed) - p)))] for p in predicted]

    std = Standardizer()
    std.fit(obs)
    z, z_test = std(obs), std(test_obs)
    k = min(CONTEXTUAL_KNN["k"], len(complete))
    knn = []
    for q in z_test:
        nearest = np.argsort(np.linalg.norm(z - q, axis=1), kind="stable")[:k]
        knn.append(fixed[int(np.argmax(rewards[nearest].mean(axis=0)))])
    gp = fit_predictor("gp", 0, obs, rewards - rewards.mean(axis=1, keepdims=True))
    gpr = [fixed[int(i)] for i in np.argmax(np.asarray(gp.predict(test_obs)).reshape(len(scenarios), -1), axis=1)]
    n = len(complete)
    return {"contextual_fit": {"t_o": linear, "n_fit": n, "settings": dict(CONTEXTUAL_FIT)},
            "contextual_knn": {"t_o": knn, "n_fit": n, "settings": {"k": k}},
            "contextual_gpr": {"t_o": gpr, "n_fit": n, "settings": {"kernel": "ConstantKernel * Matern(2.5, ARD) + WhiteKernel"}}}

