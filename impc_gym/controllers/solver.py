"""A compiled solver for small bound-constrained nonlinear least-squares problems
``min |r(d, p)|^2 + phi(d, p)  s.t.  lo <= d <= hi``, knowing nothing of quadrotors (``phi`` an
optional convex penalty that is cheap to differentiate twice).

(Gauss-)Newton iterations whose local quadratic model is minimised over the bounds exactly. The
model's Hessian is generalised Gauss-Newton: ``J'J`` for the least squares plus the exact Hessian of
``phi``. A penalty written as a residual ``sqrt(phi)`` would get only its Gauss-Newton part, which
for a quartic ``w e^4`` is a third of its curvature: with the tilt cone as a residual, the position
problems needed about twice the iterations and some stopped at the cap far from the solution; as a
penalty they need as many as with Newton's exact Hessian, at a fraction of the cost per iteration.
The quadratic model is minimised:

* up to three decisions, by enumerating the ``3^n`` active sets (:func:`box_qp_enumeration`),
  branch-free and cheap;
* beyond, by a primal active-set method (:func:`active_set_box_qp`): each iteration solves the
  reduced Newton system on the free decisions (CasADi's sparse LDL, generated as C) and then either
  steps until a bound blocks (that bound joins the working set; or a projected step adds every
  bound it crosses, where that costs less) or, at the minimiser on the working set's face, releases
  every bound with a negative multiplier (in the same iteration). No iteration raises the cost, an
  iteration cap bounds the work, and its answer is exact, so a converged Gauss-Newton iteration
  stops on a KKT point of the nonlinear problem, as IPOPT does.

Why hand-written rather than CasADi's ``qpsol`` plugins: the whole solve (residuals, Jacobians, the
QP's iterations and the early stops) becomes one generated C function with no Python in the loop
and no allocation; ``tests/test_solver.py`` checks the QP against SciPy's bounded least squares and
the whole solve against IPOPT on the same problems.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from impc_gym.core.codegen import NumericFunction, compiled

LINE_SEARCH = tuple(0.5**k for k in range(9))
"""Step lengths tried along a Gauss-Newton step, longest first (the last is taken if none passes)."""

ARMIJO = 1e-4
"""Share of the predicted decrease a step must achieve to be accepted."""

PROJECTED_LENGTHS = (1.0, 0.5, 0.25, 0.125)
"""Lengths of the projected steps the box QP's active-set iteration tries beside the first blocking bound."""

QP_BLOCK = 10
"""Active-set iterations per conditional block of :func:`active_set_box_qp`."""

_BIG = 1e30
"""Stands for infinity in masked minima: inf times a zero mask would be NaN."""


@dataclass(frozen=True)
class SubProblem:
    """A bound-constrained problem ``min |r(d, p)|^2 + phi(d, p), lo <= d <= hi``.

    Attributes:
        name: names the generated functions.
        residual: ``(d, p) -> r``, the least-squares residuals.
        scale: one normalised input unit, in the decision's physical unit (the solver's step measure):
            a number, or ``p -> scale`` where it depends on run-time parameters (the tilt cone).
        penalty: ``(d, p) -> phi``, a scalar, convex in ``d`` and cheap to differentiate twice (it
            should not pass through a model rollout), whose exact Hessian the solver uses; ``None``: none.
    """

    name: str
    residual: ca.Function
    scale: float | ca.Function
    penalty: ca.Function | None = None

    def unit(self, par):
        """The normalised input unit at parameters ``par`` (symbolic or numeric)."""
        return self.scale(par) if isinstance(self.scale, ca.Function) else self.scale

    def cost(self, d, par):
        """``|r(d, p)|^2 + phi(d, p)`` (symbolic or numeric)."""
        value = ca.sumsqr(self.residual(d, par))
        return value if self.penalty is None else value + self.penalty(d, par)


def box_qp_enumeration(h, g, lo, hi):
    """Exact minimiser of ``s' h s / 2 + g' s`` over ``lo <= s <= hi`` for small ``n`` (symbolic).

    Every pattern of free / at-lower / at-upper coordinates (``3^n`` of them) gives a candidate: the
    bound coordinates fixed, the free ones from the reduced Newton system. For a convex QP the best
    feasible candidate is the minimiser (the minimiser is one of them, and each is feasible), so no
    active-set iteration can stall and no multipliers are needed.
    """
    n = g.shape[0]
    best, best_value = ca.fmin(ca.fmax(ca.DM.zeros(n), lo), hi), None
    for pattern in itertools.product((0, 1, 2), repeat=n):
        free = ca.DM([1.0 if p == 0 else 0.0 for p in pattern])
        fixed = ca.vertcat(*[0 if p == 0 else (lo[i] if p == 1 else hi[i]) for i, p in enumerate(pattern)])
        rhs = free * (g + h @ fixed)
        h_free = ca.diag(free) @ h @ ca.diag(free) + ca.diag(1 - free)
        step = fixed - ca.solve(h_free, rhs) if sum(p == 0 for p in pattern) else fixed
        feasible = ca.logic_and(ca.mmin(step - lo) >= -1e-12, ca.mmin(hi - step) >= -1e-12)
        value = ca.if_else(feasible, 0.5 * ca.dot(step, h @ step) + ca.dot(g, step), ca.inf)
        if best_value is None:
            best, best_value = ca.if_else(feasible, step, best), value
        else:
            better = value < best_value
            best, best_value = ca.if_else(better, step, best), ca.fmin(value, best_value)
    return best


def _quadratic(h, g, s):
    return 0.5 * ca.dot(s, ca.mtimes(h, s)) + ca.dot(g, s)


def _projected_search(n: int) -> ca.Function:
    """``(face_minimum, s, step, h, g, lo, hi, toward_lo, toward_hi, moved, blocked) -> (moved,
    blocked)``: the cheapest of ``moved`` (the step to the first blocking bound, which joins the
    ``blocked`` set) and the projections onto the box of ``s + length * step`` for the
    :data:`PROJECTED_LENGTHS` (with the bounds each crosses). A conditional call: at a face's
    minimiser (most iterations) nothing is evaluated."""
    names = ("s", "step", "h", "g", "lo", "hi", "toward_lo", "toward_hi", "moved", "blocked")
    syms = [ca.MX.sym(name, n, n if name == "h" else 1) for name in names]
    s, step, h, g, lo, hi, toward_lo, toward_hi, moved, blocked = syms
    best = _quadratic(h, g, moved)
    for trial in PROJECTED_LENGTHS:
        full = s + trial * step
        projected = ca.fmin(ca.fmax(full, lo), hi)
        value = _quadratic(h, g, projected)
        cheaper = value < best
        moved = ca.if_else(cheaper, projected, moved)
        blocked = ca.if_else(cheaper, toward_lo * (full <= lo) + toward_hi * (full >= hi), blocked)
        best = ca.if_else(cheaper, value, best)
    search = ca.Function(f"projected_search_{n}", syms, [moved, blocked])
    keep = ca.Function(f"projected_keep_{n}", syms, [syms[-2], syms[-1]])
    return ca.Function.conditional(f"projected_maybe_{n}", [search, keep], search)


def _active_set_iteration(n: int) -> ca.Function:
    """One primal active-set iteration on ``min s' h s / 2 + g' s, lo <= s <= hi`` from a feasible
    ``s`` with working set ``at_lo``, ``at_hi`` (0/1 masks) and gradient ``grad = h s + g``:
    ``-> (s, at_lo, at_hi, grad, optimal)`` (the gradient passed on saves a product by ``h``).

    The step to the minimiser on the working set's face is taken up to the first blocking bound,
    which joins the set; or, where that costs less, a projection onto the box of the step at one of
    :data:`PROJECTED_LENGTHS`, every bound it crosses joining the set. Where no bound blocks, the new
    point is the face's minimiser, so its multipliers are checked in the same iteration: optimal, or
    every bound with a negative multiplier released. The cost never rises. Why batches: the NMPC's
    QPs at a flight's first steps, from the hover plan, added 40-48 bounds one 70-us factorisation
    at a time, then released some one at a time; and a QP whose first working set is right now costs
    one factorisation, not a second that only finds a zero step.
    """
    s, at_lo, at_hi, grad = ca.MX.sym("s", n), ca.MX.sym("at_lo", n), ca.MX.sym("at_hi", n), ca.MX.sym("grad", n)
    h, g, lo, hi = ca.MX.sym("h", n, n), ca.MX.sym("g", n), ca.MX.sym("lo", n), ca.MX.sym("hi", n)
    fixed = at_lo + at_hi
    free = 1 - fixed
    reduced = h * ca.mtimes(free, free.T) + ca.diag(fixed)
    step = -ca.solve(reduced, free * grad, "ldl")
    scale = 1 + ca.norm_inf(s)
    stationary = ca.norm_inf(step) <= 1e-11 * scale
    # The longest step along ``step`` that stays feasible; the first blocking bound joins.
    toward_lo, toward_hi = free * (step < -1e-14 * scale), free * (step > 1e-14 * scale)
    moving = toward_lo + toward_hi
    safe_step = step + (1 - moving)
    ratio = ca.fmax((toward_lo * (lo - s) + toward_hi * (hi - s)) / safe_step, 0) + (1 - moving) * _BIG
    nearest = ca.mmin(ratio)
    length = ca.fmin(1.0, nearest)
    face_minimum = ca.logic_or(stationary, nearest >= 1.0)
    blocked = ca.logic_not(face_minimum) * moving * (ratio <= nearest)
    moved = s + ca.logic_not(stationary) * length * step
    moved = blocked * (toward_lo * lo + toward_hi * hi) + (1 - blocked) * ca.fmin(ca.fmax(moved, lo), hi)
    moved, blocked = _projected_search(n)(face_minimum, s, step, h, g, lo, hi, toward_lo, toward_hi, moved, blocked)
    # At the face's minimiser: the multipliers of the working bounds (>= 0 at the optimum).
    grad_moved = ca.mtimes(h, moved) + g
    multipliers = (at_lo - at_hi) * grad_moved + free * _BIG
    worst = ca.mmin(multipliers)
    tolerance = 1e-10 * (1 + ca.norm_inf(grad_moved))
    optimal = ca.logic_and(face_minimum, worst >= -tolerance)
    release = ca.logic_and(ca.logic_not(optimal), face_minimum) * (multipliers < -tolerance)
    new_lo = at_lo * (1 - release) + blocked * toward_lo
    new_hi = at_hi * (1 - release) + blocked * toward_hi
    return ca.Function(f"active_set_iteration_{n}", [s, at_lo, at_hi, grad, h, g, lo, hi],
                       [moved, new_lo, new_hi, grad_moved, optimal])


def _skippable(name: str, run: ca.Function) -> ca.Function:
    """``(optimal, *args) -> run(*args)``, or the first outputs of ``args`` passed through once
    ``optimal`` (the last input, and the last output) is 1: a CasADi conditional call."""
    syms = [ca.MX.sym(run.name_in(i), run.sparsity_in(i)) for i in range(run.n_in())]
    passed = [syms[i] for i in range(run.n_out() - 1)] + [syms[-1]]
    return ca.Function.conditional(name, [run, ca.Function(f"{name}_keep", syms, passed)], run)


def active_set_box_qp(n: int, max_iterations: int) -> ca.Function:
    """``(h, g, lo, hi, s0) -> (s, iterations, optimal)``: the minimiser of ``s' h s / 2 + g' s`` over
    ``lo <= s <= hi`` (``h`` positive definite) by the primal active-set method, from ``s0`` clipped
    into the bounds, whose bounds that the gradient presses on form the first working set.

    At most ``max_iterations`` iterations; the result is feasible even when ``optimal`` is 0. Built as
    CasADi conditional calls, so the generated C stops as soon as the QP is solved: in blocks of
    :data:`QP_BLOCK` iterations, each skipped whole once solved (skipping single iterations one by
    one costs a noticeable share of a QP).
    """
    iteration = _active_set_iteration(n)
    syms = [ca.MX.sym(name, *shape) for name, shape in
            (("s", (n, 1)), ("at_lo", (n, 1)), ("at_hi", (n, 1)), ("grad", (n, 1)), ("count", (1, 1)),
             ("h", (n, n)), ("g", (n, 1)), ("lo", (n, 1)), ("hi", (n, 1)), ("optimal", (1, 1)))]
    s, at_lo, at_hi, grad, count, h, g, lo, hi, optimal = syms
    moved, new_lo, new_hi, new_grad, done = iteration(s, at_lo, at_hi, grad, h, g, lo, hi)
    single = _skippable(f"active_set_maybe_{n}", ca.Function(f"active_set_run_{n}", syms,
                                                              [moved, new_lo, new_hi, new_grad, count + 1, done]))

    def block(size: int) -> ca.Function:
        state = [s, at_lo, at_hi, grad, count, optimal]
        for _ in range(size):
            state = list(single(state[-1], *state[:5], h, g, lo, hi, state[-1]))
        return _skippable(f"active_set_block_{n}_{size}", ca.Function(f"active_set_run_block_{n}_{size}", syms, state))

    h_in, g_in, lo_in, hi_in, s0 = (ca.MX.sym(name, *shape) for name, shape in
                                    (("h", (n, n)), ("g", (n, 1)), ("lo", (n, 1)), ("hi", (n, 1)), ("s0", (n, 1))))
    start = ca.fmin(ca.fmax(s0, lo_in), hi_in)
    slope = ca.mtimes(h_in, start) + g_in
    state = [start, (start <= lo_in) * (slope >= 0), (start >= hi_in) * (slope <= 0) * (start > lo_in), slope,
             ca.MX(0), ca.MX(0)]
    full, remainder = divmod(max_iterations, QP_BLOCK)
    for size in [QP_BLOCK] * full + ([remainder] if remainder else []):
        state = list(block(size)(state[-1], *state[:5], h_in, g_in, lo_in, hi_in, state[-1]))
    return ca.Function(f"active_set_box_qp_{n}", [h_in, g_in, lo_in, hi_in, s0], [state[0], state[4], state[5]])


def _positive_definite(h) -> ca.SX:
    """Symbolic test of Sylvester's criterion (all leading principal minors > 0), small ``n``."""
    n = h.shape[0]
    test = ca.SX(1)
    for k in range(1, n + 1):
        test = ca.logic_and(test, ca.det(h[:k, :k]) > 1e-12 * (1 + ca.mmax(ca.fabs(h))) ** k)
    return test


def _backtracking(cost: ca.Function, n: int, n_par: int) -> ca.Function:
    """``(d, delta, p, cost_0, slope) -> length``: the longest of the shorter :data:`LINE_SEARCH`
    lengths that passes Armijo's test (the shortest if none does)."""
    d, delta, par = ca.MX.sym("d", n), ca.MX.sym("delta", n), ca.MX.sym("p", n_par)
    cost_0, slope = ca.MX.sym("cost_0"), ca.MX.sym("slope")
    length = ca.MX(LINE_SEARCH[-1])
    for trial in reversed(LINE_SEARCH[1:-1]):
        accepted = cost(d + trial * delta, par) <= cost_0 + ARMIJO * trial * slope
        length = ca.if_else(accepted, trial, length)
    return ca.Function(f"{cost.name()}_backtracking", [d, delta, par, cost_0, slope], [length])


def _cholesky_positive_definite(h) -> ca.SX:
    """Symbolic test that ``h`` is positive definite: every pivot of its Cholesky factorisation is
    positive (``n^3 / 6`` operations, so it scales to the larger problems, unlike minors)."""
    n = h.shape[0]
    tol = 1e-10 * (1 + ca.mmax(ca.fabs(h)))
    factor = [[None] * n for _ in range(n)]
    test = ca.SX(1)
    for k in range(n):
        pivot = h[k, k] - sum((factor[k][j] ** 2 for j in range(k)), ca.SX(0))
        test = ca.logic_and(test, pivot > tol)
        factor[k][k] = ca.sqrt(ca.fmax(pivot, tol))
        for i in range(k + 1, n):
            factor[i][k] = (h[i, k] - sum((factor[i][j] * factor[k][j] for j in range(k)), ca.SX(0))) / factor[k][k]
    return test


def newton_iteration(problem: SubProblem, exact_hessian: bool, qp_iterations: int = 80) -> ca.Function:
    """One (Gauss-)Newton iteration on the problem's cost over ``lo <= d <= hi``:
    ``(d, p, lo, hi) -> (d_next, step)``, ``step`` the largest change in normalised input units.

    The local quadratic model's bound-constrained QP is solved exactly (by enumeration up to three
    decisions, else by :func:`active_set_box_qp` with at most ``qp_iterations`` iterations, followed
    by a backtracking line search on the cost), so the iteration's fixed points are the KKT points
    IPOPT finds. The model's Hessian is the generalised Gauss-Newton ``J'J`` plus the penalty's
    exact Hessian, or with ``exact_hessian`` the true Hessian wherever it is positive definite (large
    residuals make Gauss-Newton crawl along flat valleys: its convergence is only linear there).

    Args:
        problem: the sub-problem.
        exact_hessian: use the true Hessian where it is positive definite.
        qp_iterations: most active-set iterations of the quadratic subproblem (more than three decisions).
    """
    n = problem.residual.size1_in(0)
    d, par = ca.SX.sym("d", n), ca.SX.sym("p", problem.residual.size1_in(1))
    lo, hi = ca.SX.sym("lo", n), ca.SX.sym("hi", n)
    r = problem.residual(d, par)
    jac = ca.jacobian(r, d)
    hess = jac.T @ jac
    grad = jac.T @ r
    value = problem.cost(d, par)
    if problem.penalty is not None:
        penalty_hess, penalty_grad = ca.hessian(problem.penalty(d, par) / 2, d)
        hess, grad = hess + penalty_hess, grad + penalty_grad
    if exact_hessian:
        h_exact = ca.hessian(value / 2, d)[0]
        test = _positive_definite(h_exact) if n <= 3 else _cholesky_positive_definite(h_exact)
        hess = ca.if_else(test, h_exact, hess)
    if n <= 3:
        d_next = d + box_qp_enumeration(hess, grad, lo - d, hi - d)
        step = ca.mmax(ca.fabs(d_next - d)) / problem.unit(par)
        return ca.Function(f"{problem.name}_newton_iteration", [d, par, lo, hi], [d_next, step], {"cse": True})
    model = ca.Function(f"{problem.name}_gauss_newton_model", [d, par], [hess, grad, value], {"cse": True})
    cost = ca.Function(f"{problem.name}_cost", [d, par], [value], {"cse": True})
    qp = active_set_box_qp(n, qp_iterations)
    d_m, par_m = ca.MX.sym("d", n), ca.MX.sym("p", par.shape[0])
    lo_m, hi_m = ca.MX.sym("lo", n), ca.MX.sym("hi", n)
    hess_m, grad_m, cost_m = model(d_m, par_m)
    delta, _, _ = qp(hess_m, grad_m, lo_m - d_m, hi_m - d_m, ca.MX.zeros(n))
    # Backtracking (Armijo) along the QP step: a full Gauss-Newton step can cycle on problems with
    # large residuals or kinks (the tilt cone's hinge) instead of converging. The box is convex, so
    # every shortened step stays feasible; the QP step is a descent direction, so some length passes.
    slope = 2 * ca.dot(grad_m, delta)
    shorter = _backtracking(cost, n, par.shape[0])
    full_step = cost(d_m + delta, par_m) <= cost_m + ARMIJO * slope
    # Short-circuited: the shorter trials are evaluated only when the full step fails (rarely).
    length = ca.if_else(full_step, 1.0, shorter(d_m, delta, par_m, cost_m, slope), True)
    d_next = d_m + length * delta
    step = length * ca.mmax(ca.fabs(delta)) / problem.unit(par_m)
    return ca.Function(f"{problem.name}_newton_iteration", [d_m, par_m, lo_m, hi_m], [d_next, step])


def iterate_until_converged(iteration: ca.Function, max_iterations: int, step_tol: float,
                            late_iteration: ca.Function | None = None, switch_after: int = 0,
                            runtime_cap: bool = False) -> ca.Function:
    """``(d0, p, lo, hi) -> (d, step, iterations)``: ``iteration`` repeated from ``clip(d0, lo, hi)``
    until its step is below ``step_tol``, or the contraction of the last two steps predicts that the
    next would be (saving the iteration that would only confirm it), or ``max_iterations``; from
    iteration ``switch_after`` on, ``late_iteration`` instead when given.

    With ``runtime_cap`` the function takes a fifth input, ``cap``: at most ``cap`` (at most
    ``max_iterations``) iterations run, so one compiled function serves every cap up to
    ``max_iterations`` and stops where a function built with that cap would.

    Built as a CasADi graph of conditional calls, so the compiled C code stops early by itself: no
    Python in the loop.
    """
    d0, par = ca.MX.sym("d0", iteration.size1_in(0)), ca.MX.sym("p", iteration.size1_in(1))
    lo, hi = ca.MX.sym("lo", iteration.size1_in(2)), ca.MX.sym("hi", iteration.size1_in(3))
    cap = ca.MX.sym("cap")
    # The keep/run wrappers in the iteration's own symbol type: SX ones are inlined into the generated
    # C of a small problem, which spares the call overhead of MX functions.
    sym = ca.SX.sym if iteration.is_a("SXFunction") else ca.MX.sym
    d_s, p_s, lo_s, hi_s, step_s = (sym(n, iteration.size1_in(i) if i < 4 else 1)
                                    for i, n in enumerate(("d", "p", "lo", "hi", "step")))
    keep = ca.Function(f"{iteration.name()}_keep", [d_s, p_s, lo_s, hi_s, step_s], [d_s, step_s])

    def maybe(it: ca.Function) -> ca.Function:
        run = ca.Function(f"{it.name()}_run", [d_s, p_s, lo_s, hi_s, step_s], [*it(d_s, p_s, lo_s, hi_s)])
        return ca.Function.conditional(f"{it.name()}_maybe", [keep, run], keep)

    early = maybe(iteration)
    late = maybe(late_iteration) if late_iteration is not None else early
    d = ca.fmin(ca.fmax(d0, lo), hi)
    step, previous, active, count = ca.MX(ca.inf), ca.MX(ca.inf), ca.MX(1), ca.MX(0)
    for k in range(max_iterations):
        if runtime_cap:
            active = ca.logic_and(active, k < cap)
        d, new_step = (early if k < switch_after or late_iteration is None else late)(active, d, par, lo, hi, step)
        count = count + active
        # "not >" also stops on NaN, which the caller rejects.
        converged = ca.logic_or(ca.logic_not(new_step > step_tol),
                                ca.logic_and(previous < ca.inf, new_step * new_step < 0.5 * step_tol * previous))
        previous = ca.if_else(active, new_step, previous)
        step = new_step
        active = ca.logic_and(active, ca.logic_not(converged))
    inputs = [d0, par, lo, hi, cap] if runtime_cap else [d0, par, lo, hi]
    return ca.Function(f"{iteration.name()}_solve", inputs, [d, step, count])


class NewtonSolver:
    """The fast solver: :func:`newton_iteration` under :func:`iterate_until_converged`, compiled to C.

    Args:
        problem: the least-squares problem.
        max_iterations: most (Gauss-)Newton iterations per solve.
        exact_hessian: use the exact Hessian where positive definite.
        step_tol: stop once a step is below this, in normalised input units (1e-4 = 2e-5 ``u_max``).
        qp_iterations: most active-set iterations per quadratic subproblem.
        newton_after: from this iteration on, Newton's exact Hessian (where positive definite): the
            cheap Gauss-Newton iterations solve most problems; the few that are still moving after
            them (large residuals, where Gauss-Newton converges only linearly) get quadratic
            convergence. ``None``: ``exact_hessian`` throughout.
        capacity: with a number, :attr:`function` takes the iteration cap as a fifth input, up to
            ``capacity`` (:func:`iterate_until_converged`'s ``runtime_cap``); ``None``: the cap is
            ``max_iterations``, built in.
    """

    def __init__(self, problem: SubProblem, max_iterations: int, exact_hessian: bool, step_tol: float = 1e-4,
                 qp_iterations: int = 80, newton_after: int | None = None, capacity: int | None = None):
        iteration = newton_iteration(problem, exact_hessian, qp_iterations)
        late = newton_iteration(problem, True, qp_iterations) if newton_after is not None else None
        if capacity is not None and capacity < max_iterations:
            raise ValueError(f"NewtonSolver: capacity {capacity} is below max_iterations {max_iterations}")
        self.function = iterate_until_converged(iteration, capacity or max_iterations, step_tol, late,
                                                newton_after or 0, runtime_cap=capacity is not None)
        self.max_iterations = max_iterations
        self.capacity = capacity
        self.step_tol = step_tol

    @cached_property
    def _solve(self) -> NumericFunction:
        # Compiled on first use only: in flight the cascade calls ``function`` inside its fused steps.
        return compiled(self.function)

    def solve(self, par: np.ndarray, lo: np.ndarray, hi: np.ndarray, warm: np.ndarray) -> tuple[np.ndarray, float]:
        """The solution and the size of its last step (a standalone solve, outside a control step)."""
        caps = () if self.capacity is None else (self.max_iterations,)
        d, step, _ = self._solve(warm, par, lo, hi, *caps)
        return d, float(step[0])
