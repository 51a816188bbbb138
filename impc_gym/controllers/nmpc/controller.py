"""The runtime of the full-state NMPC and its IMPC: one problem over the four rotor inputs, solved every
control step by real-time iteration.

Real-time iteration (as acados' RTI): each control step makes Gauss-Newton iterations on the problem
of :mod:`impc_gym.controllers.nmpc.problem`, from the previous step's solution shifted by one control
period: one, and more (at most ``NMPCSettings.iterations``) while a step exceeds
``NMPCSettings.step_tol``. One iteration a step tracks the moving optimum rather than reaching it, and
lags it most in a flight's transient, where the steps are large: there the extra iterations go. Each
iteration's QP (bounds only, with the condensed Hessian of :func:`condensed_gauss_newton_model`) is
solved exactly, by DAQP or the project's active-set method (``NMPCSettings.qp_solver``), started where
the step's previous QP ended; its step is taken in full when it passes Armijo's test on the cost, else
shortened (the cascade solver's backtracking). The observer, the problem's setup and the Gauss-Newton
model are one generated C function and the cost another (:mod:`impc_gym.core.codegen`); the project's QP is
a third, with the cost of its full step.
:class:`~impc_gym.controllers.nmpc.ipopt_reference.ReferenceNMPC` solves each step's problem by IPOPT
to convergence, warm-started from the same shifted solution; ``benchmarks/bench_nmpc.py`` compares the
two closed loops.
"""

from __future__ import annotations

import casadi as ca
import daqp
import numpy as np

from impc_gym.controllers.base import EstimatingIMPC, all_finite, cached
from impc_gym.controllers.impc import ImpcTerm
from impc_gym.controllers.nmpc.problem import TRACKED, NMPCProblem
from impc_gym.controllers.nmpc.settings import NMPCSettings
from impc_gym.controllers.observer import Transition, initial_estimate
from impc_gym.controllers.solver import ARMIJO, LINE_SEARCH, active_set_box_qp
from impc_gym.core.codegen import NumericFunction, compiled, evaluation_mode
from impc_gym.core.plant import INPUT_SIZE, STATE_SIZE, QuadrotorParams


def condensed_gauss_newton_model(problem: NMPCProblem) -> ca.Function:
    """The Gauss-Newton model of the NMPC at the inputs ``d``: ``(d, p) -> (hessian, gradient)`` of
    ``|r(d, p)|^2 / 2``, the condensed QP's data, built stage by stage.

    The input residuals are linear in the inputs and each state's residuals depend on that state
    alone: with ``C_k`` the Jacobian of the residuals of ``x_(k+1)`` and ``r_k`` their values, the
    state part of the Hessian is ``sum_k G_k' C_k' C_k G_k``, ``G_k = dx_(k+1)/dd`` the states'
    sensitivities (causal: ``G_k`` has ``4 (k+1)`` nonzero columns, ``G_k = [A_k G_(k-1), B_k]`` from
    each stage's Jacobians ``A_k``, ``B_k``). Its block row ``k`` left of the diagonal is ``B_k' M_k``,
    by the backward (adjoint) recursion ``M_k = C_k' C_k G_k + A_(k+1)' M_(k+1)`` restricted to
    ``G_k``'s columns, and the gradient's block ``k`` is ``B_k' l_k``, ``l_k = C_k' r_k + A_(k+1)'
    l_(k+1)``; the upper triangle is the mirror of the lower.

    Why so: forming the ``4 (k+1)``-square products ``(C_k G_k)' (C_k G_k)`` and adding them into the
    Hessian took about half of a control step. The recursions work on one input's ``12 x 4`` column
    block at a time, by two small generated kernels mapped over the blocks (a loop in the C, on the
    stages' sparse Jacobians), several times cheaper, and cheaper than the same products as sparse
    matrix operations of the whole blocks. Every stage is a call of one small generated function:
    the C stays small where differentiating the whole rollout symbolically generated more code than
    the compiler could digest.
    """
    n, nd = problem.s.horizon, problem.n_dec
    n_par = problem.problem.residual.size1_in(1)
    x, u = ca.SX.sym("x", STATE_SIZE), ca.SX.sym("u", INPUT_SIZE)
    force, mass_scale = ca.SX.sym("force", 3), ca.SX.sym("mass_scale")
    x_next = problem.stage_model(x, u, force, mass_scale)
    a_x, b_x = ca.jacobian(x_next, x), ca.jacobian(x_next, u)
    linear = ca.Function("nmpc_stage_linear", [x, u, force, mass_scale], [x_next, a_x, b_x], {"cse": True})
    d_s, par_s = ca.SX.sym("d", nd), ca.SX.sym("p", n_par)
    inputs = ca.Function("nmpc_input_residuals", [d_s, par_s], [problem.input_residuals(d_s, par_s)])
    # The input residuals are linear in d: their Jacobian holds the run-time weights alone. Its product
    # with itself is formed in the MX graph, where sqrt(r) sqrt(r) is rounded as a product (an SX
    # product simplifies it to r): the numbers of a library with the weights compiled in, to the bit.
    input_jacobian = ca.Function("nmpc_input_jacobian", [par_s],
                                 [ca.jacobian(problem.input_residuals(d_s, par_s), d_s)])
    references = ca.Function("nmpc_tracked", [par_s], [ca.horzcat(*problem.weights(par_s)),
                                                       ca.horzcat(*problem.tracked_references(par_s))])
    w_s, ref_s = ca.SX.sym("w", len(TRACKED)), ca.SX.sym("ref", len(TRACKED))
    cone_s, inverse_unit_s = ca.SX.sym("max_tilt"), ca.SX.sym("inverse_unit")
    state_residuals = problem.tracked_residuals(x, w_s, ref_s, cone_s)
    rows = problem.tracked_jacobian(x, w_s, ref_s, cone_s, inverse_unit_s)
    curvature_x = rows.T @ rows
    state_model = ca.Function("nmpc_state_model", [x, w_s, ref_s, cone_s, inverse_unit_s],
                              [curvature_x, rows.T @ state_residuals], {"cse": True})
    # The kernels on one input's column block: G -> A G (forward), and (C'C, A_next, B, G, M_next) ->
    # (M, B' M) (backward), on the stages' sparsity.
    a_s, b_s = ca.SX.sym("a", a_x.sparsity()), ca.SX.sym("b", b_x.sparsity())
    q_s = ca.SX.sym("q", curvature_x.sparsity())
    g_s, m_s = ca.SX.sym("g", STATE_SIZE, INPUT_SIZE), ca.SX.sym("m", STATE_SIZE, INPUT_SIZE)
    forward = ca.Function("nmpc_sensitivity_block", [a_s, g_s], [a_s @ g_s], {"cse": True})
    m_new = q_s @ g_s + a_s.T @ m_s
    backward = ca.Function("nmpc_hessian_block", [q_s, a_s, b_s, g_s, m_s], [m_new, b_s.T @ m_new], {"cse": True})

    d, par = ca.MX.sym("d", nd), ca.MX.sym("p", n_par)
    weights, refs = references(par)
    max_tilt = problem.max_tilt(par)
    inverse_unit = problem.inverse_unit(max_tilt)  # in the MX graph, where CasADi keeps it a reciprocal
    state, sensitivity = par[0:STATE_SIZE], None
    stages = []  # (A_k, B_k, G_k, C_k' C_k, C_k' r_k)
    for k in range(n):
        state, a, b = linear(state, d[4 * k:4 * k + 4], par[16:19], par[19])
        sensitivity = b if sensitivity is None else ca.horzcat(forward.map(k, [True, False], [False])(a, sensitivity), b)
        stages.append((a, b, sensitivity, *state_model(state, weights[:, k], refs[:, k], max_tilt, inverse_unit)))
    block_rows, gradient = [None] * n, [None] * n
    m = adjoint = None
    for k in reversed(range(n)):
        _, b, sensitivity, curvature, slope = stages[k]
        size = 4 * (k + 1)
        if m is None:  # the last stage: no later stage to propagate
            a_next, m, adjoint = ca.MX(a_x.sparsity(), 0), ca.MX.zeros(STATE_SIZE, size), slope
        else:
            a_next = stages[k + 1][0]
            m, adjoint = m[:, :size], slope + ca.mtimes(a_next.T, adjoint)
        m, row = backward.map(k + 1, [True, True, True, False, False], [False, False])(curvature, a_next, b,
                                                                                      sensitivity, m)
        block_rows[k] = ca.horzcat(row, ca.MX(INPUT_SIZE, nd - size))
        gradient[k] = ca.mtimes(b.T, adjoint)
    lower = ca.tril(ca.vertcat(*block_rows))
    jacobian = input_jacobian(par)
    hess = ca.mtimes(jacobian.T, jacobian) + lower + ca.tril(lower, False).T
    grad = ca.mtimes(jacobian.T, inputs(d, par)) + ca.vertcat(*gradient)
    return ca.Function("nmpc_gauss_newton_model", [d, par], [ca.densify(hess), grad])


class NMPC(EstimatingIMPC):
    """Full-state NMPC (``q_i = 0``, name ``"nmpc"``) or its IMPC (``q_i > 0``, ``"nmpc-impc"``).

    ``t_o``, ``alpha``, ``q_i``, the weights and the tilt cone are run-time parameters of the compiled
    step: setting :attr:`t_o` between or during flights rebuilds nothing, and NMPCs of any weights share
    one library. A non-finite step is a failure: the previous plan's next input (shifted) is applied
    inside the rate limits, the warm start is reset to hover, and ``stats.failures`` counts it. The
    applied input is always clipped into the rate-limited box.
    """

    _cache: dict = {}
    builds = 0
    """How many compiled steps this process has built (changing ``t_o`` must not add any)."""

    def __init__(self, params: QuadrotorParams | None = None, settings: NMPCSettings | None = None):
        params = params or QuadrotorParams()
        settings = settings or NMPCSettings()
        super().__init__(params, settings.control_dt)
        self.settings = settings
        self.problem = NMPCProblem(params, settings)
        self.name = "nmpc-impc" if settings.q_i > 0 else "nmpc"
        self._t_o, self._alpha, self._q_i = settings.t_o, settings.alpha, settings.q_i
        self._z = np.zeros(self.problem.layout.size)
        self._table = None
        # The compiled functions, looked up once per instance: building and hashing the process-wide
        # cache's key at every step cost a sizeable share of a step.
        self._key = (self.params, settings.structure, evaluation_mode())
        self._own: dict[str, object] = {}
        self._reset_memory()

    def reset(self, target, u0=None) -> None:
        super().reset(target, u0)
        self._table = self.problem.table(target)
        self._reset_memory()

    def _reset_memory(self) -> None:
        self._plan = np.tile(self.u_prev / self.problem.unit, self.settings.horizon)
        self._estimate = initial_estimate()
        self._x_prev = np.zeros(12)
        self._calls = 0
        self.restarts = 0  # control steps whose warm start was the feed-forward plan (see _warm_start)
        self._qp_unfinished = False
        self.qp_fallbacks = 0  # QPs DAQP left unsolved, solved by the project's method (see _qp_step)

    @property
    def plan(self) -> np.ndarray:
        """The last solution: the planned inputs (rad^2/s^2), one row per stage."""
        return self._plan.reshape(self.settings.horizon, 4) * self.problem.unit

    def _functions(self) -> tuple[NumericFunction, NumericFunction]:
        """The compiled pieces of an iteration: ``(z, d) -> (hessian, gradient, lo - d, hi - d, estimate,
        parameter, cost)`` (observer, setup and the Gauss-Newton model), and the cost ``(d, parameter)
        -> |r|^2`` (the QP's full step and the line search's shorter ones)."""
        def build() -> tuple[NumericFunction, NumericFunction]:
            NMPC.builds += 1
            return (compiled(self._model_function, key=self._key[:2], name="nmpc_model",
                             description="the NMPC's setup and Gauss-Newton model"),
                    compiled(self._cost_function, key=self._key[:2], name="nmpc_cost", description="the NMPC's cost"))

        return cached(self._own, "rti", lambda: cached(NMPC._cache, ("rti", *self._key), build))

    def _model_function(self) -> ca.Function:
        pr = self.problem
        z, d = ca.MX.sym("z", pr.layout.size), ca.MX.sym("d", pr.n_dec)
        par, lo, hi, estimate = self._setup_function()(z)
        hess, grad = condensed_gauss_newton_model(pr)(d, par)
        cost_fn = self._cost_function()
        return ca.Function("nmpc_model", [z, d], [hess, grad, lo - d, hi - d, estimate, par, cost_fn(d, par)])

    def _cost_function(self) -> ca.Function:
        pr = self.problem
        n_par = pr.problem.residual.size1_in(1)
        d_s, par_s = ca.SX.sym("d", pr.n_dec), ca.SX.sym("p", n_par)
        return ca.Function("nmpc_cost", [d_s, par_s], [pr.problem.cost(d_s, par_s)], {"cse": True})

    def _active_set_qp(self) -> NumericFunction:
        """The project's box QP with the cost of its full step, ``(hessian, gradient, lo - d, hi - d,
        s0, d, parameter) -> (step, iterations, optimal, cost at d + step)``: one generated function.
        Built on first use (with ``qp_solver="daqp"`` only for a QP DAQP did not solve). The model and
        the QP are separate calls rather than one fused function, which ran slower
        (``docs/controllers.md``, Full-state NMPC)."""
        return cached(self._own, "qp", lambda: cached(NMPC._cache, ("qp", *self._key), lambda: compiled(
            self._qp_step_function, key=self._key[:2], name="nmpc_qp_step", description="the NMPC's box QP")))

    def _qp_step_function(self) -> ca.Function:
        pr = self.problem
        cost_fn = self._cost_function()
        qp = active_set_box_qp(pr.n_dec, self.settings.qp_iterations)
        qp_in = [ca.MX.sym(qp.name_in(i), qp.sparsity_in(i)) for i in range(qp.n_in())]
        d, par = ca.MX.sym("d", pr.n_dec), ca.MX.sym("p", cost_fn.size1_in(1))
        step, count, optimal = qp(*qp_in)
        return ca.Function("nmpc_qp_step", [*qp_in, d, par], [step, count, optimal, cost_fn(d + step, par)])

    def _qp_step(self, hess, grad, lo, hi, start, plan, par) -> tuple[np.ndarray, bool, float]:
        """The minimiser of the Gauss-Newton model over the inputs' box, from ``start`` (the part of the
        last step the line search cut off, whose bounds it found): ``(step, solved, cost at plan +
        step)``. A QP DAQP leaves unsolved (its exit flag below 1) is solved by the project's method
        and counted in :attr:`qp_fallbacks`."""
        if self.settings.qp_solver == "daqp":
            n = plan.size
            step, _, flag, _ = daqp.solve(hess.reshape(n, n), grad, np.zeros((0, n)), hi, lo,
                                          primal_start=np.clip(start, lo, hi))
            if flag >= 1:
                cost = self._functions()[1]
                cost.inputs[0][:] = plan + step
                cost.inputs[1][:] = par
                return step, True, float(cost.evaluate()[0][0])
            self.qp_fallbacks += 1
        qp = self._active_set_qp()
        for buffer, value_in in zip(qp.inputs, (hess, grad, lo, hi, start, plan, par)):
            buffer[:] = value_in
        step, _, optimal, full = qp.evaluate()
        return step.copy(), bool(optimal[0] != 0), float(full[0])

    def _setup_function(self) -> ca.Function:
        z = ca.SX.sym("z", self.problem.layout.size)
        return ca.Function("nmpc_setup", [z], [*self.problem.setup(z)])

    def _solve(self, z: np.ndarray, warm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The new plan (normalised inputs) after ``settings.iterations`` Gauss-Newton iterations from
        ``warm`` (fewer once a step is below ``settings.step_tol``), and the updated estimate."""
        s = self.settings
        model, cost = self._functions()
        plan, rest = warm, np.zeros_like(warm)
        model.inputs[0][:] = z
        for _ in range(s.iterations):
            model.inputs[1][:] = plan
            hess, grad, lo, hi, estimate, par, value = model.evaluate()
            # The QP starts where the last one ended (the part of its step the line search cut off):
            # on the bounds it found, which a shortened step leaves. From the plan itself, the first
            # step's later iterations rebuilt their working sets, dozens of factorisations each.
            step, solved, full = self._qp_step(hess, grad, lo, hi, rest, plan, par)
            self._qp_unfinished = not solved
            self.stats.unconverged += int(self._qp_unfinished)
            slope = 2 * float(grad @ step)
            accepted = full <= value[0] + ARMIJO * slope
            length = 1.0 if accepted else self._step_length(cost, plan, step, par, float(value[0]), slope)
            rest, delta = (1 - length) * step, length * step
            plan = plan + delta
            # "not >" also stops on NaN, which the caller rejects.
            if not np.abs(delta).max() > s.step_tol:
                break
        return plan, estimate.copy()

    @staticmethod
    def _step_length(cost: NumericFunction, plan, delta, par, value: float, slope: float) -> float:
        """The longest of the shortened :data:`~impc_gym.controllers.solver.LINE_SEARCH` lengths that
        passes Armijo's test on the cost (the shortest if none does; the full step, tested with the QP,
        has failed), as the cascade's solver: a full Gauss-Newton step from a poor start (a flight's
        first steps, a large disturbance) can overshoot into a worse plan (and crash the flight). The
        inputs' box is convex, so every shortened step stays inside it."""
        cost.inputs[1][:] = par
        for length in LINE_SEARCH[1:]:
            cost.inputs[0][:] = plan + length * delta
            if cost.evaluate()[0][0] <= value + ARMIJO * length * slope:
                return length
        return LINE_SEARCH[-1]

    def prepare(self) -> None:
        # The model and cost every step calls; the set-up alone and the project's QP are built on
        # first use only (a step whose QP stopped at its cap, one DAQP did not solve).
        self._functions()

    def _setup(self) -> NumericFunction:
        return cached(self._own, "setup", lambda: cached(NMPC._cache, ("setup", *self._key), lambda: compiled(
            self._setup_function, key=self._key[:2], name="nmpc_setup", description="the NMPC's setup")))

    def _warm_start(self, shifted: np.ndarray) -> np.ndarray:
        """The shifted previous solution, or, after a step whose QP stopped at its iteration cap, the
        feed-forward plan (every rotor at the feed-forward input of its stage) where that costs less
        on this step's problem: a plan whose tail has swung into the tilt cone after a transient is a
        poor start that one iteration a step does not leave (on a few random scenarios the plan's
        last stage stayed rolled far off the feed-forward tilt, its QPs stopped at the cap, and the
        vehicle hovered centimetres off a point target). Only then: the check costs a setup and two
        cost evaluations."""
        if not self._qp_unfinished:
            return shifted
        pr = self.problem
        par = self._setup()(self._z)[0]
        head = pr.PARAMETER_HEAD
        feedforward = np.repeat(par[head:head + self.settings.horizon], 4)
        cost = self._functions()[1]
        if cost(feedforward, par)[0][0] < cost(shifted, par)[0][0]:
            self.restarts += 1
            return feedforward
        return shifted

    def compute(self, t: float, x: np.ndarray) -> np.ndarray:
        pr = self.problem
        x = np.asarray(x, float)
        pr.write_inputs(self._z, t, Transition(x, self._x_prev, self.u_prev), self._estimate, float(self._calls > 0),
                        self._table, ImpcTerm(self._t_o, self._alpha, self._q_i))
        self._calls += 1
        self.stats.steps += 1
        warm = self._warm_start(pr.shifted(self._plan))
        plan, estimate = self._solve(self._z, warm)
        plan_finite = all_finite(plan)
        if plan_finite and all_finite(estimate):
            self._plan, self._estimate = plan, estimate
        else:
            self.stats.failures += 1
            self._plan = warm
        lo, hi = self.rate_limited_bounds()
        self.u_prev = np.clip(self._plan[:4] * pr.unit, lo, hi)
        if not plan_finite:
            self._plan = np.tile(self.u_prev / pr.unit, self.settings.horizon)
        self._x_prev = x
        return self.u_prev.copy()
