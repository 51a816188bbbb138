"""Many flights advanced together: one compiled call per control step for all of them.

A single :class:`~impc_gym.simulation.flight.Flight` spends about a third of its time in Python around its
compiled calls (packing inputs, checking outputs, logging), once per control step. :func:`fly`
advances N flights of cascade controllers of one structure in lock step instead: their memories
are rows of arrays, their inputs are packed for all lanes at once, the outer step, the inner step
and the plant are each one call of the library's batch entry point
(:class:`~impc_gym.core.codegen.BatchFunction`, optionally on several OpenMP threads), and a lane whose
flight ends (reached with ``stop_at_reach``, crashed, or its duration flown) leaves the batch.

Every lane runs the very code its single flight runs, in the same order, with the same fallbacks
(the attitude solve's restarts, a non-finite solution kept out): each flight's log is the one
:func:`~impc_gym.simulation.flight.run_flight` returns, bit for bit (``tests/test_batch.py``). Flights the
batch cannot fly together (another controller family, mixed structures, a measured target, whose
table follows the measurements step by step) are flown one by one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from impc_gym.controllers.base import Controller, all_finite
from impc_gym.controllers.cascade.attitude_loop import STALLED_COST, InnerSolve
from impc_gym.controllers.cascade.controller import CascadeMPC
from impc_gym.controllers.cascade.problem import OUTER_COLUMN
from impc_gym.core.codegen import BatchFunction
from impc_gym.core.plant import QuadrotorParams
from impc_gym.core.scenarios import Scenario
from impc_gym.simulation.flight import Flight, FlightLog, SimConfig

SAFE_MAGNITUDE = 1e300
"""Below it in every entry, a row's sum cannot overflow: such rows pass the finiteness test of
:func:`~impc_gym.controllers.base.all_finite` without summing them one by one (the others are)."""


def fly(scenarios: Sequence[Scenario | dict | None], controllers: Sequence[Controller],
        config: SimConfig | None = None, params: QuadrotorParams | None = None, threads: int = 1) -> list[FlightLog]:
    """Fly ``controllers[i]`` through ``scenarios[i]`` for every ``i``, together where they can be.

    Args:
        scenarios: one scenario per flight (a dict or ``None``, the paper's, as :class:`Flight` takes).
        controllers: one controller per flight, each used by its flight alone.
        config: the closed-loop settings of every flight.
        params: the plant's physical parameters (each controller's by default).
        threads: OpenMP threads of each batched call (1: this thread only).

    Returns:
        Each flight's log, as :func:`~impc_gym.simulation.flight.run_flight` would return it.
    """
    if len(scenarios) != len(controllers):
        raise ValueError(f"fly: {len(scenarios)} scenarios for {len(controllers)} controllers")
    if len({id(c) for c in controllers}) != len(controllers):
        raise ValueError("fly: each flight needs a controller of its own")
    flights = [Flight(scenario, controller, config, params) for scenario, controller in zip(scenarios, controllers)]
    if flights and batchable(flights):
        CascadeBatch(flights, threads).run()
    else:
        for flight in flights:
            flight.advance_until(flight.scenario.duration)
    return [flight.log() for flight in flights]


def batchable(flights: Sequence[Flight]) -> bool:
    """Whether :class:`CascadeBatch` can fly ``flights`` together: cascade controllers (not a
    subclass) of one plant and structure, known trajectories, one plant step."""
    if any(type(flight.controller) is not CascadeMPC or flight.scenario.target_knowledge.measured
           for flight in flights):
        return False
    keys = {(flight.controller.params, flight.controller.settings.structure, flight.plant.params, flight.plant.dt,
             flight.substeps) for flight in flights}
    return len(keys) == 1


def _finite_rows(*blocks: np.ndarray) -> np.ndarray:
    """Per row, :func:`~impc_gym.controllers.base.all_finite` of the rows of ``blocks`` (2-D)."""
    small = np.ones(blocks[0].shape[0], bool)
    for block in blocks:
        small &= np.all(np.abs(block) < SAFE_MAGNITUDE, axis=1)  # NaN compares False
    verdict = small.copy()
    for row in np.flatnonzero(~small):
        verdict[row] = all_finite(*(block[row] for block in blocks))
    return verdict


class CascadeBatch:
    """Flights of :class:`~impc_gym.controllers.cascade.controller.CascadeMPC` controllers of one
    structure, in lock step (see the module docstring).

    Args:
        flights: freshly built flights (their controllers reset by :class:`Flight`).
        threads: OpenMP threads of each batched call.
    """

    def __init__(self, flights: Sequence[Flight], threads: int = 1):
        self.flights = list(flights)
        lanes = len(self.flights)
        controllers: list[CascadeMPC] = [flight.controller for flight in self.flights]
        self.controllers = controllers
        lead = controllers[0]
        self.problems = lead.problems
        self.outer = BatchFunction(lead._fused_step("outer"), lanes, threads)
        self.inner = BatchFunction(lead._fused_step("inner"), lanes, threads)
        self.plant = BatchFunction(self.flights[0].plant._advance, lanes, threads)
        pr = self.problems
        self.n_pos = pr.n_dec["position"]
        self.outer_every = lead.outer_every
        self.shift_index = lead._shift_index
        # Each lane's memory, one row per lane (as each controller holds it after its reset).
        self.state = np.array([flight.state for flight in self.flights])
        self.u_prev = np.array([c.u_prev for c in controllers])
        self.x_prev = np.array([c._x_prev for c in controllers])
        self.estimate = np.array([c._estimate for c in controllers])
        self.held = np.array([c._held for c in controllers])
        self.warm_attitude = np.array([c._warm_attitude for c in controllers])
        self.warm_outer = np.array([c._warm_outer for c in controllers])
        self.tuning = np.array([c.problems.tuning for c in controllers])
        self.impc = np.array([(c._t_o, c._alpha, c._q_i) for c in controllers])
        self.response = np.array([c.attitude_response.as_tuple() for c in controllers])
        self.convergence_tol = np.array([c.settings.convergence_tol for c in controllers])
        self.counts = {name: np.zeros(lanes, int) for name in ("steps", "failures", "unconverged", "restarts")}
        self.steps = 0
        # The flights' logs, filled in place: plant grid rows per lane.
        self.substeps = self.flights[0].substeps
        longest = max(flight.n_control for flight in self.flights)
        self.states = np.full((lanes, longest * self.substeps + 1, 12), np.nan)
        self.states[:, 0] = self.state
        self.inputs = np.zeros((lanes, longest, 4))
        self.mass_scale = np.array([flight.plant.mass_scale for flight in self.flights])
        self.wind = np.array([flight.plant.wind for flight in self.flights])
        # What Flight.step judges after each block: the target on the plant grid (padded past a shorter
        # flight's end), the rules' numbers and each lane's verdicts so far.
        self.targets = np.zeros((lanes, longest * self.substeps + 1, 3))
        for lane, flight in enumerate(self.flights):
            self.targets[lane, :len(flight.all_targets)] = flight.all_targets
        self.tolerance = np.array([flight.scenario.tolerance for flight in self.flights])
        self.crash_distance = np.array([flight.config.crash_distance for flight in self.flights])
        self.stop_at_reach = np.array([flight.config.stop_at_reach for flight in self.flights])
        self.n_control = np.array([flight.n_control for flight in self.flights])
        self.reach = np.array([-1 if flight.reach_index is None else flight.reach_index for flight in self.flights])
        self.crashed = np.zeros(lanes, bool)
        self.stopped = np.zeros(lanes, bool)

    def run(self) -> None:
        """Fly every lane to its end and write the results into the flights and their controllers."""
        active = np.arange(len(self.flights))
        while active.size:
            self._control_step(active)
            self._plant_step(active)
            self.steps += 1
            done = self.crashed[active] | self.stopped[active] | (self.steps >= self.n_control[active])
            active = active[~done]
        self._write_back()

    # ---------------------------------------------------------------------------------- control
    def _control_step(self, active: np.ndarray) -> None:
        """Every active lane's ``CascadeMPC.compute`` at the current step."""
        t = self.steps * self.controllers[0].control_dt
        if self.steps % self.outer_every == 0:
            self._outer(active, t)
        self._inner(active, t)

    def _outer(self, active: np.ndarray, t: float) -> None:
        """``CascadeMPC.solve_outer`` of every active lane."""
        pr, n = self.problems, active.size
        sl = pr.outer_layout.slices
        z = self.outer.inputs[0][:n]
        z[:, sl["x"]], z[:, sl["u_prev"]] = self.state[active], self.u_prev[active]
        z[:, sl["t"]] = t
        z[:, sl["t_o"]], z[:, sl["alpha"]], z[:, sl["q_i"]] = (self.impc[active, i:i + 1] for i in range(3))
        z[:, sl["estimate"]], z[:, sl["response"]] = self.estimate[active, 0:4], self.response[active]
        z[:, sl["tuning"]] = self.tuning[active]
        rows = np.stack([self.controllers[j]._outer_table.window(t, 0, 2 * pr.n_outer) for j in active])
        outer = z[:, sl["outer"]].reshape(n, pr.n_outer, OUTER_COLUMN)
        outer[:, :, 0:3] = rows[:, 0::2, 0:3]
        outer[:, :, 3:9] = rows[:, 1::2, 3:9]
        outer[:, :, 9:15] = rows[:, 0::2, 3:9]
        self.outer.inputs[1][:n] = self.warm_outer[active][:, self.shift_index]
        decisions, step = (block[:n] for block in self.outer.evaluate(n))
        ok = _finite_rows(decisions)
        good, bad = active[ok], active[~ok]
        self.warm_outer[good] = decisions[ok]
        self.held[good] = decisions[ok][:, [0, 1, self.n_pos]]
        self.counts["unconverged"][good] += step[ok, 0] > self.convergence_tol[good]
        self.counts["failures"][bad] += 1
        self.warm_outer[bad] = 0.0

    def _inner(self, active: np.ndarray, t: float) -> None:
        """``AttitudeLoop.compute_inner`` of every active lane (the held outer moves as they are)."""
        pr, n = self.problems, active.size
        sl = pr.inner_layout.slices
        z = self.inner.inputs[0][:n]
        z[:, sl["x"]], z[:, sl["u_prev"]], z[:, sl["x_prev"]] = self.state[active], self.u_prev[active], self.x_prev[active]
        z[:, sl["estimate"]], z[:, sl["observe"]] = self.estimate[active], float(self.steps > 0)
        z[:, sl["d_pos"]], z[:, sl["d_alt"]] = self.held[active, 0:2], self.held[active, 2:3]
        z[:, sl["tuning"]] = self.tuning[active]
        windows = np.stack([self.controllers[j]._inner_table.window(t, -1, pr.n_inner) for j in active])
        z[:, sl["inner"]] = windows[:, :, 3:9].reshape(n, -1)
        self.inner.inputs[1][:n] = self.warm_attitude[active]
        u, decisions, step, estimate, cost, lo, hi = (block[:n].copy() for block in self.inner.evaluate(n))
        for row in np.flatnonzero(~(cost[:, 0] < STALLED_COST)):
            # A stalled solve: the lane's own restarts, exactly as its single flight makes them.
            lane = active[row]
            first = InnerSolve(u[row], decisions[row], float(step[row, 0]), estimate[row], float(cost[row, 0]),
                               lo[row], hi[row])
            controller = self.controllers[lane]
            controller.stats.restarts = 0
            solve = controller._safeguarded_solve(z[row].copy(), first)
            self.counts["restarts"][lane] += controller.stats.restarts
            u[row], decisions[row], step[row, 0], estimate[row] = solve.u, solve.decisions, solve.step, solve.estimate
        self.counts["steps"][active] += 1
        ok = _finite_rows(u, decisions, estimate)
        good, bad = active[ok], active[~ok]
        self.u_prev[good] = u[ok]
        self.warm_attitude[good] = decisions[ok]
        self.estimate[good] = estimate[ok]
        self.counts["unconverged"][good] += step[ok, 0] > self.convergence_tol[good]
        self.counts["failures"][bad] += 1
        self.warm_attitude[bad] = 0.0
        self.x_prev[active] = self.state[active]

    # ---------------------------------------------------------------------------------- plant
    def _plant_step(self, active: np.ndarray) -> None:
        """Every active lane's ``Flight.step`` after its control: the plant, then the reach, the crash
        rule and the stop at the reach, judged as :meth:`Flight.step` judges them."""
        n, sub, k = active.size, self.substeps, self.steps
        x_in, u_in, mass_in, wind_in = (block[:n] for block in self.plant.inputs)
        x_in[:], u_in[:], mass_in[:, 0], wind_in[:] = (self.state[active], self.u_prev[active],
                                                        self.mass_scale[active], self.wind[active])
        self.inputs[active, k] = self.u_prev[active]
        blocks = self.plant.evaluate(n)[0][:n].reshape(n, sub, 12)
        self.states[active, k * sub + 1:(k + 1) * sub + 1] = blocks
        self.state[active] = blocks[:, -1]
        targets = self.targets[active, k * sub + 1:(k + 1) * sub + 1]
        inside = np.all(np.abs(blocks[:, :, 0:3] - targets) < self.tolerance[active, None, None], axis=2)
        hit = inside.any(axis=1)
        first = active[hit & (self.reach[active] < 0)]
        self.reach[first] = k * sub + 1 + inside[hit & (self.reach[active] < 0)].argmax(axis=1)
        unsound = ~np.isfinite(blocks).all(axis=(1, 2)) | (np.abs(blocks[:, :, 3:5]) >= math.pi / 2).any(axis=(1, 2))
        crashed = unsound | self._too_far(active, blocks[:, -1, 0:3], targets[:, -1])
        self.crashed[active[crashed]] = True
        self.stopped[active[~crashed & hit & self.stop_at_reach[active]]] = True

    def _too_far(self, active: np.ndarray, positions: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """The crash rule's distance test, ``math.dist(position, target) > crash_distance`` per lane (the
        rows within rounding of the threshold measured by ``math.dist`` itself, as the single flight does)."""
        limit = self.crash_distance[active]
        distance = np.sqrt(np.sum((positions - targets) ** 2, axis=1))
        far = distance > limit
        for row in np.flatnonzero(np.abs(distance - limit) <= 1e-9 * limit):
            far[row] = math.dist(positions[row].tolist(), targets[row].tolist()) > limit[row]
        return far

    # ---------------------------------------------------------------------------------- results
    def steps_of(self, lane: int) -> int:
        """Control steps lane ``lane`` flew (its inputs' count)."""
        return int(self.counts["steps"][lane])

    def _write_back(self) -> None:
        """The flights' logs and the controllers' memories and counters, as their single flights leave them."""
        sub = self.substeps
        for lane, (flight, controller) in enumerate(zip(self.flights, self.controllers)):
            steps = self.steps_of(lane)
            flight.steps = steps
            flight.crashed = bool(self.crashed[lane])
            flight._stopped_at_reach = bool(self.stopped[lane])
            flight.reach_index = None if self.reach[lane] < 0 else int(self.reach[lane])
            flight._states = list(self.states[lane, :steps * sub + 1])
            flight._inputs = list(self.inputs[lane, :steps])
            controller.u_prev = self.u_prev[lane].copy()
            controller._x_prev = self.x_prev[lane].copy()
            controller._estimate = self.estimate[lane].copy()
            controller._held = self.held[lane].copy()
            controller._warm_attitude = self.warm_attitude[lane].copy()
            controller._warm_outer = self.warm_outer[lane].copy()
            controller._calls = steps
            for name, values in self.counts.items():
                setattr(controller.stats, name, int(values[lane]))
