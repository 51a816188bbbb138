"""A time-optimal bound: the shortest time in which the plant *could* reach the target.

The paper's flight time (Table II) is the first time the position error is below the tolerance on
all three axes. No feedback controller can do better than the open-loop optimum of the same plant,
so this module solves that optimum as a free-final-time optimal control problem:

    minimise  T
    over      T, states X_0..X_N, inputs U_0..U_{N-1} (piecewise constant over h = T / N)
    subject to
        X_0 = the scenario's start, at rest and level;
        X_{k+1} = RK4(f, X_k, U_k, h)   (``substeps`` RK4 steps per interval) on
                  :func:`impc_gym.core.plant.casadi_dynamics` with the scenario's ``mass_scale`` and
                  ``wind``: the bound knows the *true* plant, which the controllers do not;
        0 <= U_k <= u_max;
        |U_k - U_{k-1}| <= du_max * h / 0.01 s, with U_{-1} the hover input, because the plant's rate
                  limit ``du_max`` applies per 0.01-s control step;
        |roll|, |pitch| <= 80 degrees at every node;
        ``intercept``:  |p(T) - p_target(T)| <= tolerance on each axis (the flight-time metric itself);
        ``rendezvous``: the same and v(T) = v_target(T) (the quadrotor could then stay with it).

It is solved by multiple shooting with IPOPT. The target's position at the unknown ``T`` enters
symbolically through :func:`target_position_expr`, a CasADi transcription of the closed forms in
:mod:`impc_gym.core.scenarios`.

What kind of bound it is: :func:`time_optimal_bound`. :attr:`BoundResult.integration_error` reports
how far a fine re-simulation of the optimal inputs ends from the solver's final position.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from impc_gym.core.plant import INPUT_SIZE, STATE_SIZE, QuadrotorParams, casadi_dynamics, rk4_step
from impc_gym.core.scenarios import (
    LineTarget,
    ManoeuvringTarget,
    PeriodicTarget,
    PointTarget,
    Scenario,
    Target,
    as_scenario,
)

BoundMode = Literal["intercept", "rendezvous"]

CONTROL_STEP = 0.01
"""The control period over which the plant's rate limit ``du_max`` applies (``MPCSettings().control_dt``)."""
MAX_TILT = math.radians(80.0)
T_MIN, T_MAX = 0.02, 60.0


@dataclass
class BoundResult:
    """One time-optimal solve.

    Attributes:
        flight_time: the optimal ``T`` in seconds (``None`` when no attempt succeeded).
        success: IPOPT reported success on the best attempt.
        status: IPOPT's return status of the best attempt (or of the last one when all failed).
        mode: ``"intercept"`` or ``"rendezvous"``.
        times: node times, shape ``(N + 1,)``.
        states: states at the nodes, shape ``(N + 1, 12)``.
        inputs: input on each interval, squared rotor speeds, shape ``(N, 4)``.
        attempts: the initial guesses of ``T`` tried, with each attempt's outcome.
        solve_time: wall time of all attempts, s.
        integration_error: distance (m) between the solver's final position and a re-simulation of
            the optimal inputs with 10x finer RK4 steps (``None`` when the solve failed).
        final_error: per-axis ``|p(T) - p_target(T)|`` of the solution (m).
    """

    flight_time: float | None
    success: bool
    status: str
    mode: str
    times: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    attempts: list = field(default_factory=list)
    solve_time: float = 0.0
    integration_error: float | None = None
    final_error: list | None = None

    def summary(self) -> dict:
        """JSON-ready fields (no trajectories)."""
        return {"mode": self.mode, "flight_time": self.flight_time, "success": self.success, "status": self.status,
                "solve_time_s": self.solve_time, "integration_error": self.integration_error,
                "final_error": self.final_error, "attempts": self.attempts}


# ------------------------------------------------------------------ symbolic target kinematics


def target_position_expr(target: Target, t):
    """The target's position at time ``t`` (a CasADi scalar or a number) as a 3x1 CasADi expression.

    Same closed forms as ``target.kinematics`` (circle, lemniscate of Gerono, line, point, the
    manoeuvre's pieces).
    """
    return _target_expr(target, t)[0]


def target_velocity_expr(target: Target, t):
    """The target's velocity at time ``t`` as a 3x1 CasADi expression."""
    return _target_expr(target, t)[1]


def _target_expr(target: Target, t):
    if isinstance(target, PeriodicTarget):
        w = 2 * math.pi / target.period
        a = w * t + target.phase
        c, s = ca.cos(a), ca.sin(a)
        r = target.radius
        cx, cy = target.center
        if target.kind == "circle":
            pos = ca.vertcat(cx + r * c, cy + r * s, target.altitude)
            vel = ca.vertcat(-r * w * s, r * w * c, 0)
        elif target.kind == "lemniscate":
            pos = ca.vertcat(cx + r * c, cy + r * ca.sin(2 * a) / 2, target.altitude)
            vel = ca.vertcat(-r * w * s, r * w * ca.cos(2 * a), 0)
        else:
            raise ValueError(f"unknown periodic target kind {target.kind!r}")
        return pos, vel
    if isinstance(target, LineTarget):
        v = ca.DM(target.velocity)
        return ca.DM(target.start) + v * t, v + 0 * t
    if isinstance(target, PointTarget):
        return ca.DM(target.position_) + 0 * t, ca.DM.zeros(3) + 0 * t
    if isinstance(target, ManoeuvringTarget):  # piecewise quadratic: the piece whose knot t has passed
        pos = vel = None
        for knot, p, v, a in zip(*target.segments()):
            d = t - knot
            piece_pos = ca.vertcat(ca.DM(p) + ca.DM(v) * d + 0.5 * ca.DM(a) * d * d, target.start[2])
            piece_vel = ca.vertcat(ca.DM(v) + ca.DM(a) * d, 0)
            first = pos is None
            pos = piece_pos if first else ca.if_else(t >= knot, piece_pos, pos)
            vel = piece_vel if first else ca.if_else(t >= knot, piece_vel, vel)
        return pos, vel
    raise TypeError(f"no symbolic form for target {type(target).__name__}")


# ------------------------------------------------------------------ the optimal control problem


class _Problem:
    """The NLP for one scenario, mode and grid; solved from several initial guesses."""

    def __init__(self, scenario: Scenario, mode: str, params: QuadrotorParams, intervals: int, substeps: int):
        self.scenario, self.mode, self.params, self.n, self.substeps = scenario, mode, params, intervals, substeps
        n = intervals
        f = casadi_dynamics(params)
        wind = ca.DM(scenario.wind)
        ms = scenario.mass_scale
        x = ca.SX.sym("x", STATE_SIZE)
        u = ca.SX.sym("u", INPUT_SIZE)
        h = ca.SX.sym("h")
        xk = x
        for _ in range(substeps):
            xk = rk4_step(lambda s, a: f(s, a, ms, wind), xk, u, h / substeps)
        step = ca.Function("interval", [x, u, h], [xk])

        # Decision vector: T, then X_0..X_N, then the normalised inputs V_k = U_k / u_max. MX with the
        # interval map keeps the derivative graphs small (an inlined SX graph takes seconds to build).
        nw = 1 + STATE_SIZE * (n + 1) + INPUT_SIZE * n
        self.w = ca.MX.sym("w", nw)
        T = self.w[0]
        X = ca.reshape(self.w[1:1 + STATE_SIZE * (n + 1)], STATE_SIZE, n + 1)
        V = ca.reshape(self.w[1 + STATE_SIZE * (n + 1):], INPUT_SIZE, n)
        hk = T / n
        u_max = params.u_max
        rate = params.du_max / u_max * hk / CONTROL_STEP  # largest |V_k - V_{k-1}| over one interval
        v_prev = ca.DM(params.hover_input() / u_max)

        g, lbg, ubg = [], [], []

        def add(expr, lo, hi):
            g.append(ca.vec(expr))
            size = expr.numel()
            lbg.extend(np.broadcast_to(lo, size).tolist())
            ubg.extend(np.broadcast_to(hi, size).tolist())

        add(step.map(n)(X[:, :-1], u_max * V, ca.repmat(hk, 1, n)) - X[:, 1:], 0.0, 0.0)
        dV = ca.horzcat(V[:, :1] - v_prev, V[:, 1:] - V[:, :-1])
        add(dV - rate, -ca.inf, 0.0)
        add(dV + rate, 0.0, ca.inf)
        p_target, v_target = _target_expr(scenario.target, T)
        tol = scenario.tolerance * (1 - 1e-6)
        add(X[0:3, n] - p_target, -tol, tol)
        if mode == "rendezvous":
            add(X[6:9, n] - v_target, 0.0, 0.0)
        self.g = ca.vertcat(*g)
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)

        lbx = np.full((STATE_SIZE, n + 1), -np.inf)
        ubx = np.full((STATE_SIZE, n + 1), np.inf)
        x0 = scenario.initial_state()
        lbx[:, 0] = ubx[:, 0] = x0
        lbx[3:5, 1:] = -MAX_TILT
        ubx[3:5, 1:] = MAX_TILT
        self.lbw = np.concatenate([[T_MIN], lbx.ravel(order="F"), np.zeros(INPUT_SIZE * n)])
        self.ubw = np.concatenate([[T_MAX], ubx.ravel(order="F"), np.ones(INPUT_SIZE * n)])

        # Minimum time, with a tiny penalty on input changes that picks one among the (bang-bang,
        # often non-unique) optimal input sequences. The penalty is below 4e-4 (|dV| <= 1 on 4 inputs),
        # so it can move the optimal T by less than half a millisecond.
        objective = T + 1e-4 * ca.sumsqr(dV) / n
        self.nlp = {"x": self.w, "f": objective, "g": self.g}
        self.constraints = ca.Function("constraints", [self.w], [self.g])
        self.step = step

    def unpack(self, w):
        w = np.asarray(w).ravel()
        n = self.n
        T = float(w[0])
        X = w[1:1 + STATE_SIZE * (n + 1)].reshape((n + 1, STATE_SIZE))
        V = w[1 + STATE_SIZE * (n + 1):].reshape((n, INPUT_SIZE))
        return T, X, V

    def pack(self, T, X, V):
        return np.concatenate([[T], np.asarray(X).ravel(), np.asarray(V).ravel()])

    def guess(self, T0: float) -> np.ndarray:
        """A straight flight toward the target's position at ``T0``, inputs at the true hover thrust."""
        sc, p, n = self.scenario, self.params, self.n
        p0 = np.asarray(sc.start, float)
        pos_T, vel_T, _ = (a[0] for a in sc.target.kinematics(np.array([T0])))
        tau = np.linspace(0.0, 1.0, n + 1)[:, None]
        if self.mode == "rendezvous":  # cubic Hermite from (p0, 0) to (p_T, v_T)
            h00, h01, h11 = 2 * tau**3 - 3 * tau**2 + 1, -2 * tau**3 + 3 * tau**2, tau**3 - tau**2
            d00, d01, d11 = (6 * tau**2 - 6 * tau) / T0, (-6 * tau**2 + 6 * tau) / T0, 3 * tau**2 - 2 * tau
            pos = h00 * p0 + h01 * pos_T + h11 * T0 * vel_T
            vel = d00 * p0 + d01 * pos_T + d11 * vel_T
        else:  # constant acceleration from rest
            pos = p0 + (pos_T - p0) * tau**2
            vel = 2 * (pos_T - p0) * tau / T0
        X = np.zeros((n + 1, STATE_SIZE))
        X[:, 0:3], X[:, 6:9] = pos, vel
        V = np.full((n, INPUT_SIZE), min(0.95, sc.mass_scale * p.u_hover / p.u_max))
        return self.pack(T0, X, V)

    def violation(self, w) -> float:
        """Largest violation of the bounds and constraints at ``w``."""
        g = np.asarray(self.constraints(w)).ravel()
        return float(max(np.max(self.lbg - g), np.max(g - self.ubg), np.max(self.lbw - w), np.max(w - self.ubw), 0.0))

    def solve(self, w0, wall_time: float):
        """IPOPT from ``w0``, stopped after ``wall_time`` seconds: (w, success, status, violation)."""
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 800,
                "ipopt.tol": 1e-8, "ipopt.acceptable_tol": 1e-5, "ipopt.max_wall_time": float(wall_time),
                "ipopt.mu_strategy": "adaptive"}
        solver = ca.nlpsol("time_optimal", "ipopt", self.nlp, opts)
        sol = solver(x0=w0, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg)
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        g = np.asarray(sol["g"]).ravel()
        violation = float(max(np.max(self.lbg - g), np.max(g - self.ubg), 0.0))
        ok = bool(stats.get("success", False)) or (stats.get("return_status") == "Solved_To_Acceptable_Level")
        ok = bool(ok and violation < 1e-6 and np.all(np.isfinite(w)))
        return w, ok, str(stats.get("return_status", "unknown")), violation


def _guess_times(scenario: Scenario, params: QuadrotorParams, mode: str) -> list[float]:
    """Initial guesses of ``T``: the first time a point mass with a modest acceleration could get there.

    The acceleration is half of the horizontal acceleration at full thrust with the weight carried;
    0.15 s goes to tilting. For rendezvous the point mass must also match the target's velocity.
    """
    twr = params.thrust_to_weight / scenario.mass_scale
    accel = 0.5 * params.g * math.sqrt(max(twr**2 - 1.0, 0.25))
    delay = 0.15
    grid = np.arange(0.05, T_MAX, 0.01)
    pos, vel, _ = scenario.target.kinematics(grid)
    dist = np.linalg.norm(pos - np.asarray(scenario.start), axis=1)
    tt = np.maximum(grid - delay, 0.0)
    if mode == "rendezvous":
        speed = np.linalg.norm(vel, axis=1)
        ok = (dist + speed**2 / (2 * accel) <= 0.5 * accel * tt**2) & (speed <= accel * tt)
    else:
        ok = dist <= 0.5 * accel * tt**2
    t0 = float(grid[np.argmax(ok)]) if ok.any() else 5.0
    return [t0, 0.7 * t0, 1.6 * t0, 2.5 * t0]


def time_optimal_bound(scenario: Scenario | dict | None, mode: BoundMode = "intercept",
                       params: QuadrotorParams | None = None, intervals: int = 50, substeps: int = 2,
                       time_budget: float = 8.0, warm_start: BoundResult | None = None) -> BoundResult:
    """Minimum time to reach the scenario's target with the true plant (see the module docstring).

    ``intercept`` relaxes the flight-time metric only by measuring continuously in time (the simulation
    samples every 0.01 s), so it is a lower bound on every controller's flight time up to two
    approximations: the solution is a local optimum (several initial guesses are tried and the best is
    kept), and the input is piecewise constant over ``h`` with the rate limit scaled to ``h``, which can
    put the discretised optimum slightly on either side of the true one (less with more ``intervals``).
    ``rendezvous`` also matches velocity, so its time is at least the intercept time.

    Args:
        scenario: a :class:`Scenario`, its dict, or ``None`` (the paper's).
        mode: ``"intercept"`` (position within tolerance at ``T``) or ``"rendezvous"`` (and velocity
            equal to the target's).
        params: plant parameters (defaults); the scenario's ``mass_scale`` and ``wind`` are applied.
        intervals: shooting intervals ``N``.
        substeps: RK4 steps per interval.
        time_budget: wall-time budget of the solves (s): each IPOPT run is stopped at the remaining
            budget (the first at 60 % of it) and no attempt starts once it is spent.
        warm_start: a previous result (e.g. the rendezvous solution as a guess for intercept) to try
            first, resampled to this grid.

    Never raises on solver failure: returns ``success=False`` with the last IPOPT status.
    """
    if mode not in ("intercept", "rendezvous"):
        raise ValueError(f"mode must be 'intercept' or 'rendezvous', got {mode!r}")
    if int(intervals) != intervals or intervals < 2:
        raise ValueError(f"intervals must be an integer >= 2, got {intervals!r}")
    scenario = as_scenario(scenario)
    params = params or QuadrotorParams()
    started = time.perf_counter()
    problem = _Problem(scenario, mode, params, int(intervals), int(substeps))

    guesses: list[tuple[str, np.ndarray]] = []
    best = None
    if warm_start is not None and warm_start.success and warm_start.flight_time is not None:
        w_warm = _resample(warm_start, problem)
        guesses.append((f"warm {warm_start.flight_time:.3f}", w_warm))
        # A rendezvous solution on the same grid is itself feasible for intercept: keep it as a
        # candidate, so intercept <= rendezvous holds whatever local optimum IPOPT finds.
        if problem.violation(w_warm) < 1e-6:
            best = (warm_start.flight_time, w_warm, f"warm start ({warm_start.status})")
    for t0 in _guess_times(scenario, params, mode):
        guesses.append((f"{t0:.3f}", problem.guess(t0)))

    attempts = []
    last_status = "not run"
    for label, w0 in guesses:
        remaining = time_budget - (time.perf_counter() - started)
        if attempts and remaining < 0.3:
            break
        # The first attempt may not take the whole budget: a stuck solve must leave room for another guess.
        wall = max(0.3, 0.6 * remaining if not attempts else remaining)
        try:
            w, ok, status, violation = problem.solve(w0, wall)
        except Exception as exc:  # noqa: BLE001 - a solver crash is a failed attempt, never an error
            w, ok, status, violation = None, False, f"exception: {exc}", math.inf
        last_status = status
        T = float(w[0]) if w is not None else None
        attempts.append({"guess": label, "status": status, "success": ok,
                         "flight_time": T if ok else None, "violation": violation})
        if ok and (best is None or T < best[0]):
            best = (T, w, status)
        # Two successes that agree are enough: the remaining guesses rarely find a shorter time.
        successes = sorted(a["flight_time"] for a in attempts if a["success"])
        if len(successes) >= 2 and successes[1] - successes[0] < 1e-3:
            break

    elapsed = time.perf_counter() - started
    n = problem.n
    if best is None:
        return BoundResult(None, False, last_status, mode, np.zeros(0), np.zeros((0, STATE_SIZE)),
                           np.zeros((0, INPUT_SIZE)), attempts, elapsed)
    T, w, status = best
    _, X, V = problem.unpack(w)
    U = V * params.u_max
    times = np.linspace(0.0, T, n + 1)
    p_T = np.asarray(target_position_expr(scenario.target, T), float).ravel()
    final_error = np.abs(X[-1, :3] - p_T).tolist()
    return BoundResult(T, True, status, mode, times, X, U, attempts, elapsed,
                       _integration_error(problem, X, U, T / n), final_error)


def _resample(result: BoundResult, problem: _Problem) -> np.ndarray:
    """A previous solution interpolated onto ``problem``'s grid (same normalised time)."""
    n = problem.n
    T = result.flight_time
    tau_old = np.linspace(0.0, 1.0, result.states.shape[0])
    tau = np.linspace(0.0, 1.0, n + 1)
    X = np.column_stack([np.interp(tau, tau_old, result.states[:, i]) for i in range(STATE_SIZE)])
    mid_old = (tau_old[:-1] + tau_old[1:]) / 2
    mid = (tau[:-1] + tau[1:]) / 2
    V = np.column_stack([np.interp(mid, mid_old, result.inputs[:, i]) for i in range(INPUT_SIZE)]) / problem.params.u_max
    return problem.pack(T, X, np.clip(V, 0.0, 1.0))


def _integration_error(problem: _Problem, X: np.ndarray, U: np.ndarray, h: float) -> float:
    """Distance between the solver's final position and a re-simulation with 10x finer RK4 steps."""
    f = casadi_dynamics(problem.params)
    sc = problem.scenario
    fine = 10 * problem.substeps
    wind = ca.DM(sc.wind)
    x = ca.DM(X[0])
    for k in range(U.shape[0]):
        for _ in range(fine):
            x = rk4_step(lambda s, a: f(s, a, sc.mass_scale, wind), x, ca.DM(U[k]), h / fine)
    return float(np.linalg.norm(np.asarray(x).ravel()[:3] - X[-1, :3]))
