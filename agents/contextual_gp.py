"""Contextual Bayesian optimisation of ``t_o``: a Gaussian process over (scenario features, ``t_o``)
-> return, with an upper-confidence acquisition (GP-UCB, Srinivas et al., 2010; as contextual
tuning of MPC parameters, e.g. Fröhlich et al., 2022).

:class:`ContextualGP` (``contextual_gp``) models the return of a flight as a GP of its inputs
``[standardised features, (t_o - low) / (high - low)]`` (the standardisation fitted on
``n_standardize`` ``env.reset()`` draws before the first flight; ``t_o`` scaled onto ``[0, 1]`` by
the env's range), with scikit-learn's ``GaussianProcessRegressor`` (``normalize_y``) and the kernel
``ConstantKernel * Matern(nu=2.5, one length scale per input) + WhiteKernel``:

* the first ``n_initial`` pulls draw ``t_o`` uniformly over the env's range (seeded), so the first
  fit of the kernel sees more than one ``t_o``;
* the kernel's hyperparameters (amplitude, length scales, noise) are fitted by maximum marginal
  likelihood (scikit-learn's L-BFGS-B from two starts, the previous fit and the defaults of
  :func:`gp_kernel`, the likelier kept; no random restarts) after pull ``n_initial`` and then every
  ``refit_every`` pulls, on the latest ``max_fit_points`` pulls; between fits the GP is conditioned
  on every pull so far with the hyperparameters held;
* each pull flies the ``t_o`` of ``t_o_points`` evenly spaced values of the env's range that
  maximises ``mean + sqrt(beta_t) * sd`` for the observed context, with GP-UCB's schedule
  ``beta_t = beta_scale * 2 ln(t_o_points * t^2 * pi^2 / (6 * delta))`` at pull ``t``
  (``beta_scale`` 1 is the theorem's, which explores far more than is useful in practice);
* ``reward_floor`` (optional) clips returns from below before they enter the GP, so that rare crash
  penalties (-59) do not set the kernel's amplitude.

``predict`` (deterministic) gives the ``t_o`` of the best posterior mean per observation;
``deterministic=False`` the acquisition's choice. The agent is saved as data (JSON: the pulls, the
standardisation and the kernel's hyperparameters, never a pickle of the model); loading conditions
the GP on the stored pulls with the stored hyperparameters, the same computation the agent made, so
a reloaded agent acts identically and goes on learning identically. Each conditioning costs
``O(n^3)`` in the ``n`` pulls so far.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from agents.base import EpisodicAgent, Standardizer, check_int, check_number, state_array

LENGTH_SCALE_BOUNDS = (5e-2, 1e3)
"""Bounds of each length scale, in standardised features (``t_o``: in fractions of its range)."""
AMPLITUDE_BOUNDS = (1e-3, 1e3)
"""Bounds of ``ConstantKernel``'s variance, in units of the normalised return's variance."""
NOISE_BOUNDS = (1e-6, 1e1)
"""Bounds of ``WhiteKernel``'s noise variance, in units of the normalised return's variance."""


def _sklearn():
    """scikit-learn's GP classes (an optional dependency: the ``train`` and ``study`` extras)."""
    try:
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel
    except ImportError as e:
        raise ImportError("the contextual_gp agent needs scikit-learn: pip install 'impc-gym[train]'") from e
    return GaussianProcessRegressor, ConstantKernel, Matern, WhiteKernel, ConvergenceWarning


def gp_kernel(n_inputs: int, params: dict | None = None):
    """``ConstantKernel * Matern(nu=2.5, one length scale per input) + WhiteKernel`` within the bounds
    above, the agent's kernel and that of the landscape's GP ceiling.

    Args:
        n_inputs: the number of inputs (one length scale each).
        params: ``{"amplitude", "length_scales", "noise"}`` to start from; ``None``: 1, 1 each, 0.1.
    """
    _, ConstantKernel, Matern, WhiteKernel, _ = _sklearn()
    p = params or {"amplitude": 1.0, "length_scales": [1.0] * n_inputs, "noise": 0.1}
    return (ConstantKernel(p["amplitude"], AMPLITUDE_BOUNDS)
            * Matern(np.asarray(p["length_scales"], float), LENGTH_SCALE_BOUNDS, nu=2.5)
            + WhiteKernel(p["noise"], NOISE_BOUNDS))


class ContextualGP(EpisodicAgent):
    name = "contextual_gp"
    contextual = True

    def __init__(self, t_o_points: int = 96, n_initial: int = 20, refit_every: int = 25, max_fit_points: int = 400,
                 beta_scale: float = 0.2, delta: float = 0.1, reward_floor=None, n_standardize: int = 200,
                 seed: int | None = None):
        super().__init__(seed)
        self.t_o_points = check_int("t_o_points", t_o_points, 2)
        self.n_initial = check_int("n_initial", n_initial, 2)
        self.refit_every = check_int("refit_every", refit_every, 1)
        self.max_fit_points = check_int("max_fit_points", max_fit_points, 2)
        self.beta_scale = check_number("beta_scale", beta_scale, 0.0)
        self.delta = check_number("delta", delta, 0.0, 1.0, low_open=True, high_open=True)
        self.reward_floor = None if reward_floor is None else check_number("reward_floor", reward_floor)
        self.n_standardize = check_int("n_standardize", n_standardize, 2)
        self.std = Standardizer()
        self.contexts = np.zeros((0, 0))  # (n, obs_dim) raw observations of the pulls
        self.t_os = np.zeros(0)           # (n,) t_o flown, s
        self.returns = np.zeros(0)        # (n,) returns, unclipped
        self.kernel_params: dict | None = None  # {"amplitude", "length_scales", "noise"} of the last fit
        self._model = None
        self._hyperparams = {"t_o_points": self.t_o_points, "n_initial": self.n_initial,
                             "refit_every": self.refit_every, "max_fit_points": self.max_fit_points,
                             "beta_scale": self.beta_scale, "delta": self.delta, "reward_floor": self.reward_floor,
                             "n_standardize": self.n_standardize, "seed": seed}

    # ------------------------------------------------------------------ the model
    def _bind(self, env):
        super()._bind(env)
        self.std.fit_env(env, self.n_standardize)
        self.contexts = np.zeros((0, self.std.mean.size))

    @property
    def t_o_grid(self) -> np.ndarray:
        """The ``t_o`` values (s) the acquisition and ``predict`` choose among: the env's range."""
        return np.linspace(self.action_map.low, self.action_map.high, self.t_o_points)

    def inputs(self, obs: np.ndarray, t_o: np.ndarray) -> np.ndarray:
        """``(n, d + 1)`` GP inputs of ``n`` observations and their ``t_o`` (s)."""
        span = self.action_map.high - self.action_map.low
        return np.hstack([self.std(np.atleast_2d(obs)), ((np.asarray(t_o, float) - self.action_map.low) / span)[:, None]])

    def _targets(self) -> np.ndarray:
        return self.returns if self.reward_floor is None else np.maximum(self.returns, self.reward_floor)

    def _refit_hyperparams(self) -> None:
        """Maximum marginal likelihood on the latest ``max_fit_points`` pulls from two starts, the last
        fit and the prior's defaults, keeping the likelier: started only from the last fit, a fit on
        the first few pulls that explained everything as noise would never be left."""
        GaussianProcessRegressor, *_, ConvergenceWarning = _sklearn()
        keep = slice(max(0, self.t_os.size - self.max_fit_points), None)
        x, y = self.inputs(self.contexts[keep], self.t_os[keep]), self._targets()[keep]
        starts = [None] if self.kernel_params is None else [self.kernel_params, None]
        best = None
        for start in starts:
            gp = GaussianProcessRegressor(gp_kernel(x.shape[1], start), normalize_y=True, n_restarts_optimizer=0)
            with warnings.catch_warnings():
                # a length scale at its bound (an input without influence) is an answer, not a failure
                warnings.simplefilter("ignore", ConvergenceWarning)
                gp.fit(x, y)
            if best is None or gp.log_marginal_likelihood_value_ > best.log_marginal_likelihood_value_:
                best = gp
        fitted = best.kernel_.get_params()
        self.kernel_params = {"amplitude": float(fitted["k1__k1__constant_value"]),
                              "length_scales": np.atleast_1d(fitted["k1__k2__length_scale"]).astype(float).tolist(),
                              "noise": float(fitted["k2__noise_level"])}

    def _condition(self) -> None:
        """The GP of every pull so far with the hyperparameters held (``None`` before the first fit)."""
        if self.kernel_params is None:
            self._model = None
            return
        GaussianProcessRegressor, *_ = _sklearn()
        x = self.inputs(self.contexts, self.t_os)
        self._model = GaussianProcessRegressor(gp_kernel(x.shape[1], self.kernel_params), optimizer=None,
                                               normalize_y=True).fit(x, self._targets())

    def _posterior(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and sd ``(n, t_o_points)`` of the return at every grid ``t_o`` per observation."""
        grid = self.t_o_grid
        n = obs.shape[0]
        x = self.inputs(np.repeat(obs, grid.size, axis=0), np.tile(grid, n))
        mean, sd = self._model.predict(x, return_std=True)
        return mean.reshape(n, grid.size), sd.reshape(n, grid.size)

    def beta(self, t: int) -> float:
        """GP-UCB's ``beta_t`` at pull ``t`` (1-based), scaled by ``beta_scale`` (module docstring)."""
        return self.beta_scale * 2.0 * math.log(self.t_o_points * t * t * math.pi ** 2 / (6.0 * self.delta))

    # ------------------------------------------------------------------ the episodic hooks
    def _explore(self, obs):
        if self._model is None:
            return float(self.rng.uniform(self.action_map.low, self.action_map.high)), None
        mean, sd = self._posterior(obs[None])
        ucb = mean[0] + math.sqrt(self.beta(self._num_steps + 1)) * sd[0]
        return float(self.t_o_grid[int(np.argmax(ucb))]), None

    def _observe(self, obs, t_o, aux, ret):
        self.contexts = np.vstack([self.contexts, obs[None]])
        self.t_os = np.append(self.t_os, t_o)
        self.returns = np.append(self.returns, ret)
        n = self.t_os.size
        if n >= self.n_initial and (self.kernel_params is None or (n - self.n_initial) % self.refit_every == 0):
            self._refit_hyperparams()
        self._condition()

    def _greedy(self, obs):
        if self._model is None:
            return np.full(obs.shape[0], 0.5 * (self.action_map.low + self.action_map.high))
        return self.t_o_grid[np.argmax(self._posterior(obs)[0], axis=1)]

    def _get_state(self):
        return {"standardizer": self.std.to_dict(), "contexts": self.contexts, "t_os": self.t_os,
                "returns": self.returns, "kernel_params": self.kernel_params}

    def _set_state(self, st):
        self.std = Standardizer.from_dict(st["standardizer"])
        self.t_os = state_array("t_os", st["t_os"])
        n = self.t_os.size
        if self.t_os.shape != (n,) or n != self._num_steps:
            raise ValueError(f"state t_os must hold one t_o per pull ({self._num_steps}), got shape {self.t_os.shape}")
        self.returns = state_array("returns", st["returns"], (n,))
        d = 0 if self.std.mean is None else self.std.mean.size
        if n and not self.std.fitted:
            raise ValueError("state t_os is set but the standardizer is not fitted")
        self.contexts = state_array("contexts", st["contexts"], (n, d)) if n else np.zeros((0, d))
        params = st["kernel_params"]
        if params is not None:
            if not isinstance(params, dict) or set(params) != {"amplitude", "length_scales", "noise"}:
                raise ValueError("state kernel_params must be null or {amplitude, length_scales, noise}")
            self.kernel_params = {"amplitude": float(_positive("amplitude", params["amplitude"], ())),
                                  "length_scales": _positive("length_scales", params["length_scales"], (d + 1,)).tolist(),
                                  "noise": float(_positive("noise", params["noise"], ()))}
        self._condition()


def _positive(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """A kernel hyperparameter read back from a file: finite numbers > 0 of ``shape``."""
    a = state_array(f"kernel_params.{name}", value, shape)
    if (a <= 0).any():
        raise ValueError(f"state kernel_params.{name} must be > 0, got {a.tolist()}")
    return a


GP_AGENTS = {ContextualGP.name: ContextualGP}
__all__ = ["GP_AGENTS", "ContextualGP", "gp_kernel"]
