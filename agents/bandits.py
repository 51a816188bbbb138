"""Bandits over a grid of ``t_o`` values for ``impc_gym/FlightTime-v0``.

Every arm is one ``t_o`` (seconds) of ``grid`` (default :data:`DEFAULT_T_O_GRID`); each episode pulls one
arm, flies it and records the return (``-flight_time``, or the env's penalty). All of them first
pull every arm once (round robin), then:

* :class:`EpsilonGreedy` (``epsilon_greedy``): a random arm with probability
  ``epsilon * decay ** t``, else the best mean.
* :class:`UCB1` (``ucb``): ``mean + c * sqrt(2 ln t / n)`` on rewards mapped affinely to ``[0, 1]``:
  by ``reward_range=(low, high)`` when given (clipped into it), else by the range of the rewards seen
  so far (``[min, max]`` of all returns observed; with a single distinct value the scale is 1).
* :class:`GaussianThompson` (``thompson``): a normal-gamma posterior on each arm's mean and precision
  (prior ``mu0, kappa0, alpha0, beta0``; rewards in seconds), one draw per arm per episode.
* :class:`LinUCB` (``linucb``, contextual): disjoint LinUCB (Li et al., 2010), a ridge regression of
  the return on ``[1, standardised features]`` per arm, ``x.theta_a + alpha sqrt(x' A_a^-1 x)``.
  The standardisation is fitted on ``n_standardize`` scenario draws (``env.reset()``) before the
  first flight; ``reward_floor`` (optional) clips returns from below before they enter the
  regression, so that rare crash penalties (-59) do not dominate a linear fit.

``predict`` (deterministic) gives the best mean arm (LinUCB: the best predicted arm for each
observation); ``deterministic=False`` gives an exploration draw.
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np

from agents.base import EpisodicAgent, Standardizer, check_int, check_number, state_array
from impc_gym.core.schedule import DEFAULT_T_O_GRID
from impc_gym.utils.files import quoted


class GridBandit(EpisodicAgent):
    """Shared statistics of the grid bandits: pulls, sum and sum of squares of returns per arm."""

    def __init__(self, grid=DEFAULT_T_O_GRID, seed: int | None = None):
        super().__init__(seed)
        if not isinstance(grid, (list, tuple, np.ndarray)) or len(grid) < 1:
            raise ValueError(f"hyperparameter grid must be a non-empty list of t_o values (s), got {quoted(grid)}")
        g = [check_number(f"grid[{i}]", v, 0.0) for i, v in enumerate(grid)]
        self.grid = np.array(g)
        self.counts = np.zeros(len(g))
        self.sums = np.zeros(len(g))
        self.sumsq = np.zeros(len(g))
        self._hyperparams = {"grid": g, "seed": seed}

    def _bind(self, env) -> None:
        super()._bind(env)
        lo, hi = self.action_map.low, self.action_map.high
        bad = [v for v in self.grid if not lo - 1e-6 <= v <= hi + 1e-6]
        if bad:
            raise ValueError(f"{self.name}: grid values {bad} are outside the env's t_o range [{lo:g}, {hi:g}] s")

    @property
    def means(self) -> np.ndarray:
        return np.where(self.counts > 0, self.sums / np.maximum(self.counts, 1), -np.inf)

    def best_arm(self) -> int:
        if not self.counts.any():
            return len(self.grid) // 2
        return int(np.argmax(self.means))

    def _unpulled(self) -> int | None:
        idx = np.flatnonzero(self.counts == 0)
        return int(idx[0]) if idx.size else None

    @abstractmethod
    def _choose(self, obs: np.ndarray) -> int:
        """The arm to pull once every arm has been tried."""

    def _explore(self, obs):
        arm = self._unpulled()
        if arm is None:
            arm = self._choose(obs)
        return float(self.grid[arm]), int(arm)

    def _observe(self, obs, t_o, aux, ret):
        self.counts[aux] += 1
        self.sums[aux] += ret
        self.sumsq[aux] += ret * ret

    def _greedy(self, obs):
        return np.full(obs.shape[0], self.grid[self.best_arm()])

    def _get_state(self) -> dict:
        return {"counts": self.counts, "sums": self.sums, "sumsq": self.sumsq}

    def _set_state(self, st: dict) -> None:
        self.counts = state_array("counts", st["counts"], self.grid.shape, nonnegative=True)
        self.sums = state_array("sums", st["sums"], self.grid.shape)
        self.sumsq = state_array("sumsq", st["sumsq"], self.grid.shape, nonnegative=True)


class EpsilonGreedy(GridBandit):
    name = "epsilon_greedy"

    def __init__(self, grid=DEFAULT_T_O_GRID, epsilon: float = 0.1, decay: float = 1.0, seed: int | None = None):
        super().__init__(grid, seed)
        self.epsilon, self.decay = check_number("epsilon", epsilon, 0.0, 1.0), check_number("decay", decay, 0.0, 1.0, True)
        self._hyperparams.update(epsilon=self.epsilon, decay=self.decay)

    def _choose(self, obs):
        eps = self.epsilon * self.decay ** self.num_steps
        if self.rng.random() < eps:
            return int(self.rng.integers(len(self.grid)))
        return self.best_arm()


class UCB1(GridBandit):
    name = "ucb"

    def __init__(self, grid=DEFAULT_T_O_GRID, c: float = 1.0, reward_range=None, seed: int | None = None):
        super().__init__(grid, seed)
        self.c = check_number("c", c, 0.0)
        if reward_range is not None:
            if not isinstance(reward_range, (list, tuple)) or len(reward_range) != 2:
                raise ValueError(f"hyperparameter reward_range must be null or [low, high], got {quoted(reward_range)}")
            lo, hi = (check_number(f"reward_range[{i}]", v) for i, v in enumerate(reward_range))
            if not lo < hi:
                raise ValueError(f"hyperparameter reward_range needs low < high, got {quoted(reward_range)}")
            reward_range = [lo, hi]
        self.reward_range = reward_range
        self.seen_min, self.seen_max = math.inf, -math.inf
        self._hyperparams.update(c=self.c, reward_range=reward_range)

    def _observe(self, obs, t_o, aux, ret):
        super()._observe(obs, t_o, aux, ret)
        self.seen_min, self.seen_max = min(self.seen_min, ret), max(self.seen_max, ret)

    def scaled_means(self) -> np.ndarray:
        """Arm means mapped to [0, 1] (see the module docstring)."""
        if self.reward_range is not None:
            lo, hi = self.reward_range
            # the mean of clipped rewards would need per-pull clipping; clip the mean (documented range)
            return np.clip((self.means - lo) / (hi - lo), 0.0, 1.0)
        span = self.seen_max - self.seen_min
        return (self.means - self.seen_min) / (span if span > 0 else 1.0)

    def _choose(self, obs):
        t = max(self.counts.sum(), 1.0)
        ucb = self.scaled_means() + self.c * np.sqrt(2.0 * math.log(t) / self.counts)
        return int(np.argmax(ucb))

    def _get_state(self) -> dict:
        return {**super()._get_state(), "seen_min": self.seen_min if math.isfinite(self.seen_min) else None,
                "seen_max": self.seen_max if math.isfinite(self.seen_max) else None}

    def _set_state(self, st):
        super()._set_state(st)
        self.seen_min = math.inf if st["seen_min"] is None else float(state_array("seen_min", st["seen_min"], ()))
        self.seen_max = -math.inf if st["seen_max"] is None else float(state_array("seen_max", st["seen_max"], ()))


class GaussianThompson(GridBandit):
    name = "thompson"

    def __init__(self, grid=DEFAULT_T_O_GRID, mu0: float = -5.0, kappa0: float = 1e-3, alpha0: float = 1.0,
                 beta0: float = 1.0, seed: int | None = None):
        super().__init__(grid, seed)
        self.mu0, self.kappa0 = check_number("mu0", mu0), check_number("kappa0", kappa0, 0.0, low_open=True)
        self.alpha0 = check_number("alpha0", alpha0, 0.0, low_open=True)
        self.beta0 = check_number("beta0", beta0, 0.0, low_open=True)
        self._hyperparams.update(mu0=self.mu0, kappa0=self.kappa0, alpha0=self.alpha0, beta0=self.beta0)

    def posterior(self):
        """Normal-gamma posterior ``(mu_n, kappa_n, alpha_n, beta_n)`` per arm."""
        n = self.counts
        xbar = np.where(n > 0, self.sums / np.maximum(n, 1), 0.0)
        ss = np.maximum(self.sumsq - n * xbar ** 2, 0.0)
        kappa = self.kappa0 + n
        mu = (self.kappa0 * self.mu0 + n * xbar) / kappa
        alpha = self.alpha0 + n / 2.0
        beta = self.beta0 + 0.5 * ss + self.kappa0 * n * (xbar - self.mu0) ** 2 / (2.0 * kappa)
        return mu, kappa, alpha, beta

    def _choose(self, obs):
        mu, kappa, alpha, beta = self.posterior()
        tau = self.rng.gamma(alpha, 1.0 / beta)
        draw = self.rng.normal(mu, 1.0 / np.sqrt(kappa * tau))
        return int(np.argmax(draw))


class LinUCB(GridBandit):
    name = "linucb"
    contextual = True

    def __init__(self, grid=DEFAULT_T_O_GRID, alpha: float = 1.0, ridge: float = 1.0, reward_floor=None,
                 n_standardize: int = 200, seed: int | None = None):
        super().__init__(grid, seed)
        self.alpha, self.ridge = check_number("alpha", alpha, 0.0), check_number("ridge", ridge, 0.0, low_open=True)
        self.reward_floor = None if reward_floor is None else check_number("reward_floor", reward_floor)
        self.n_standardize = check_int("n_standardize", n_standardize, 2)
        self.std = Standardizer()
        self.A: np.ndarray | None = None
        self.b: np.ndarray | None = None
        self._hyperparams.update(alpha=self.alpha, ridge=self.ridge, reward_floor=self.reward_floor,
                                 n_standardize=self.n_standardize)

    def _bind(self, env):
        super()._bind(env)
        self.std.fit_env(env, self.n_standardize)
        d = self.std.mean.size + 1
        self.A = np.repeat(np.eye(d)[None] * self.ridge, len(self.grid), axis=0)
        self.b = np.zeros((len(self.grid), d))

    def features(self, obs: np.ndarray) -> np.ndarray:
        z = self.std(np.atleast_2d(obs))
        return np.hstack([np.ones((z.shape[0], 1)), z])

    def fit_offline(self, observations, rewards) -> LinUCB:
        """Fit the model with full information instead of by pulling arms: ``rewards[i, a]`` is the
        return of arm ``a`` (``grid[a]``, s) flown on the scenario of ``observations[i]``. The
        standardisation is fitted on ``observations``; actions are ``t_o`` in seconds on
        ``[0.5, 10]`` s. The greedy ``predict`` of the result is the best a per-arm linear model of
        these features can do with that data: the ceiling of what LinUCB learns by exploring."""
        obs = np.asarray(observations, float)
        r = np.asarray(rewards, float)
        if obs.ndim != 2 or r.shape != (obs.shape[0], len(self.grid)) or obs.shape[0] < 2:
            raise ValueError(f"fit_offline needs observations (n >= 2, d) and rewards (n, {len(self.grid)}), "
                             f"got {obs.shape} and {r.shape}")
        if not (np.isfinite(obs).all() and np.isfinite(r).all()):
            raise ValueError("fit_offline: observations and rewards must be finite")
        self.std.fit(obs)
        self.obs_dim, self._bound = obs.shape[1], True
        x = self.features(obs)
        fitted = r if self.reward_floor is None else np.maximum(r, self.reward_floor)
        self.A = np.repeat((np.eye(x.shape[1]) * self.ridge + x.T @ x)[None], len(self.grid), axis=0)
        self.b = fitted.T @ x
        self.counts = np.full(len(self.grid), float(obs.shape[0]))
        self.sums, self.sumsq = r.sum(axis=0), (r * r).sum(axis=0)
        self._num_steps = int(r.size)
        return self

    def _scores(self, obs, bonus: float) -> np.ndarray:
        x = self.features(obs)                                  # (n, d)
        Ainv = np.linalg.inv(self.A)                            # (k, d, d)
        theta = np.einsum("kij,kj->ki", Ainv, self.b)           # (k, d)
        mean = x @ theta.T                                      # (n, k)
        if bonus == 0:
            return mean
        var = np.einsum("ni,kij,nj->nk", x, Ainv, x)
        return mean + bonus * np.sqrt(np.maximum(var, 0.0))

    def _choose(self, obs):
        return int(np.argmax(self._scores(obs, self.alpha)[0]))

    def _explore(self, obs):
        # the round robin of the other bandits is not needed: unseen arms carry the full bonus
        arm = self._choose(obs)
        return float(self.grid[arm]), arm

    def _observe(self, obs, t_o, aux, ret):
        super()._observe(obs, t_o, aux, ret)
        r = ret if self.reward_floor is None else max(ret, self.reward_floor)
        x = self.features(obs)[0]
        self.A[aux] += np.outer(x, x)
        self.b[aux] += r * x

    def _greedy(self, obs):
        if self.A is None:
            return super()._greedy(obs)
        return self.grid[np.argmax(self._scores(obs, 0.0), axis=1)]

    def _get_state(self):
        return {**super()._get_state(), "standardizer": self.std.to_dict(), "A": self.A, "b": self.b}

    def _set_state(self, st):
        super()._set_state(st)
        self.std = Standardizer.from_dict(st["standardizer"])
        if st["A"] is not None:
            if not self.std.fitted:
                raise ValueError("state A is set but the standardizer is not fitted")
            k, d = len(self.grid), self.std.mean.size + 1
            self.A, self.b = state_array("A", st["A"], (k, d, d)), state_array("b", st["b"], (k, d))


BANDITS: dict[str, type[GridBandit]] = {c.name: c for c in (EpsilonGreedy, UCB1, GaussianThompson, LinUCB)}
__all__ = ["BANDITS", "EpsilonGreedy", "GaussianThompson", "GridBandit", "LinUCB", "UCB1"]
