"""The cascade's inner loop on its own: observer, attitude MPC and mixer under held outer moves.

The position and altitude MPCs hand the inner loop their first moves (a roll and pitch correction on
the feed-forward tilt, and a collective correction) and the inner loop realises them every
``control_dt``. Flown alone, with the moves held, it is what the attitude response is identified
from (:mod:`impc_gym.controllers.cascade.identification`); the whole cascade
(:class:`~impc_gym.controllers.cascade.controller.CascadeMPC`) is this loop with the outer MPCs on top.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import casadi as ca
import numpy as np

from impc_gym.controllers.base import Controller, all_finite, cached
from impc_gym.controllers.cascade.problem import CascadeProblems
from impc_gym.controllers.cascade.settings import MPCSettings
from impc_gym.controllers.observer import Transition, initial_estimate
from impc_gym.controllers.solver import NewtonSolver
from impc_gym.core.codegen import NumericFunction, compiled, evaluation_mode
from impc_gym.core.plant import QuadrotorParams

STALLED_COST = 1e6
"""Attitude cost beyond which a solve has stalled where the Euler-angle model is singular (it is then
solved again from other starts). Why 1e6: a prediction whose angles stay within half a turn of the
reference costs at most about 2e3 (18 stages, three axes, weights 1, errors up to pi), while one whose
pitch passes 90 degrees within the horizon has rates, and a cost, that grow without bound."""


class InnerSolve(NamedTuple):
    """One solve of the inner step (:meth:`AttitudeLoop._solve_inner`)."""

    u: np.ndarray
    """Rotor inputs."""
    decisions: np.ndarray
    """Attitude decisions: differentials relative to ``feedforward``."""
    step: float
    """The solver's last step, normalised input units."""
    estimate: np.ndarray
    """The observer's updated estimate."""
    cost: float
    """The attitude cost of ``decisions``."""
    lo: np.ndarray
    """Lower bounds of the decisions."""
    hi: np.ndarray
    """Upper bounds of the decisions."""


class AttitudeLoop(Controller):
    """Observer, attitude MPC and mixer of the cascade of ``settings``, flying held outer moves.

    The symbolic inner step (unpacking, observer, feed-forward, bounds, attitude problem, mixer) is
    built once per :class:`MPCSettings` structure and compiled to C as one function. A non-finite
    solution is a failure: the previous input is kept and ``stats.failures`` counts it; a finite one
    whose last step exceeds ``convergence_tol`` is applied and ``stats.unconverged`` counts it.

    A solve that stalled where the Euler-angle model is singular is solved again from other starts
    (:meth:`_safeguarded_solve`); a solve that did not stall is applied as it is.

    Args:
        params: the nominal quadrotor.
        settings: the cascade's settings (the inner loop reads its attitude MPC's, observer's and
            mixer's).
    """

    _cache: dict = {}
    """Compiled steps and solvers by settings structure, shared by every instance of the process."""

    def __init__(self, params: QuadrotorParams | None = None, settings: MPCSettings | None = None):
        params = params or QuadrotorParams()
        settings = settings or MPCSettings()
        super().__init__(params, settings.control_dt)
        self.settings = settings
        self.problems = CascadeProblems(params, settings)
        self._steps: dict[str, NumericFunction] = {}
        self._inner_z = self._inner_buffer()
        self._reset_memory()

    @property
    def solvers(self) -> dict:
        """The sub-problems' solvers by name, built on first use: a controller whose fused steps are
        cached on disk never formulates them."""
        if "_solvers" not in self.__dict__:
            self._solvers = self._make_solvers()
        return self._solvers

    def _make_solvers(self) -> dict:
        key = ("attitude solver", self.params, self.settings.structure, evaluation_mode())
        return cached(AttitudeLoop._cache, key, lambda: {
            "attitude": NewtonSolver(self.problems.attitude, self.settings.attitude_iterations, exact_hessian=False)})

    def reset(self, target, u0=None) -> None:
        super().reset(target, u0)
        self._inner_table = self.problems.inner_table(target)
        self._reset_memory()

    def _reset_memory(self) -> None:
        self._warm_attitude = np.zeros(self.problems.n_dec["attitude"])
        self._held = np.zeros(3)  # roll, pitch and collective corrections of the outer MPCs' first moves
        self._estimate = initial_estimate()
        self._x_prev = np.zeros(12)
        self._calls = 0

    def _fused_step(self, which: str) -> NumericFunction:
        """A control step (``"inner"`` here; the cascade adds ``"outer"``) as one compiled function:
        setups, solver (with its early stop) and mixer in C, so a control step costs one call from
        Python. Each is compiled on first use (identifying the attitude response needs the inner step
        only)."""
        # Looked up per control step: the instance's own dict spares hashing the settings and params.
        if which in self._steps:
            return self._steps[which]
        key = ("fused", which, self.params, self.settings.structure, evaluation_mode())
        self._steps[which] = cached(AttitudeLoop._cache, key, lambda: compiled(
            lambda: self._step_function(which), key=key[1:4], name=f"cascade_{which}_step",
            description=f"the cascade MPC's {which} control step"))
        return self._steps[which]

    def _step_function(self, which: str) -> ca.Function:
        """The symbolic inner step: observer and setup, attitude solve, mixer."""
        if which != "inner":
            raise ValueError(f"the attitude loop has an inner step only, not {which!r}")
        pr, fn = self.problems, self.problems.step_functions
        z, warm = ca.MX.sym("z", pr.inner_layout.size), ca.MX.sym("warm", pr.n_dec["attitude"])
        par, lo, hi, collective, feedforward, estimate = fn["inner_setup"](z)
        d_att, last_step, _ = self.solvers["attitude"].function(warm, par, lo, hi)
        u = fn["mix"](z[pr.inner_layout.slices["u_prev"]], collective, feedforward + d_att[:3])
        cost = pr.attitude.cost(d_att, par)
        return ca.Function("cascade_inner_step", [z, warm], [u, d_att, last_step, estimate, cost, lo, hi])

    def _inner_buffer(self) -> np.ndarray:
        """Where the packed inner input is written: straight into the compiled step's input."""
        return self._fused_step("inner").inputs[0]

    def _solve_inner(self, z: np.ndarray, warm: np.ndarray | None = None) -> InnerSolve:
        """Observer, attitude problem and mixer, from ``warm`` (the previous decisions when ``None``)."""
        step_fn = self._fused_step("inner")
        if z is not step_fn.inputs[0]:
            step_fn.inputs[0][:] = z
        step_fn.inputs[1][:] = self._warm_attitude if warm is None else warm
        u, d_att, step, estimate, cost, lo, hi = (a.copy() for a in step_fn.evaluate())
        return InnerSolve(u, d_att, float(step[0]), estimate, float(cost[0]), lo, hi)

    def _safeguarded_solve(self, z: np.ndarray, first: InnerSolve | None = None) -> InnerSolve:
        """:meth:`_solve_inner`; a solve that stalled where the Euler-angle model is singular
        (:data:`STALLED_COST`) is solved again from the feed-forward (zero decisions) and from each
        corner of the decisions' box, and the cheapest kept (``stats.restarts`` counts it).

        Why: the attitude MPC's one move is held over its horizon, so from a fast tilt rate near the
        tilt cone its prediction can pass 90 degrees of pitch; there the local solver stops on
        nothing (its steps vanish) and every later warm start inherits the stall, the inputs repeat
        and the vehicle tumbles. The cheapest start is where the rotors brake hardest, and a solve
        from it reaches sane costs again.

        Args:
            z: the packed inner input.
            first: the solve from the warm start, when it is already done (a batch of flights).
        """
        solve = self._solve_inner(z) if first is None else first
        if solve.cost < STALLED_COST:
            return solve
        self.stats.restarts += 1
        corners = itertools.product(*zip(solve.lo, solve.hi))
        for start in (np.zeros_like(solve.decisions), *(np.array(corner) for corner in corners)):
            other = self._solve_inner(z, start)
            if other.cost < solve.cost:
                solve = other
        return solve

    def compute(self, t: float, x: np.ndarray) -> np.ndarray:
        return self.compute_inner(t, x)

    def compute_inner(self, t: float, x: np.ndarray, held: np.ndarray | None = None) -> np.ndarray:
        """One step of the observer, attitude MPC and mixer with the held outer moves (or ``held``:
        roll and pitch corrections on the feed-forward tilt, and collective correction).

        Args:
            t: flight time, s.
            x: measured state.
            held: new outer moves to hold from now on; ``None`` keeps the held ones.
        """
        pr = self.problems
        if held is not None:
            self._held = np.asarray(held, float)
        pr.inner_inputs(self._inner_z, t, Transition(x, self._x_prev, self.u_prev), self._estimate,
                        float(self._calls > 0), self._inner_table, self._held)
        self._calls += 1
        solve = self._safeguarded_solve(self._inner_z)
        u, decisions, step, estimate = solve.u, solve.decisions, solve.step, solve.estimate
        self.stats.steps += 1
        if all_finite(u, decisions, estimate):
            self.u_prev = u
            self._warm_attitude = decisions
            self._estimate = estimate
            self.stats.unconverged += int(step > self.settings.convergence_tol)
        else:
            self.stats.failures += 1
            self._warm_attitude = np.zeros_like(self._warm_attitude)
        self._x_prev = np.array(x, float)
        return self.u_prev.copy()
