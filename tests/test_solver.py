"""The generic bound-constrained least-squares solver, on its own: exact QPs, Gauss-Newton to KKT points."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from impc_gym.controllers.ipopt import IpoptSubProblem
from impc_gym.controllers.solver import NewtonSolver, SubProblem, active_set_box_qp, box_qp_enumeration
from impc_gym.core.codegen import compiled, interpreted

SIZES = (4, 12, 36)
_QPS: dict[int, object] = {}


def _qp(n: int):
    if n not in _QPS:
        _QPS[n] = compiled(active_set_box_qp(n, 4 * n + 10))
    return _QPS[n]


def _random_least_squares(rng: np.random.Generator, n: int):
    rows = int(rng.integers(n, 3 * n + 1))
    a = rng.normal(size=(rows, n)) * rng.uniform(0.1, 10.0, size=n)  # badly scaled columns
    b = rng.normal(size=rows) * rng.uniform(0.1, 10.0)
    lo = -rng.uniform(0.0, 1.0, n)
    hi = rng.uniform(0.0, 1.0, n)
    return a, b, lo, hi


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.sampled_from(SIZES), warm=st.booleans())
def test_active_set_qp_equals_scipys_bounded_least_squares(seed, n, warm):
    rng = np.random.default_rng(seed)
    a, b, lo, hi = _random_least_squares(rng, n)
    start = rng.normal(scale=0.5, size=n) if warm else np.zeros(n)
    s, iterations, optimal = _qp(n)((a.T @ a).ravel(order="F"), -a.T @ b, lo, hi, start)
    reference = scipy.optimize.lsq_linear(a, b, bounds=(lo, hi), method="bvls", tol=1e-14).x
    assert optimal[0] == 1
    assert np.all(s >= lo) and np.all(s <= hi)
    np.testing.assert_allclose(s, reference, atol=1e-9 * (1 + np.abs(reference).max()))


def test_active_set_qp_from_the_solution_stops_at_once():
    """From its own solution the QP needs one factorisation: the zero step and the multipliers' check
    are one iteration."""
    rng = np.random.default_rng(11)
    a, b, lo, hi = _random_least_squares(rng, 12)
    h, g = (a.T @ a).ravel(order="F"), -a.T @ b
    solution, first, _ = _qp(12)(h, g, lo, hi, np.zeros(12))
    again, second, optimal = _qp(12)(h, g, lo, hi, solution)
    assert optimal[0] == 1 and second[0] == 1 < first[0]
    np.testing.assert_allclose(again, solution, atol=1e-12)


def test_active_set_qp_adds_and_releases_bounds_in_batches():
    """From a start with no bound in the working set, the QP reaches solutions with 11-31 active bounds
    in at most half as many iterations: the projected steps add several bounds at once, and every
    bound with a negative multiplier is released together."""
    for seed in range(8):
        rng = np.random.default_rng(seed)
        a, b, lo, hi = _random_least_squares(rng, 36)
        s, iterations, optimal = _qp(36)((a.T @ a).ravel(order="F"), -20 * a.T @ b, lo, hi, np.zeros(36))
        active = int(np.sum((s <= lo) | (s >= hi)))
        assert optimal[0] == 1 and active >= 10
        assert iterations[0] <= active / 2
        reference = scipy.optimize.lsq_linear(a, 20 * b, bounds=(lo, hi), method="bvls", tol=1e-14).x
        np.testing.assert_allclose(s, reference, atol=1e-9 * (1 + np.abs(reference).max()))


def test_active_set_qp_is_feasible_even_when_stopped_early():
    rng = np.random.default_rng(5)
    a, b, lo, hi = _random_least_squares(rng, 36)
    capped = compiled(active_set_box_qp(36, 1))
    s, iterations, optimal = capped((a.T @ a).ravel(order="F"), -a.T @ b, lo, hi, np.zeros(36))
    assert iterations[0] == 1 and optimal[0] == 0
    assert np.all(s >= lo) and np.all(s <= hi)


def test_enumeration_qp_matches_brute_force_on_random_problems():
    h_sym, g_sym = ca.SX.sym("h", 3, 3), ca.SX.sym("g", 3)
    lo_sym, hi_sym = ca.SX.sym("lo", 3), ca.SX.sym("hi", 3)
    solve = ca.Function("qp", [h_sym, g_sym, lo_sym, hi_sym], [box_qp_enumeration(h_sym, g_sym, lo_sym, hi_sym)])
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(*[np.linspace(0, 1, 41)] * 3), -1).reshape(-1, 3)
    for _ in range(30):
        a = rng.normal(size=(3, 3))
        h = a @ a.T + 0.1 * np.eye(3)
        g = rng.normal(size=3) * 3
        lo = -rng.uniform(0.1, 1, 3)
        hi = rng.uniform(0.1, 1, 3)
        s = np.asarray(solve(h, g, lo, hi)).ravel()
        assert np.all(s >= lo - 1e-12) and np.all(s <= hi + 1e-12)
        candidates = lo + grid * (hi - lo)
        values = 0.5 * np.einsum("ni,ij,nj->n", candidates, h, candidates) + candidates @ g
        assert 0.5 * s @ h @ s + g @ s <= values.min() + 1e-12


def _curved_problem(n: int, cone: bool = False) -> SubProblem:
    """A small nonlinear least-squares problem with the shape of a rollout: each residual depends on
    the decisions so far through sines (as a tilt does), plus a small input penalty; with ``cone``, a
    stiff quartic penalty on pairs of decisions leaving a disc, as the position MPC's tilt cone."""
    d, p = ca.SX.sym("d", n), ca.SX.sym("p", 2 * n)
    state, res = 0, []
    for k in range(n):
        state = state + ca.sin(d[k] + p[k])
        res.append(state - p[n + k])
    res.append(0.3 * d)
    residual = ca.Function(f"curved_{n}_residual", [d, p], [ca.vertcat(*res)])
    if not cone:
        return SubProblem(f"curved_{n}", residual, 1.0)
    excess = [ca.fmax(ca.sqrt(d[k] ** 2 + d[k + 1] ** 2 + 1e-12) - 0.3, 0) for k in range(0, n - 1, 2)]
    penalty = ca.Function(f"cone_{n}", [d, p], [3e4 * ca.sumsqr(ca.vertcat(*excess) ** 2)])
    return SubProblem(f"curved_cone_{n}", residual, 1.0, penalty)


@pytest.mark.parametrize("n", [2, 8, 20])
@pytest.mark.parametrize("exact_hessian", [True, False])
@pytest.mark.parametrize("cone", [False, True])
def test_newton_and_gauss_newton_solves_reach_ipopts_solution(n, exact_hessian, cone):
    problem = _curved_problem(n, cone)
    # Gauss-Newton converges linearly on a nonzero residual (and the exact Hessian falls back to it
    # where it is indefinite): a generous iteration cap, the agreement is what is tested. The method
    # is what is compared, so its functions run on CasADi's virtual machine (the same numbers as
    # compiled, without twelve throwaway compiles; they are built at the first solve).
    with interpreted():
        fast = NewtonSolver(problem, max_iterations=300, exact_hessian=exact_hessian, step_tol=1e-10)
        ipopt = IpoptSubProblem(problem)
        rng = np.random.default_rng(n)
        for _ in range(20):
            par = np.concatenate([rng.normal(scale=0.3, size=n), rng.normal(scale=2.0, size=n)])
            lo, hi = -rng.uniform(0.1, 0.8, n), rng.uniform(0.1, 0.8, n)
            d_fast, step = fast.solve(par, lo, hi, np.zeros(n))
            d_ref, _ = ipopt.solve(par, lo, hi, np.zeros(n))
            assert step < 1e-6  # converged (it may stop once the contraction predicts the tolerance)
            np.testing.assert_allclose(d_fast, d_ref, atol=1e-6)  # IPOPT stays ~1e-8 inside active bounds
    assert ipopt.failures == 0
