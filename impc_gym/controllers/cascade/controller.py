"""The runtime of the paper's three-MPC cascade: memory between control steps, the two rates, the
compiled control steps and their failure handling.

The problems are formulated in :mod:`impc_gym.controllers.cascade.problem` and solved by
:mod:`impc_gym.controllers.solver`; the inner loop (observer, attitude MPC, mixer) is
:class:`~impc_gym.controllers.cascade.attitude_loop.AttitudeLoop`, which this class extends with the
position and altitude MPCs; :mod:`impc_gym.controllers.cascade.ipopt_reference` swaps in IPOPT on the
very same problems. ``benchmarks/bench.py`` measures both.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from impc_gym.controllers.base import EstimatingIMPC, all_finite, cached
from impc_gym.controllers.cascade.attitude_loop import AttitudeLoop
from impc_gym.controllers.cascade.identification import attitude_response
from impc_gym.controllers.cascade.problem import RUNTIME_FIELDS
from impc_gym.controllers.cascade.settings import AttitudeResponse, MPCSettings
from impc_gym.controllers.impc import ImpcTerm
from impc_gym.controllers.solver import NewtonSolver
from impc_gym.core.codegen import NumericFunction, compiled, evaluation_mode
from impc_gym.core.plant import QuadrotorParams


class CascadeMPC(AttitudeLoop, EstimatingIMPC):
    """Standard MPC (``q_i = 0``) or IMPC (``q_i > 0``) as the paper's three-MPC cascade.

    Two rates: the position and altitude MPCs are solved every ``dt`` and their first moves held; the
    attitude MPC and the mixer (the :class:`AttitudeLoop` this class extends) run every ``control_dt``.
    Everything symbolic (the packed inputs' unpacking, the feed-forward, the bounds, the residuals,
    the observer, the mixer) is built once per :class:`MPCSettings` structure and compiled to C;
    ``t_o``, ``alpha``, ``q_i`` and the attitude response are run-time parameters, so setting
    :attr:`t_o` between or during flights rebuilds nothing. Each sub-problem is solved by a
    :class:`~impc_gym.controllers.solver.NewtonSolver`
    (:class:`~impc_gym.controllers.cascade.ipopt_reference.ReferenceCascadeMPC` swaps in IPOPT and
    changes nothing else).

    With ``settings.attitude_model == "identified"`` and no ``settings.attitude_response``, the
    response the position MPC plans with is identified from this controller's own attitude loop when
    it is built (:func:`~impc_gym.controllers.cascade.identification.identified_response`, once per
    process and inner-loop settings).

    A non-finite solution is a failure: the previous input (or the previous held outer moves) is kept
    and ``stats.failures`` counts it. A finite solution whose last step exceeds ``convergence_tol`` is
    feasible and applied; ``stats.unconverged`` counts it.

    Args:
        params: the nominal quadrotor.
        settings: the cascade's settings (:class:`MPCSettings` defaults when ``None``).
    """

    builds = 0
    """How many compiled cascades this process has built (changing ``t_o`` must not add any)."""

    def __init__(self, params: QuadrotorParams | None = None, settings: MPCSettings | None = None):
        super().__init__(params, settings)
        settings = self.settings
        self.name = "impc" if settings.q_i > 0 else "mpc"
        self._t_o = settings.t_o
        self._alpha = settings.alpha
        self._q_i = settings.q_i
        self.outer_every = round(settings.dt / settings.control_dt)
        self._outer_z = np.zeros(self.problems.outer_layout.size)
        self._shift_index = self._shift_order()
        self.attitude_response = self._attitude_response()

    def _attitude_response(self) -> AttitudeResponse:
        s = self.settings
        if s.attitude_response is not None:
            return s.attitude_response
        if s.attitude_model == "instant":
            return AttitudeResponse()  # unused by the instant model
        return attitude_response(self.params, s)

    @property
    def _functions(self) -> dict[str, NumericFunction]:
        """The compiled setups and mixer on their own (the IPOPT reference solves between them);
        compiled on first use, since the fast path has them inside its fused steps."""
        key = ("setups", self.params, self.settings.structure, evaluation_mode())
        return cached(CascadeMPC._cache, key, lambda: {
            name: compiled(lambda name=name: self.problems.step_functions[name], key=key[1:3], name=name,
                           description=f"the cascade's {name}")
            for name in ("position_setup", "altitude_setup", "inner_setup", "mix")})

    def _make_solvers(self) -> dict:
        s, pr = self.settings, self.problems

        def build() -> dict:
            outer = {"max_iterations": s.outer_iterations, "step_tol": s.step_tol, "qp_iterations": s.qp_iterations,
                     "capacity": s.structure.outer_iterations}

            def newton(n: int) -> dict:
                # Up to three decisions the exact Hessian is cheap: Newton throughout. Beyond, its
                # second-order terms cost six times a Gauss-Newton iteration (the reason for the
                # threshold; optionally Newton only after ``newton_after`` of them).
                return {"exact_hessian": True} if n <= 3 else {"exact_hessian": False, "newton_after": s.newton_after}

            return {
                "position": NewtonSolver(pr.position, **newton(pr.n_dec["position"]), **outer),
                "altitude": NewtonSolver(pr.altitude, **newton(pr.n_dec["altitude"]), **outer),
            }

        key = ("outer solvers", self.params, self.settings.structure, evaluation_mode())
        return {**cached(CascadeMPC._cache, key, build), **super()._make_solvers()}

    def reset(self, target, u0=None) -> None:
        super().reset(target, u0)
        self._outer_table = self.problems.outer_table(target)

    def _reset_memory(self) -> None:
        super()._reset_memory()
        self._warm_outer = np.zeros(self.problems.n_dec["position"] + self.problems.n_dec["altitude"])

    def _step_function(self, which: str) -> ca.Function:
        """The symbolic outer step (position then altitude setup and solve), or the inner loop's."""
        if which != "outer":
            return super()._step_function(which)
        pr, fn, solvers = self.problems, self.problems.step_functions, self.solvers
        n_pos, n_alt = pr.n_dec["position"], pr.n_dec["altitude"]
        z, warm = ca.MX.sym("z", pr.outer_layout.size), ca.MX.sym("warm", n_pos + n_alt)
        cap = z[pr.outer_layout.slices["tuning"]][RUNTIME_FIELDS.index("outer_iterations")]
        par, lo, hi = fn["position_setup"](z)
        d_pos, step_pos, _ = solvers["position"].function(warm[:n_pos], par, lo, hi, cap)
        par, lo, hi = fn["altitude_setup"](z, d_pos)
        d_alt, step_alt, _ = solvers["altitude"].function(warm[n_pos:], par, lo, hi, cap)
        CascadeMPC.builds += 1
        return ca.Function("cascade_outer_step", [z, warm], [ca.vertcat(d_pos, d_alt), ca.fmax(step_pos, step_alt)])

    def _solve_outer(self, z: np.ndarray) -> tuple[np.ndarray, float]:
        """Position then altitude problem; returns their decisions and the larger last step."""
        step_fn = self._fused_step("outer")
        step_fn.inputs[0][:] = z
        step_fn.inputs[1][:] = self._shifted_warm_start()
        decisions, step = step_fn.evaluate()
        return decisions.copy(), float(step[0])

    def _shifted_warm_start(self) -> np.ndarray:
        """The previous outer decisions one outer step later: where the new solve starts, since a
        step later each block of the new plan starts where the old plan had the move in force one
        step on (the next move with the paper's blocking, the last one repeated)."""
        return self._warm_outer[self._shift_index]

    def _shift_order(self) -> np.ndarray:
        """The index that shifts the outer decisions one outer step: one fancy index per solve, much
        cheaper than stacking the blocks anew."""
        pr = self.problems
        n_pos = pr.n_dec["position"]
        last = len(pr.block_of) - 1
        later = np.array([pr.block_of[min(start + 1, last)] for start in pr.block_start])
        return np.concatenate([np.stack([2 * later, 2 * later + 1], axis=1).ravel(), n_pos + later])

    def prepare(self) -> None:
        self._fused_step("outer")
        self._fused_step("inner")

    def compute(self, t: float, x: np.ndarray) -> np.ndarray:
        if self._calls % self.outer_every == 0:
            self.solve_outer(t, x)
        return self.compute_inner(t, x)

    def solve_outer(self, t: float, x: np.ndarray) -> None:
        """Solve the position and altitude MPCs from state ``x`` at flight time ``t`` and hold their
        first moves (the estimate is the previous control step's: the observer runs with the attitude MPC).

        Args:
            t: flight time, s.
            x: measured state.
        """
        pr = self.problems
        pr.outer_inputs(self._outer_z, t, x, self.u_prev, self._outer_table, ImpcTerm(self._t_o, self._alpha, self._q_i),
                        self._estimate, self.attitude_response.as_tuple())
        decisions, step = self._solve_outer(self._outer_z)
        if all_finite(decisions):
            self._warm_outer = decisions
            self._held = np.array([decisions[0], decisions[1], decisions[pr.n_dec["position"]]])
            self.stats.unconverged += int(step > self.settings.convergence_tol)
        else:
            self.stats.failures += 1
            self._warm_outer = np.zeros_like(self._warm_outer)
