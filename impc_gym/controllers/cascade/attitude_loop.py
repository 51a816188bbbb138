"""The cascade's inner loop on its own: observer, attitude MPC and mixer under held outer moves.

The position and altitude MPCs hand the inner loop their first moves (a roll and pitch correction on
the feed-forward tilt, and a collective correction) and the inner loop realises them every
``control_dt``. Flown alone, with the moves held, it is what the attitude response is identified
from (:mod:`impc_gym.controllers.cascade.identification`); the whole cascade
(:class:`~impc_gym.controllers.cascade.controller.CascadeMPC`) is this loop with the outer MPCs on top.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from impc_gym.codegen import NumericFunction, compiled, evaluation_mode
from impc_gym.controllers.base import Controller, all_finite
from impc_gym.controllers.cascade.problem import CascadeProblems
from impc_gym.controllers.cascade.settings import MPCSettings
from impc_gym.controllers.observer import initial_estimate
from impc_gym.controllers.solver import NewtonSolver
from impc_gym.plant import QuadrotorParams


class AttitudeLoop(Controller):
    """Observer, attitude MPC and mixer of the cascade of ``settings``, flying held outer moves.

    The symbolic inner step (unpacking, observer, feed-forward, bounds, attitude problem, mixer) is
    built once per :class:`MPCSettings` structure and compiled to C as one function. A non-finite
    solution is a failure: the previous input is kept and ``stats.failures`` counts it; a finite one
    whose last step exceeds ``convergence_tol`` is applied and ``stats.unconverged`` counts it.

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
        self.solvers = self._make_solvers()
        self._steps: dict[str, NumericFunction] = {}
        self._inner_z = self._inner_buffer()
        self._reset_memory()

    def _make_solvers(self) -> dict:
        key = ("attitude solver", self.params, self.settings.structure, evaluation_mode())
        if key not in AttitudeLoop._cache:
            s, pr = self.settings, self.problems
            AttitudeLoop._cache[key] = {"attitude": NewtonSolver(pr.attitude, s.attitude_iterations, exact_hessian=False)}
        return AttitudeLoop._cache[key]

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
        if key not in AttitudeLoop._cache:
            AttitudeLoop._cache[key] = compiled(self._step_function(which))
        self._steps[which] = AttitudeLoop._cache[key]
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
        return ca.Function("cascade_inner_step", [z, warm], [u, d_att, last_step, estimate])

    def _inner_buffer(self) -> np.ndarray:
        """Where the packed inner input is written: straight into the compiled step's input."""
        return self._fused_step("inner").inputs[0]

    def _solve_inner(self, z: np.ndarray) -> tuple[np.ndarray, ...]:
        """Observer, attitude problem and mixer; returns input, decisions, last step, estimate."""
        step_fn = self._fused_step("inner")
        if z is not step_fn.inputs[0]:
            step_fn.inputs[0][:] = z
        step_fn.inputs[1][:] = self._warm_attitude
        u, d_att, step, estimate = step_fn.evaluate()
        return u.copy(), d_att.copy(), float(step[0]), estimate.copy()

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
        pr.inner_inputs(self._inner_z, t, x, self.u_prev, self._x_prev, self._estimate, float(self._calls > 0),
                        self._inner_table, self._held)
        self._calls += 1
        u, decisions, step, estimate = self._solve_inner(self._inner_z)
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
