"""The runtime of the paper's three-MPC cascade: memory between control steps, the two rates, the
compiled control steps and their failure handling.

The problems are formulated in :mod:`impc_gym.controllers.formulation` and solved by
:mod:`impc_gym.controllers.solver`; :mod:`impc_gym.controllers.reference` swaps in IPOPT on the very
same problems. ``benchmarks/bench.py`` measures both.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from impc_gym.codegen import NumericFunction, compiled, evaluation_mode
from impc_gym.controllers.base import EstimatingIMPC, all_finite
from impc_gym.controllers.formulation import CascadeProblems
from impc_gym.controllers.observer import initial_estimate
from impc_gym.controllers.settings import AttitudeResponse, MPCSettings
from impc_gym.controllers.solver import NewtonSolver
from impc_gym.plant import QuadrotorParams


class CascadeMPC(EstimatingIMPC):
    """Standard MPC (``q_i = 0``) or IMPC (``q_i > 0``) as the paper's three-MPC cascade.

    Two rates: the position and altitude MPCs are solved every ``dt`` and their first moves held; the
    attitude MPC and the mixer run every ``control_dt``. Everything symbolic (the packed inputs'
    unpacking, the feed-forward, the bounds, the residuals, the observer, the mixer) is built once
    per :class:`MPCSettings` structure and compiled to C; ``t_o``, ``alpha``, ``q_i`` and the attitude
    response are run-time parameters, so setting :attr:`t_o` between or during flights rebuilds
    nothing. Each sub-problem is solved by a :class:`~impc_gym.controllers.solver.NewtonSolver`
    (:class:`~impc_gym.controllers.reference.ReferenceCascadeMPC` swaps in IPOPT and changes nothing
    else).

    With ``settings.attitude_model == "identified"`` and no ``settings.attitude_response``, the
    response the position MPC plans with is identified from this controller's own attitude loop when
    it is built (:func:`~impc_gym.controllers.identification.identified_response`, once per process
    and inner-loop settings).

    A non-finite solution is a failure: the previous input (or the previous held outer moves) is kept
    and ``stats.failures`` counts it. A finite solution whose last step exceeds ``convergence_tol`` is
    feasible and applied; ``stats.unconverged`` counts it.
    """

    _cache: dict = {}
    builds = 0
    """How many compiled cascades this process has built (changing ``t_o`` must not add any)."""

    def __init__(self, params: QuadrotorParams | None = None, settings: MPCSettings | None = None):
        params = params or QuadrotorParams()
        settings = settings or MPCSettings()
        super().__init__(params, settings.control_dt)
        self.settings = settings
        self.problems = CascadeProblems(params, settings)
        self.name = "impc" if settings.q_i > 0 else "mpc"
        self._t_o = settings.t_o
        self._alpha = settings.alpha
        self._q_i = settings.q_i
        self.outer_every = round(settings.dt / settings.control_dt)
        self.solvers = self._make_solvers()
        self._steps: dict[str, NumericFunction] = {}
        self._outer_z = np.zeros(self.problems.outer_layout.size)
        self._inner_z = self._inner_buffer()
        self._shift_index = self._shift_order()
        self.attitude_response = self._attitude_response()
        self._reset_memory()

    def _attitude_response(self) -> AttitudeResponse:
        s = self.settings
        if s.attitude_response is not None:
            return s.attitude_response
        if s.attitude_model == "instant":
            return AttitudeResponse()  # unused by the instant model
        from impc_gym.controllers.identification import identified_response

        return identified_response(self.params, s).response

    @property
    def _functions(self) -> dict[str, NumericFunction]:
        """The compiled setups and mixer on their own (the IPOPT reference solves between them);
        compiled on first use, since the fast path has them inside its fused steps."""
        key = ("setups", self.params, self.settings.structure, evaluation_mode())
        if key not in CascadeMPC._cache:
            CascadeMPC._cache[key] = {name: compiled(fn) for name, fn in self.problems.step_functions.items()}
        return CascadeMPC._cache[key]

    def _make_solvers(self) -> dict:
        key = ("solvers", self.params, self.settings.structure, evaluation_mode())
        if key not in CascadeMPC._cache:
            s, pr = self.settings, self.problems
            outer = {"max_iterations": s.outer_iterations, "step_tol": s.step_tol, "qp_iterations": s.qp_iterations}

            def newton(n: int) -> dict:
                # Up to three decisions the exact Hessian is cheap: Newton throughout. Beyond, its
                # second-order terms cost six times a Gauss-Newton iteration (optionally only after
                # ``newton_after`` of them).
                return {"exact_hessian": True} if n <= 3 else {"exact_hessian": False, "newton_after": s.newton_after}

            CascadeMPC._cache[key] = {
                "position": NewtonSolver(pr.position, **newton(pr.n_dec["position"]), **outer),
                "altitude": NewtonSolver(pr.altitude, **newton(pr.n_dec["altitude"]), **outer),
                "attitude": NewtonSolver(pr.attitude, s.attitude_iterations, exact_hessian=False),
            }
        return CascadeMPC._cache[key]

    def reset(self, target, u0=None) -> None:
        super().reset(target, u0)
        self._outer_table, self._inner_table = self.problems.tables(target)
        self._reset_memory()

    def _reset_memory(self) -> None:
        self._warm_outer = np.zeros(self.problems.n_dec["position"] + self.problems.n_dec["altitude"])
        self._warm_attitude = np.zeros(self.problems.n_dec["attitude"])
        self._held = np.zeros(3)  # roll, pitch and collective corrections of the outer MPCs' first moves
        self._estimate = initial_estimate()
        self._x_prev = np.zeros(12)
        self._calls = 0

    def _fused_step(self, which: str) -> NumericFunction:
        """The outer or the inner control step as one compiled function: setups, solver (with its
        early stop) and mixer in C, so a control step costs one call from Python. Each is compiled on
        first use (identifying the attitude response needs the inner step only)."""
        # Looked up per control step: the instance's own dict spares hashing the settings and params.
        if which in self._steps:
            return self._steps[which]
        key = ("fused", which, self.params, self.settings.structure, evaluation_mode())
        if key not in CascadeMPC._cache:
            pr, fn, solvers = self.problems, self.problems.step_functions, self.solvers
            if which == "outer":
                n_pos, n_alt = pr.n_dec["position"], pr.n_dec["altitude"]
                z, warm = ca.MX.sym("z", pr.outer_layout.size), ca.MX.sym("warm", n_pos + n_alt)
                par, lo, hi = fn["position_setup"](z)
                d_pos, step_pos, _ = solvers["position"].function(warm[:n_pos], par, lo, hi)
                par, lo, hi = fn["altitude_setup"](z, d_pos)
                d_alt, step_alt, _ = solvers["altitude"].function(warm[n_pos:], par, lo, hi)
                step = ca.Function("cascade_outer_step", [z, warm], [ca.vertcat(d_pos, d_alt), ca.fmax(step_pos, step_alt)])
            else:
                z, warm = ca.MX.sym("z", pr.inner_layout.size), ca.MX.sym("warm", pr.n_dec["attitude"])
                par, lo, hi, collective, feedforward, estimate = fn["inner_setup"](z)
                d_att, last_step, _ = solvers["attitude"].function(warm, par, lo, hi)
                u = fn["mix"](z[pr.inner_layout.slices["u_prev"]], collective, feedforward + d_att[:3])
                step = ca.Function("cascade_inner_step", [z, warm], [u, d_att, last_step, estimate])
            CascadeMPC._cache[key] = compiled(step)
            CascadeMPC.builds += which == "outer"
        self._steps[which] = CascadeMPC._cache[key]
        return self._steps[which]

    def _inner_buffer(self) -> np.ndarray:
        """Where the packed inner input is written: straight into the compiled step's input."""
        return self._fused_step("inner").inputs[0]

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
        """The index that shifts the outer decisions one outer step: one fancy index per solve, 0.1 us
        where stacking the blocks took 8 us."""
        pr = self.problems
        n_pos = pr.n_dec["position"]
        last = len(pr.block_of) - 1
        later = np.array([pr.block_of[min(start + 1, last)] for start in pr.block_start])
        return np.concatenate([np.stack([2 * later, 2 * later + 1], axis=1).ravel(), n_pos + later])

    def _solve_inner(self, z: np.ndarray) -> tuple[np.ndarray, ...]:
        """Observer, attitude problem and mixer; returns input, decisions, last step, estimate."""
        step_fn = self._fused_step("inner")
        if z is not step_fn.inputs[0]:
            step_fn.inputs[0][:] = z
        step_fn.inputs[1][:] = self._warm_attitude
        u, d_att, step, estimate = step_fn.evaluate()
        return u.copy(), d_att.copy(), float(step[0]), estimate.copy()

    def compute(self, t: float, x: np.ndarray) -> np.ndarray:
        if self._calls % self.outer_every == 0:
            self.solve_outer(t, x)
        return self.compute_inner(t, x)

    def solve_outer(self, t: float, x: np.ndarray) -> None:
        """Solve the position and altitude MPCs from state ``x`` at flight time ``t`` and hold their
        first moves (the estimate is the previous control step's: the observer runs with the attitude MPC)."""
        pr = self.problems
        pr.outer_inputs(self._outer_z, t, x, self.u_prev, self._outer_table, self._t_o, self._alpha, self._q_i,
                        self._estimate, self.attitude_response.as_tuple())
        decisions, step = self._solve_outer(self._outer_z)
        if all_finite(decisions):
            self._warm_outer = decisions
            self._held = np.array([decisions[0], decisions[1], decisions[pr.n_dec["position"]]])
            self.stats.unconverged += int(step > self.settings.convergence_tol)
        else:
            self.stats.failures += 1
            self._warm_outer = np.zeros_like(self._warm_outer)

    def compute_inner(self, t: float, x: np.ndarray, held: np.ndarray | None = None) -> np.ndarray:
        """One step of the observer, attitude MPC and mixer with the held outer moves (or ``held``:
        roll and pitch corrections on the feed-forward tilt, and collective correction)."""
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
