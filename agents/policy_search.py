"""Episode-based policy search on ``t_o`` (after Song & Scaramuzza's high-level MPC policies).

* :class:`CrossEntropy` (``cem``): a Gaussian ``N(mean, std^2)`` on ``t_o`` (s). Each batch draws
  ``pop_size`` values, flies each once (clipped into the env's range), and refits the Gaussian to the draws:
  ``weighting="elite"`` (cross-entropy method) to the best ``elite_frac`` of the batch,
  ``weighting="exp"`` (weighted maximum likelihood) to all of it with weights
  ``exp((r - max r) / (temperature * std r))``. The update is smoothed
  (``new = smoothing * fit + (1 - smoothing) * old``) and ``std >= min_std``.
  ``predict`` gives ``mean``.
* :class:`LinearGaussian` (``linear_gaussian``, contextual): ``t_o = clip(w . phi + b + sigma eps)``
  with ``phi`` the standardised features (fitted on ``n_standardize`` resets). After each batch of
  ``batch_size`` episodes: a ridge baseline ``V(phi)`` of the return, advantages ``A = r - V``,
  weights ``exp(A / (temperature * std A))``, and a weighted ridge regression of the flown ``t_o``
  on ``[1, phi]`` pulled toward the previous parameters (``trust``), i.e. reward-weighted regression
  / weighted maximum likelihood. ``sigma`` follows the weighted spread of the batch's exploration
  noise (flown ``t_o`` minus the policy mean it was drawn around), ``>= min_sigma``: the residuals of
  the refit itself would shrink it to nothing, as a regression on ``1 + d`` parameters fits a
  batch of a few times ``d`` closely.
  ``predict`` gives ``clip(w . phi + b)``.
"""

from __future__ import annotations

import numpy as np

from agents.base import EpisodicAgent, Standardizer, check_int, check_number, state_array
from impc_gym.utils.files import quoted


def _exp_weights(adv: np.ndarray, temperature: float) -> np.ndarray:
    s = adv.std()
    if s <= 1e-12:
        return np.ones_like(adv)
    w = np.exp((adv - adv.max()) / (temperature * s))
    return w


class CrossEntropy(EpisodicAgent):
    name = "cem"

    def __init__(self, init_mean: float = 3.0, init_std: float = 2.5, pop_size: int = 10, elite_frac: float = 0.3,
                 weighting: str = "elite", temperature: float = 0.5, smoothing: float = 0.8, min_std: float = 0.05,
                 seed: int | None = None):
        super().__init__(seed)
        self.mean, self.sd = check_number("init_mean", init_mean), check_number("init_std", init_std, 0.0, low_open=True)
        self.pop_size = check_int("pop_size", pop_size, 2)
        self.elite_frac = check_number("elite_frac", elite_frac, 0.0, 1.0, low_open=True)
        self.temperature = check_number("temperature", temperature, 0.0, low_open=True)
        self.smoothing = check_number("smoothing", smoothing, 0.0, 1.0, low_open=True)
        self.min_std = check_number("min_std", min_std, 0.0)
        if weighting not in ("elite", "exp"):
            raise ValueError(f"hyperparameter weighting must be 'elite' or 'exp', got {quoted(weighting)}")
        self.weighting = weighting
        self.batch: list[list[float]] = []  # [t_o, return] of the current batch
        self._hyperparams = {"init_mean": self.mean, "init_std": self.sd, "pop_size": self.pop_size,
                             "elite_frac": self.elite_frac, "weighting": weighting, "temperature": self.temperature,
                             "smoothing": self.smoothing, "min_std": self.min_std, "seed": seed}

    def _explore(self, obs):
        return float(self.rng.normal(self.mean, self.sd)), None

    def _observe(self, obs, t_o, aux, ret):
        self.batch.append([t_o, ret])
        if len(self.batch) >= self.pop_size:
            self._update()

    def _update(self):
        t, r = np.array(self.batch).T
        if self.weighting == "elite":
            k = max(1, int(round(self.elite_frac * len(r))))
            w = np.zeros_like(r)
            w[np.argsort(-r)[:k]] = 1.0
        else:
            w = _exp_weights(r, self.temperature)
        w = w / w.sum()
        m = float(w @ t)
        s = float(np.sqrt(w @ (t - m) ** 2))
        a = self.smoothing
        self.mean = a * m + (1 - a) * self.mean
        self.sd = max(a * s + (1 - a) * self.sd, self.min_std)
        self.batch = []

    def _greedy(self, obs):
        return np.full(obs.shape[0], np.clip(self.mean, self.action_map.low, self.action_map.high))

    def _get_state(self):
        return {"mean": self.mean, "sd": self.sd, "batch": self.batch}

    def _set_state(self, st):
        self.mean = float(state_array("mean", st["mean"], ()))
        self.sd = float(state_array("sd", st["sd"], (), nonnegative=True))
        batch = state_array("batch", st["batch"]) if st["batch"] else np.zeros((0, 2))
        if batch.ndim != 2 or batch.shape[1] != 2:
            raise ValueError(f"state batch must be rows of [t_o, return], got shape {batch.shape}")
        self.batch = batch.tolist()


class LinearGaussian(EpisodicAgent):
    name = "linear_gaussian"
    contextual = True

    def __init__(self, init_t_o: float = 3.0, init_sigma: float = 2.0, batch_size: int = 100, temperature: float = 0.5,
                 trust: float = 1.0, ridge: float = 1.0, min_sigma: float = 0.1, n_standardize: int = 200,
                 seed: int | None = None):
        super().__init__(seed)
        self.init_t_o = check_number("init_t_o", init_t_o)
        self.sigma = check_number("init_sigma", init_sigma, 0.0, low_open=True)
        self.batch_size, self.n_standardize = check_int("batch_size", batch_size, 2), check_int("n_standardize", n_standardize, 2)
        self.temperature = check_number("temperature", temperature, 0.0, low_open=True)
        self.trust = check_number("trust", trust, 0.0)
        self.ridge = check_number("ridge", ridge, 0.0, low_open=True)
        self.min_sigma = check_number("min_sigma", min_sigma, 0.0)
        self.std = Standardizer()
        self.theta: np.ndarray | None = None  # [b, w...]
        self.batch: list[list[float]] = []    # [return, t_o, *features]
        self._hyperparams = {"init_t_o": self.init_t_o, "init_sigma": self.sigma, "batch_size": self.batch_size,
                             "temperature": self.temperature, "trust": self.trust, "ridge": self.ridge,
                             "min_sigma": self.min_sigma, "n_standardize": self.n_standardize, "seed": seed}

    def _bind(self, env):
        super()._bind(env)
        self.std.fit_env(env, self.n_standardize)
        self.theta = np.zeros(self.std.mean.size + 1)
        self.theta[0] = self.init_t_o

    def features(self, obs):
        z = self.std(np.atleast_2d(obs))
        return np.hstack([np.ones((z.shape[0], 1)), z])

    def _mean(self, obs):
        return self.features(obs) @ self.theta

    def _explore(self, obs):
        return float(self._mean(obs)[0] + self.sigma * self.rng.normal()), None

    def _observe(self, obs, t_o, aux, ret):
        self.batch.append([ret, t_o, *self.features(obs)[0]])
        if len(self.batch) >= self.batch_size:
            self._update()

    def _update(self):
        data = np.array(self.batch)
        r, a, X = data[:, 0], data[:, 1], data[:, 2:]
        d = X.shape[1]
        reg = self.ridge * np.eye(d)
        v = np.linalg.solve(X.T @ X + reg, X.T @ r)
        w = _exp_weights(r - X @ v, self.temperature)
        w = w / w.sum() * len(w)
        W = X.T * w
        lam = self.trust * np.eye(d)
        noise = a - X @ self.theta  # the whole batch was drawn around the current parameters
        self.theta = np.linalg.solve(W @ X + lam, W @ a + lam @ self.theta)
        s = float(np.sqrt((w @ noise ** 2) / w.sum()))
        self.sigma = max(0.5 * s + 0.5 * self.sigma, self.min_sigma)
        self.batch = []

    def _greedy(self, obs):
        if self.theta is None:
            return np.full(obs.shape[0], np.clip(self.init_t_o, self.action_map.low, self.action_map.high))
        return np.clip(self._mean(obs), self.action_map.low, self.action_map.high)

    def _get_state(self):
        return {"sigma": self.sigma, "theta": self.theta, "batch": self.batch, "standardizer": self.std.to_dict()}

    def _set_state(self, st):
        self.sigma = float(state_array("sigma", st["sigma"], (), nonnegative=True))
        self.std = Standardizer.from_dict(st["standardizer"])
        d = None if self.std.mean is None else self.std.mean.size + 1
        self.theta = None if st["theta"] is None or d is None else state_array("theta", st["theta"], (d,))
        if st["theta"] is not None and d is None:
            raise ValueError("state theta is set but the standardizer is not fitted")
        batch = state_array("batch", st["batch"]) if st["batch"] else np.zeros((0, 2 + (d or 0)))
        if batch.ndim != 2 or (d is not None and batch.shape[1] != 2 + d):
            raise ValueError(f"state batch must be rows of [return, t_o, *features], got shape {batch.shape}")
        self.batch = batch.tolist()


POLICY_SEARCH = {c.name: c for c in (CrossEntropy, LinearGaussian)}
__all__ = ["POLICY_SEARCH", "CrossEntropy", "LinearGaussian"]
