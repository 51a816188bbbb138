"""Moving targets and flight scenarios: plain data that round-trips through JSON.

A scenario dict (every field optional; the defaults are the paper's experiment)::

    {"target": {"kind": "circle", "radius": 5.0, "period": 5.0, "altitude": 0.5,
                "center": [0.0, 0.0], "phase": 0.0},
     "start": [0.0, 0.0, 0.0], "mass_scale": 1.0, "wind": [0.0, 0.0, 0.0],
     "duration": 8.0, "tolerance": 0.01}

Target kinds and their fields:

=============  ======================================================================
``circle``     ``radius`` (m, > 0), ``period`` (s, != 0; negative = clockwise),
               ``altitude`` (m), ``center`` [x, y], ``phase`` (rad).
               ``p(t) = center + radius (cos w, sin w)``, ``w = 2 pi t / period + phase``.
``lemniscate`` figure-eight of Gerono, same fields as ``circle``:
               ``p(t) = center + radius (cos w, sin w cos w)``.
``line``       ``start`` [x, y, z] (m), ``velocity`` [vx, vy, vz] (m/s).
``point``      ``position`` [x, y, z] (m).
``manoeuvre``  ``start`` [x, y, z] (m), ``velocity`` [vx, vy] (m/s), ``jump_rate`` (1/s),
               ``max_accel`` (m/s^2), ``max_speed`` (m/s), ``seed``, ``horizon`` (s): a
               horizontal random manoeuvre (:class:`ManoeuvringTarget`), at constant altitude.
=============  ======================================================================

Scenario fields: ``start`` [x, y, z] (the quadrotor starts there at rest, level), ``mass_scale``
(true mass over nominal, in [0.5, 2]), ``wind`` (constant force, N, each |F| <= 5), ``duration``
(s, in [0.01, 120]), ``tolerance`` (m, in [1e-5, 10]): the reach threshold of the paper's flight-time
metric. Any other key, a wrong type or a non-finite number raises ``ValueError`` naming the field.

What the controller knows of the target: ``target_knowledge`` ``"trajectory"`` (the default: its whole
future, as the paper) or ``"measured"``: only its position and velocity measured at each control step,
with Gaussian ``measurement_noise`` [position m, velocity m/s] (default [0, 0]) drawn from
``measurement_seed``, and the horizon predicted by the ``prediction`` model (``"constant_velocity"`` or
``"constant_acceleration"``; :mod:`impc_gym.core.prediction`). The three fields exist only with
``"measured"``: a trajectory scenario neither reads nor writes them, so its dict is the paper's layout.

Physical plausibility: values no quadrotor experiment means are refused (``ValueError`` naming the
field and the range) rather than flown as an instant crash. z is up and ``z = 0`` is the ground
(the paper's start).

==========================  =================================================================
altitude                    every position (start, target at t = 0, a line's target over the
                            flight, a circle's plane) has ``0 <= z <= 500`` m: nothing flies below
                            ground, and 500 m is above any experiment's airspace (drone rules cap
                            flights at 120 m)
horizontal extent           ``|x|, |y| <= 1000`` m for every position, ``radius <= 1000`` m
start distance              the start is within 100 m of the target at t = 0 (twice the default
                            crash distance of 50 m); a flight whose start lies beyond its
                            ``SimConfig.crash_distance`` is refused by the simulator with an error
target speed                peak speed <= 340 m/s (the speed of sound; the fastest quadrotors fly
                            about 130 m/s): ``radius |w|`` on a circle, ``sqrt(2) radius |w|`` on the
                            figure-eight, ``|velocity|`` on a line
manoeuvre                   ``jump_rate <= 10`` /s (a jump per ten control steps is already noise,
                            not manoeuvres), ``max_accel <= 100`` m/s^2 (10 g, beyond any quadrotor),
                            the start speed within ``max_speed``; its path stays inside the
                            horizontal extent up to ``horizon``, which covers the flight
period                      ``|period| >= 0.1`` s (ten control steps of 0.01 s per revolution; a faster
                            target is not resolved by the controller)
phase                       ``|phase| <= 1000`` rad (an angle; larger values only lose precision)
duration, tolerance         as above: at least one control step, at most two minutes; a reach
                            threshold from 10 um (finer than motion capture resolves) to 10 m
==========================  =================================================================
"""

from __future__ import annotations

import bisect
import json
import math
import numbers
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from impc_gym.utils.files import quoted

PAPER_SCENARIO: dict[str, Any] = {
    "target": {"kind": "circle", "radius": 5.0, "period": 5.0, "altitude": 0.5, "center": [0.0, 0.0], "phase": 0.0},
    "start": [0.0, 0.0, 0.0],
    "mass_scale": 1.0,
    "wind": [0.0, 0.0, 0.0],
    "duration": 8.0,
    "tolerance": 0.01,
}


# Plausibility bounds (see the module docstring for why each is what no quadrotor experiment means).
MAX_ALTITUDE = 500.0
MAX_HORIZONTAL = 1000.0
MAX_START_DISTANCE = 100.0
MAX_TARGET_SPEED = 340.0
MIN_PERIOD = 0.1
MAX_JUMP_RATE = 10.0
MAX_TARGET_ACCEL = 100.0
TARGET_KINDS = ("circle", "lemniscate", "line", "point", "manoeuvre")
KNOWLEDGE_MODES = ("trajectory", "measured")
PREDICTION_MODELS = ("constant_velocity", "constant_acceleration")
"""The horizon models of :mod:`impc_gym.core.prediction` (named here, where scenarios are validated)."""
MAX_MEASUREMENT_NOISE = (10.0, 10.0)
"""Position (m) and velocity (m/s) noise: beyond 10 the measurement says nothing about a target
within the 100-m start distance."""
KNOWLEDGE_DEFAULTS: dict[str, Any] = {"target_knowledge": "trajectory", "measurement_noise": [0.0, 0.0],
                                      "prediction": "constant_velocity", "measurement_seed": 0}
"""The knowledge fields of a scenario dict (module docstring), written only when ``"measured"``."""
MAX_PHASE = 1000.0
DURATION_RANGE = (0.01, 120.0)
MAX_SCENARIOS = 100_000
"""Most scenarios of one scenario set (``random:N``, a scenario file, held-out or tuning sets): a set
is built in memory before anything flies, and 100,000 flights are days of CPU time already."""
TOLERANCE_RANGE = (1e-5, 10.0)


def _number(where: str, value: Any) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{where} must be a number, got {type(value).__name__} {quoted(value)}")
    try:
        value = float(value)
    except OverflowError:  # an integer beyond any float: name it by its size, not its 400 digits
        raise ValueError(f"{where} must be a finite number, got an integer of {int(value).bit_length()} bits") from None
    if not math.isfinite(value):
        raise ValueError(f"{where} must be finite, got {quoted(value)}")
    return value


def _vector(where: str, value: Any, size: int) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise ValueError(f"{where} must be a list of {size} numbers, got {quoted(value)}")
    return tuple(_number(f"{where}[{i}]", v) for i, v in enumerate(value))


def _within(where: str, value: float, low: float, high: float, unit: str) -> float:
    if not low <= value <= high:
        raise ValueError(f"{where} must be in [{low:g}, {high:g}] {unit}, got {quoted(value)}")
    return value


def _position(where: str, value: Any) -> tuple[float, float, float]:
    """A position [x, y, z] inside the plausible workspace (module docstring)."""
    p = _vector(where, value, 3)
    for i, v in enumerate(p[:2]):
        _within(f"{where}[{i}]", v, -MAX_HORIZONTAL, MAX_HORIZONTAL, "m")
    _within(f"{where}[2] (altitude)", p[2], 0.0, MAX_ALTITUDE, "m")
    return p


def _integer(where: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{where} must be an integer, got {type(value).__name__} {quoted(value)}")
    if not low <= int(value) <= high:
        raise ValueError(f"{where} must be in [{low}, {high}], got {quoted(value)}")
    return int(value)


def _check_keys(where: str, data: Any, allowed: set[str]) -> None:
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a dict, got {type(data).__name__}")
    unknown = set(data) - allowed
    if unknown:
        raise ValueError(f"{where} has unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")


class Target(ABC):
    """A reference point moving in time. Subclasses give closed-form position, velocity, acceleration."""

    kind: str

    @abstractmethod
    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at times ``t`` (shape ``(n,)``), each ``(n, 3)``."""

    def position(self, t: float) -> np.ndarray:
        return self.kinematics(np.atleast_1d(float(t)))[0][0]

    def kinematics_at(self, t: float) -> np.ndarray:
        """Position, velocity and acceleration at the one time ``t`` (s), a ``(3, 3)`` array (rows
        position, velocity, acceleration), equal to ``kinematics`` at ``[t]``. A measurement asks for
        one time per control step; a subclass may answer it without NumPy's per-call overhead.

        Args:
            t: flight time, s.
        """
        return np.vstack(self.kinematics(np.array([float(t)])))

    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """The target as a JSON-ready dict that :func:`target_from_dict` reads back."""


@dataclass(frozen=True)
class PeriodicTarget(Target):
    """Circle or lemniscate (figure-eight) in a horizontal plane."""

    kind: str = "circle"
    radius: float = 5.0
    period: float = 5.0
    altitude: float = 0.5
    center: tuple[float, float] = (0.0, 0.0)
    phase: float = 0.0

    def kinematics(self, t):
        t = np.asarray(t, float)
        w = 2 * math.pi / self.period
        a = w * t + self.phase
        c, s = np.cos(a), np.sin(a)
        r = self.radius
        zeros = np.zeros_like(t)
        if self.kind == "circle":
            pos = [self.center[0] + r * c, self.center[1] + r * s]
            vel = [-r * w * s, r * w * c]
            acc = [-r * w * w * c, -r * w * w * s]
        else:  # lemniscate of Gerono: (cos a, sin a cos a) = (cos a, sin 2a / 2)
            s2, c2 = np.sin(2 * a), np.cos(2 * a)
            pos = [self.center[0] + r * c, self.center[1] + r * s2 / 2]
            vel = [-r * w * s, r * w * c2]
            acc = [-r * w * w * c, -2 * r * w * w * s2]
        return (np.stack(pos + [zeros + self.altitude], -1), np.stack(vel + [zeros], -1), np.stack(acc + [zeros], -1))

    def to_dict(self):
        return {"kind": self.kind, "radius": self.radius, "period": self.period, "altitude": self.altitude,
                "center": list(self.center), "phase": self.phase}


@dataclass(frozen=True)
class LineTarget(Target):
    """Constant-velocity motion from ``start``."""

    start: tuple[float, float, float] = (5.0, 0.0, 0.5)
    velocity: tuple[float, float, float] = (0.0, 1.0, 0.0)
    kind: str = "line"

    def kinematics(self, t):
        t = np.asarray(t, float)[:, None]
        v = np.asarray(self.velocity)
        return np.asarray(self.start) + v * t, np.broadcast_to(v, t.shape[:1] + (3,)).copy(), np.zeros((t.shape[0], 3))

    def to_dict(self):
        return {"kind": "line", "start": list(self.start), "velocity": list(self.velocity)}


@dataclass(frozen=True)
class PointTarget(Target):
    """A fixed set-point."""

    position_: tuple[float, float, float] = (5.0, 0.0, 0.5)
    kind: str = "point"

    def kinematics(self, t):
        n = np.asarray(t, float).shape[0]
        return np.tile(np.asarray(self.position_), (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))

    def to_dict(self):
        return {"kind": "point", "position": list(self.position_)}


@dataclass(frozen=True)
class ManoeuvringTarget(Target):
    """A target that cruises and changes its acceleration at random times: a pursuit's quarry.

    The random-manoeuvre model: from ``start`` with horizontal ``velocity`` and no acceleration, the
    acceleration jumps at the events of a Poisson process of rate ``jump_rate`` (1/s); each new
    acceleration is horizontal, of magnitude uniform in ``[0, max_accel]`` (m/s^2) and of uniform
    direction, and holds until the next jump, except that the speed never exceeds ``max_speed``
    (m/s): where it would, the target cruises at that speed (zero acceleration) until the next jump.
    The altitude stays at ``start[2]``, so no manoeuvre takes it into the ground. The jumps are drawn
    once from ``seed`` up to ``horizon`` (s; no jump after it), so ``kinematics`` is closed-form,
    piecewise quadratic, and the same seed gives the same path. Before ``t = 0`` it cruises.

    It does not evade: a target that reacts to the vehicle would need the vehicle's state, which a
    :class:`Target` (a function of time only) does not have.
    """

    start: tuple[float, float, float] = (5.0, 0.0, 0.5)
    velocity: tuple[float, float] = (0.0, 1.0)
    jump_rate: float = 0.5
    max_accel: float = 3.0
    max_speed: float = 5.0
    seed: int = 0
    horizon: float = DURATION_RANGE[1]
    kind: str = "manoeuvre"
    _knots: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)
    _scalar_knots: tuple[list, list] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_knots", self._generate())
        knot_t, knot_p, knot_v, knot_a = self._knots
        # The knots as Python floats, for ``kinematics_at``: knot times, and per knot (p, v, a) pairs.
        object.__setattr__(self, "_scalar_knots", (knot_t.tolist(), list(zip(knot_p.tolist(), knot_v.tolist(),
                                                                               knot_a.tolist()))))

    def jumps(self) -> tuple[np.ndarray, np.ndarray]:
        """The model's jump times (s) and the accelerations they draw, ``(n,)`` and ``(n, 2)``: the raw
        draws, before the speed limit (for checking the model's statistics)."""
        rng = np.random.default_rng(self.seed)
        times: list[float] = []
        t = 0.0
        while self.jump_rate > 0:
            t += float(rng.exponential(1.0 / self.jump_rate))
            if t > self.horizon:
                break
            times.append(t)
        magnitude = self.max_accel * rng.uniform(0.0, 1.0, len(times))
        angle = rng.uniform(0.0, 2 * math.pi, len(times))
        return np.asarray(times), np.stack([magnitude * np.cos(angle), magnitude * np.sin(angle)], -1)

    def _generate(self) -> tuple[np.ndarray, ...]:
        """Knot times and the position, velocity and acceleration (horizontal) at each knot."""
        jump_times, accels = self.jumps()
        times, positions, velocities, accelerations = [0.0], [np.asarray(self.start[:2], float)], \
            [np.asarray(self.velocity, float)], [np.zeros(2)]
        for t_jump, a in zip(jump_times, accels):
            self._cruise_at_limit(times, positions, velocities, accelerations, t_jump)
            _advance(times, positions, velocities, accelerations, t_jump, a)
        self._cruise_at_limit(times, positions, velocities, accelerations, math.inf)
        return tuple(np.asarray(x) for x in (times, positions, velocities, accelerations))

    def _cruise_at_limit(self, times, positions, velocities, accelerations, t_end: float) -> None:
        """Add the knot where the last segment reaches ``max_speed`` before ``t_end``, if it does."""
        v, a = velocities[-1], accelerations[-1]
        aa, va = float(a @ a), float(v @ a)
        if aa == 0.0:
            return
        room = max(self.max_speed**2 - float(v @ v), 0.0)
        tau = (-va + math.sqrt(va * va + aa * room)) / aa  # |v + a tau| = max_speed, tau >= 0
        if times[-1] + tau < t_end:
            _advance(times, positions, velocities, accelerations, times[-1] + tau, np.zeros(2))
            speed = float(np.linalg.norm(velocities[-1]))
            if speed > self.max_speed:  # rounding only: keep the limit exact
                velocities[-1] = velocities[-1] * (self.max_speed / speed)

    def segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The path's pieces: knot times ``(n,)`` (the first 0) and the horizontal position,
        velocity and acceleration at each knot ``(n, 2)``; between knots the acceleration holds."""
        return self._knots

    def kinematics(self, t):
        t = np.asarray(t, float)
        knot_t, knot_p, knot_v, knot_a = self._knots
        i = np.clip(np.searchsorted(knot_t, t, side="right") - 1, 0, None)
        dt = (t - knot_t[i])[:, None]
        a = knot_a[i]
        pos = knot_p[i] + knot_v[i] * dt + 0.5 * a * dt * dt
        vel = knot_v[i] + a * dt
        z = np.full((t.shape[0], 1), self.start[2])
        zeros = np.zeros((t.shape[0], 1))
        return np.hstack([pos, z]), np.hstack([vel, zeros]), np.hstack([a, zeros])

    def kinematics_at(self, t):
        # Plain floats in the operation order of ``kinematics`` (each NumPy elementwise operation is
        # one correctly rounded float operation), so both give the same bits.
        t = float(t)
        knot_times, knots = self._scalar_knots
        i = max(bisect.bisect_right(knot_times, t) - 1, 0)
        dt = t - knot_times[i]
        (px, py), (vx, vy), (ax, ay) = knots[i]
        return np.array([[px + vx * dt + 0.5 * ax * dt * dt, py + vy * dt + 0.5 * ay * dt * dt, self.start[2]],
                         [vx + ax * dt, vy + ay * dt, 0.0], [ax, ay, 0.0]])

    def horizontal_extent(self) -> float:
        """The largest ``|x|`` or ``|y|`` of the path over ``[0, horizon]``, m (each segment's ends and
        its turning points, where one axis's velocity crosses zero)."""
        knot_t, knot_p, knot_v, knot_a = self._knots
        ends = np.append(knot_t[1:], math.inf)
        candidates = [knot_t[knot_t <= self.horizon], [self.horizon]]
        with np.errstate(divide="ignore", invalid="ignore"):
            turns = knot_t[:, None] - knot_v / knot_a
        inside = (turns > knot_t[:, None]) & (turns < ends[:, None]) & (turns <= self.horizon)
        candidates.append(turns[inside])
        return float(np.abs(self.kinematics(np.concatenate(candidates))[0][:, :2]).max())

    def to_dict(self):
        return {"kind": "manoeuvre", "start": list(self.start), "velocity": list(self.velocity),
                "jump_rate": self.jump_rate, "max_accel": self.max_accel, "max_speed": self.max_speed,
                "seed": self.seed, "horizon": self.horizon}


def _advance(times, positions, velocities, accelerations, t: float, new_accel: np.ndarray) -> None:
    """Append the knot at time ``t`` that the last segment reaches, with acceleration ``new_accel``."""
    dt = t - times[-1]
    p, v, a = positions[-1], velocities[-1], accelerations[-1]
    times.append(t)
    positions.append(p + v * dt + 0.5 * a * dt * dt)
    velocities.append(v + a * dt)
    accelerations.append(new_accel)


class TargetTable:
    """A target's kinematics sampled on the grid ``t = i * step``, extended on demand.

    Controllers ask for the target at many overlapping times every step; evaluating the closed form
    each time costs more than the optimisation. ``window(t, first, count)`` returns rows for times
    ``t + step * (first + arange(count))`` from the table when ``t`` lies on the grid, and evaluates
    the closed form otherwise.
    """

    CHUNK = 4096

    def __init__(self, target: Target, step: float):
        self.target = target
        self.step = float(step)
        self._start = -64  # grid index of row 0: a few steps of negative time for backward windows
        self._rows = np.empty((0, 9))

    def _extend(self, last_index: int) -> None:
        count = max(last_index - self._start + 1, self._rows.shape[0] + self.CHUNK)
        times = self.step * (self._start + np.arange(count))
        self._rows = np.hstack(self.target.kinematics(times))

    def window(self, t: float, first: int, count: int) -> np.ndarray:
        """``(count, 9)`` rows of position, velocity, acceleration."""
        ratio = t / self.step
        index = round(ratio)
        if abs(ratio - index) > 1e-6:
            return np.hstack(self.target.kinematics(t + self.step * (first + np.arange(count))))
        i0 = index + first - self._start
        if i0 < 0:
            return np.hstack(self.target.kinematics(t + self.step * (first + np.arange(count))))
        if i0 + count > self._rows.shape[0]:
            self._extend(index + first + count)
        return self._rows[i0:i0 + count]


def target_from_dict(data: Any) -> Target:
    """Build a target from its dict; missing fields take the paper's defaults."""
    where = "scenario.target"
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a dict, got {type(data).__name__}")
    kind = data.get("kind", "circle")
    if kind in ("circle", "lemniscate"):
        _check_keys(where, data, {"kind", "radius", "period", "altitude", "center", "phase"})
        d = {**PAPER_SCENARIO["target"], **data}
        radius = _number(f"{where}.radius", d["radius"])
        period = _number(f"{where}.period", d["period"])
        if radius <= 0:
            raise ValueError(f"{where}.radius must be > 0, got {radius}")
        _within(f"{where}.radius", radius, 0.0, MAX_HORIZONTAL, "m")
        if abs(period) < MIN_PERIOD:
            raise ValueError(f"{where}.period must have |period| >= {MIN_PERIOD:g} s (negative = clockwise), "
                             f"got {period}")
        speed = (1.0 if kind == "circle" else math.sqrt(2.0)) * radius * 2 * math.pi / abs(period)
        if speed > MAX_TARGET_SPEED:
            raise ValueError(f"{where}.period {period} s with radius {radius} m gives a peak target speed of "
                             f"{speed:.4g} m/s, above {MAX_TARGET_SPEED:g} m/s")
        center = _vector(f"{where}.center", d["center"], 2)
        for i, c in enumerate(center):
            _within(f"{where}.center[{i}]", c, -MAX_HORIZONTAL, MAX_HORIZONTAL, "m")
        return PeriodicTarget(kind, radius, period,
                              _within(f"{where}.altitude", _number(f"{where}.altitude", d["altitude"]), 0.0,
                                      MAX_ALTITUDE, "m"),
                              center, _within(f"{where}.phase", _number(f"{where}.phase", d["phase"]), -MAX_PHASE,
                                              MAX_PHASE, "rad"))
    if kind == "line":
        _check_keys(where, data, {"kind", "start", "velocity"})
        velocity = _vector(f"{where}.velocity", data.get("velocity", [0.0, 1.0, 0.0]), 3)
        speed = math.hypot(*velocity)
        if speed > MAX_TARGET_SPEED:
            raise ValueError(f"{where}.velocity has speed {speed:.4g} m/s, above {MAX_TARGET_SPEED:g} m/s")
        return LineTarget(_position(f"{where}.start", data.get("start", [5.0, 0.0, 0.5])), velocity)
    if kind == "point":
        _check_keys(where, data, {"kind", "position"})
        return PointTarget(_position(f"{where}.position", data.get("position", [5.0, 0.0, 0.5])))
    if kind == "manoeuvre":
        return _manoeuvre_from_dict(where, data)
    raise ValueError(f"{where}.kind must be one of {', '.join(map(repr, TARGET_KINDS))}, got {quoted(kind)}")


def _manoeuvre_from_dict(where: str, data: dict) -> ManoeuvringTarget:
    """A :class:`ManoeuvringTarget` inside the plausibility ranges (module docstring)."""
    defaults = ManoeuvringTarget.__dataclass_fields__
    _check_keys(where, data, {"kind", "start", "velocity", "jump_rate", "max_accel", "max_speed", "seed", "horizon"})
    d = {name: data.get(name, defaults[name].default) for name in
         ("start", "velocity", "jump_rate", "max_accel", "max_speed", "seed", "horizon")}
    max_speed = _within(f"{where}.max_speed", _number(f"{where}.max_speed", d["max_speed"]), 0.0,
                        MAX_TARGET_SPEED, "m/s")
    velocity = _vector(f"{where}.velocity", d["velocity"], 2)
    if math.hypot(*velocity) > max_speed:
        raise ValueError(f"{where}.velocity has speed {math.hypot(*velocity):.4g} m/s, above its max_speed "
                         f"{max_speed:g} m/s")
    target = ManoeuvringTarget(
        _position(f"{where}.start", d["start"]), velocity,
        _within(f"{where}.jump_rate", _number(f"{where}.jump_rate", d["jump_rate"]), 0.0, MAX_JUMP_RATE, "/s"),
        _within(f"{where}.max_accel", _number(f"{where}.max_accel", d["max_accel"]), 0.0, MAX_TARGET_ACCEL,
                "m/s^2"),
        max_speed, _integer(f"{where}.seed", d["seed"], 0, 2**63 - 1),
        _within(f"{where}.horizon", _number(f"{where}.horizon", d["horizon"]), *DURATION_RANGE, "s"))
    extent = target.horizontal_extent()
    if extent > MAX_HORIZONTAL:
        raise ValueError(f"{where} reaches |x| or |y| = {extent:.4g} m before its horizon {target.horizon:g} s, "
                         f"beyond {MAX_HORIZONTAL:g} m")
    return target


def target_knowledge(where: str, data: dict) -> tuple[str, tuple[float, float], str, int]:
    """The knowledge fields of ``data`` (module docstring), validated: ``target_knowledge``,
    ``measurement_noise``, ``prediction``, ``measurement_seed``; ``ValueError`` naming the field.

    Args:
        where: the name of ``data`` in error messages (``"scenario"``, ``"scenario_sampler"``).
        data: a dict holding some of the fields; missing ones take :data:`KNOWLEDGE_DEFAULTS`.
    """
    d = {**KNOWLEDGE_DEFAULTS, **{k: v for k, v in data.items() if k in KNOWLEDGE_DEFAULTS}}
    mode = d["target_knowledge"]
    if mode not in KNOWLEDGE_MODES:
        raise ValueError(f"{where}.target_knowledge must be one of {list(KNOWLEDGE_MODES)}, got {quoted(mode)}")
    if mode == "trajectory":
        given = sorted(set(data) & (set(KNOWLEDGE_DEFAULTS) - {"target_knowledge"}))
        if given:
            raise ValueError(f"{where}.{given[0]} applies only with target_knowledge 'measured' (the trajectory "
                             "is known exactly)")
    noise = _vector(f"{where}.measurement_noise", d["measurement_noise"], 2)
    for i, (value, unit) in enumerate(zip(noise, ("m", "m/s"))):
        _within(f"{where}.measurement_noise[{i}]", value, 0.0, MAX_MEASUREMENT_NOISE[i], unit)
    if d["prediction"] not in PREDICTION_MODELS:
        raise ValueError(f"{where}.prediction must be one of {list(PREDICTION_MODELS)}, got {quoted(d['prediction'])}")
    return mode, noise, d["prediction"], _integer(f"{where}.measurement_seed", d["measurement_seed"], 0, 2**63 - 1)


@dataclass(frozen=True)
class Scenario:
    """One flight: a target, a start position (at rest, level) and the plant's mismatch."""

    target: Target = field(default_factory=PeriodicTarget)
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass_scale: float = 1.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration: float = 8.0
    tolerance: float = 0.01
    target_knowledge: str = "trajectory"
    measurement_noise: tuple[float, float] = (0.0, 0.0)
    prediction: str = "constant_velocity"
    measurement_seed: int = 0

    MASS_SCALE_RANGE = (0.5, 2.0)
    MAX_WIND = 5.0
    MAX_DURATION = DURATION_RANGE[1]

    @classmethod
    def from_dict(cls, data: Any) -> Scenario:
        """Validate a scenario dict (see the module docstring) and build it."""
        _check_keys("scenario", data, set(PAPER_SCENARIO) | set(KNOWLEDGE_DEFAULTS))
        knowledge = target_knowledge("scenario", data)
        d = {**PAPER_SCENARIO, **data}
        mass_scale = _number("scenario.mass_scale", d["mass_scale"])
        lo, hi = cls.MASS_SCALE_RANGE
        if not lo <= mass_scale <= hi:
            raise ValueError(f"scenario.mass_scale must be in [{lo}, {hi}], got {mass_scale}")
        wind = _vector("scenario.wind", d["wind"], 3)
        if max(abs(w) for w in wind) > cls.MAX_WIND:
            raise ValueError(f"scenario.wind entries must be in [-{cls.MAX_WIND}, {cls.MAX_WIND}] N, got {list(wind)}")
        duration = _within("scenario.duration", _number("scenario.duration", d["duration"]), *DURATION_RANGE, "s")
        tolerance = _within("scenario.tolerance", _number("scenario.tolerance", d["tolerance"]), *TOLERANCE_RANGE,
                            "m")
        target = target_from_dict(d["target"])
        start = _position("scenario.start", d["start"])
        distance = math.dist(start, target.position(0.0))
        if distance > MAX_START_DISTANCE:
            raise ValueError(f"scenario.start is {distance:.4g} m from the target at t = 0, farther than "
                             f"{MAX_START_DISTANCE:g} m")
        if isinstance(target, LineTarget):
            z_end = target.start[2] + target.velocity[2] * duration
            if not 0.0 <= z_end <= MAX_ALTITUDE:
                raise ValueError(f"scenario.target.velocity[2] takes the line target to z = {z_end:.4g} m at the "
                                 f"end of the {duration:g} s flight, outside [0, {MAX_ALTITUDE:g}] m")
        if isinstance(target, ManoeuvringTarget) and target.horizon < duration:
            raise ValueError(f"scenario.target.horizon ({target.horizon:g} s) must cover the {duration:g} s flight")
        return cls(target, start, mass_scale, wind, duration, tolerance, *knowledge)

    def to_dict(self) -> dict[str, Any]:
        data = {"target": self.target.to_dict(), "start": list(self.start), "mass_scale": self.mass_scale,
                "wind": list(self.wind), "duration": self.duration, "tolerance": self.tolerance}
        if self.target_knowledge != "trajectory":
            data.update(target_knowledge=self.target_knowledge, measurement_noise=list(self.measurement_noise),
                        prediction=self.prediction, measurement_seed=self.measurement_seed)
        return data

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    def initial_state(self) -> np.ndarray:
        x = np.zeros(12)
        x[:3] = self.start
        return x


SAMPLER_PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "wide": {"start_distance_range": (0.5, 15.0), "kind_weights": (0.35, 0.15, 0.25, 0.25, 0.0),
             "line_speed_range": (0.0, 7.0), "duration": 12.0},
    "pursuit": {"kind_weights": (0.0, 0.0, 0.0, 0.0, 1.0), "duration": 12.0, "target_knowledge": "measured",
                "prediction": "constant_acceleration"},
}
"""Named :class:`ScenarioSampler` field sets (see its docstring)."""


def paper_scenario() -> Scenario:
    """The paper's experiment: a 5 m circle of period 5 s at 0.5 m altitude, start at the origin."""
    return Scenario.from_dict(PAPER_SCENARIO)


def as_scenario(value: Scenario | dict | None) -> Scenario:
    """A :class:`Scenario` from a scenario, a dict, or ``None`` (the paper's)."""
    if value is None:
        return paper_scenario()
    if isinstance(value, Scenario):
        return value
    return Scenario.from_dict(value)


@dataclass(frozen=True)
class ScenarioSampler:
    """Draws random scenarios for learning, seeded by the caller's ``numpy.random.Generator``.

    Ranges (uniform unless said otherwise):

    ===================  ===============================================================
    target kind          ``kind_weights`` (circle, lemniscate, line, point, manoeuvre), default
                         50/20/20/10/0 %
    radius               ``radius_range`` (m), default [2, 6]
    period               from a peak target acceleration drawn in ``peak_accel_range`` (m/s^2),
                         default [1, 6], and a peak speed of at most ``max_speed`` (7 m/s);
                         the sign (direction) is +/- with equal odds
    altitude             ``altitude_range`` (m), default [0.2, 2]
    center               each coordinate in [-center_span, center_span] (m), default 2
    phase                [0, 2 pi)
    line                 starts 2..8 m away at an altitude in the range; speed in
                         ``line_speed_range`` (m/s), default [0.5, 3]
    point                2..8 m away
    manoeuvre            starts as a line (2..8 m away, speed in ``line_speed_range``), jumps at a
                         rate in ``manoeuvre_rate_range`` (1/s), default [0.2, 1], with a
                         ``max_accel`` in ``manoeuvre_accel_range`` (m/s^2), default [1, 4], the
                         speed limit ``max_speed``, a drawn seed and the flight as its horizon
    knowledge            ``target_knowledge`` (default ``"trajectory"``); with ``"measured"``,
                         ``measurement_noise`` and ``prediction`` as given and a drawn
                         ``measurement_seed``
    start                ``start_distance_range`` ``None`` (default): the origin (as the paper);
                         a pair (m): a distance drawn in it from the target at t = 0, in a random
                         horizontal direction, at the target's altitude
    mass_scale           ``mass_scale_range``, default [0.8, 1.2]
    wind                 each axis of the horizontal force in [-wind_max, wind_max] N, default 0.3
    duration, tolerance  ``duration`` (default 8 s), ``tolerance`` (default 0.01 m)
    ===================  ===============================================================

    These ranges make flights differ in length and in how hard the controller must push early, while
    every target stays within what the quadrotor can follow (the paper's circle, 7.9 m/s^2 and
    6.3 m/s, is harder than any of them). How much ``t_o`` matters on them, and whether a scenario's
    features predict the best one, is what ``python evaluate.py landscape`` measures
    (``docs/landscape.md``).

    Named presets (:data:`SAMPLER_PRESETS`, :meth:`preset`; ``scenario_sampler: wide`` or
    ``{preset: wide, ...}`` in an env config, ``--sampler wide`` on the command line): ``default``
    (the fields' defaults) and ``wide``, chases whose length varies widely: starts 0.5-15 m from
    the target, a quarter of the targets static (points) and lines of 0-7 m/s, 12-s flights so
    that the long chases can finish; ``pursuit``, manoeuvring targets only, known by measurement
    (no noise) and predicted with a constant acceleration, in 12-s flights.
    """

    radius_range: tuple[float, float] = (2.0, 6.0)
    peak_accel_range: tuple[float, float] = (1.0, 6.0)
    max_speed: float = 7.0
    altitude_range: tuple[float, float] = (0.2, 2.0)
    center_span: float = 2.0
    mass_scale_range: tuple[float, float] = (0.8, 1.2)
    wind_max: float = 0.3
    duration: float = 8.0
    tolerance: float = 0.01
    kind_weights: tuple[float, float, float, float, float] = (0.5, 0.2, 0.2, 0.1, 0.0)
    line_speed_range: tuple[float, float] = (0.5, 3.0)
    start_distance_range: tuple[float, float] | None = None
    manoeuvre_rate_range: tuple[float, float] = (0.2, 1.0)
    manoeuvre_accel_range: tuple[float, float] = (1.0, 4.0)
    target_knowledge: str = "trajectory"
    measurement_noise: tuple[float, float] = (0.0, 0.0)
    prediction: str = "constant_velocity"

    @classmethod
    def preset(cls, name: str, **changes: Any) -> ScenarioSampler:
        """The named preset (:data:`SAMPLER_PRESETS`) with ``changes`` to its fields."""
        if name not in SAMPLER_PRESETS:
            raise ValueError(f"scenario_sampler preset must be one of {sorted(SAMPLER_PRESETS)}, got {quoted(name)}")
        return cls(**{**SAMPLER_PRESETS[name], **changes})

    def __post_init__(self) -> None:
        """Every range a pair ``low <= high`` inside the scenario plausibility bounds (module
        docstring), so that every draw is a valid scenario; ``ValueError`` naming the field."""
        where = "scenario_sampler"
        bounds = {"radius_range": (1e-6, MAX_HORIZONTAL, "m"), "peak_accel_range": (1e-6, 1e3, "m/s^2"),
                  "altitude_range": (0.0, MAX_ALTITUDE, "m"), "mass_scale_range": (*Scenario.MASS_SCALE_RANGE, ""),
                  "manoeuvre_rate_range": (0.0, MAX_JUMP_RATE, "/s"),
                  "manoeuvre_accel_range": (0.0, MAX_TARGET_ACCEL, "m/s^2")}
        for name, (low, high, unit) in bounds.items():
            pair = _vector(f"{where}.{name}", getattr(self, name), 2)
            for i, v in enumerate(pair):
                _within(f"{where}.{name}[{i}]", v, low, high, unit)
            if pair[0] > pair[1]:
                raise ValueError(f"{where}.{name} needs low <= high, got {list(pair)}")
        _within(f"{where}.max_speed", _number(f"{where}.max_speed", self.max_speed), 1e-6, MAX_TARGET_SPEED, "m/s")
        _within(f"{where}.center_span", _number(f"{where}.center_span", self.center_span), 0.0, MAX_HORIZONTAL, "m")
        _within(f"{where}.wind_max", _number(f"{where}.wind_max", self.wind_max), 0.0, Scenario.MAX_WIND, "N")
        _within(f"{where}.duration", _number(f"{where}.duration", self.duration), *DURATION_RANGE, "s")
        _within(f"{where}.tolerance", _number(f"{where}.tolerance", self.tolerance), *TOLERANCE_RANGE, "m")
        weights = _vector(f"{where}.kind_weights", self.kind_weights, len(TARGET_KINDS))
        if min(weights) < 0 or sum(weights) <= 0:
            raise ValueError(f"{where}.kind_weights ({', '.join(TARGET_KINDS)}) must be >= 0 with a positive "
                             f"sum, got {list(weights)}")
        knowledge = {"target_knowledge": self.target_knowledge, "prediction": self.prediction,
                     "measurement_noise": list(self.measurement_noise)}
        target_knowledge(where, {k: v for k, v in knowledge.items()
                                 if self.target_knowledge != "trajectory" or v != KNOWLEDGE_DEFAULTS[k]})
        speeds = _vector(f"{where}.line_speed_range", self.line_speed_range, 2)
        for i, v in enumerate(speeds):
            _within(f"{where}.line_speed_range[{i}]", v, 0.0, MAX_TARGET_SPEED, "m/s")
        if speeds[0] > speeds[1]:
            raise ValueError(f"{where}.line_speed_range needs low <= high, got {list(speeds)}")
        farthest = math.hypot(math.sqrt(2.0) * self.center_span + self.radius_range[1], self.altitude_range[1])
        if self.start_distance_range is not None:
            starts = _vector(f"{where}.start_distance_range", self.start_distance_range, 2)
            for i, v in enumerate(starts):
                _within(f"{where}.start_distance_range[{i}]", v, 0.0, MAX_START_DISTANCE, "m")
            if starts[0] > starts[1]:
                raise ValueError(f"{where}.start_distance_range needs low <= high, got {list(starts)}")
            farthest = starts[1]
        if farthest > MAX_START_DISTANCE:
            raise ValueError(f"{where}: center_span and radius_range put targets up to {farthest:.4g} m from the start, "
                             f"farther than {MAX_START_DISTANCE:g} m")

    def sample_dict(self, rng: np.random.Generator) -> dict[str, Any]:
        weights = np.asarray(self.kind_weights, float)
        kind = rng.choice(list(TARGET_KINDS), p=weights / weights.sum())
        altitude = float(rng.uniform(*self.altitude_range))
        if kind in ("circle", "lemniscate"):
            radius = float(rng.uniform(*self.radius_range))
            # Peak acceleration r w^2 on the circle and about 2 r w^2 on the figure-eight; peak speed r w
            # (circle) and about 1.2 r w (figure-eight). Targets a quadrotor cannot follow teach nothing.
            accel_factor, speed_factor = (1.0, 1.0) if kind == "circle" else (2.0, 1.2)
            omega = min(math.sqrt(float(rng.uniform(*self.peak_accel_range)) / (accel_factor * radius)),
                        self.max_speed / (speed_factor * radius))
            period = 2 * math.pi / omega * float(rng.choice([-1.0, 1.0]))
            target = {"kind": str(kind), "radius": radius, "period": period,
                      "altitude": altitude, "center": [float(c) for c in rng.uniform(-self.center_span, self.center_span, 2)],
                      "phase": float(rng.uniform(0, 2 * math.pi))}
        else:
            distance = float(rng.uniform(2.0, 8.0))
            bearing = float(rng.uniform(0, 2 * math.pi))
            where = [distance * math.cos(bearing), distance * math.sin(bearing), altitude]
            if kind in ("line", "manoeuvre"):
                heading = float(rng.uniform(0, 2 * math.pi))
                speed = float(rng.uniform(*self.line_speed_range))
                velocity = [speed * math.cos(heading), speed * math.sin(heading)]
                if kind == "line":
                    target = {"kind": "line", "start": where, "velocity": velocity + [0.0]}
                else:
                    target = self._manoeuvre(rng, where, velocity)
            else:
                target = {"kind": "point", "position": where}
        wind = [float(w) for w in rng.uniform(-self.wind_max, self.wind_max, 2)] + [0.0]
        mass_scale = float(rng.uniform(*self.mass_scale_range))
        start = [0.0, 0.0, 0.0]
        if self.start_distance_range is not None:  # drawn last: the default sampler's draws stay as they were
            distance = float(rng.uniform(*self.start_distance_range))
            bearing = float(rng.uniform(0, 2 * math.pi))
            x, y, z = target_from_dict(target).position(0.0)
            start = [float(x) + distance * math.cos(bearing), float(y) + distance * math.sin(bearing), float(z)]
        data = {"target": target, "start": start, "mass_scale": mass_scale,
                "wind": wind, "duration": self.duration, "tolerance": self.tolerance}
        if self.target_knowledge != "trajectory":  # drawn last, as the start
            data.update(target_knowledge=self.target_knowledge, measurement_noise=list(self.measurement_noise),
                        prediction=self.prediction, measurement_seed=int(rng.integers(2**63 - 1)))
        return data

    def _manoeuvre(self, rng: np.random.Generator, start: list[float], velocity: list[float]) -> dict[str, Any]:
        """A manoeuvring target's dict from ``start`` and ``velocity``, drawn as the docstring says; its
        speed limit covers its start speed, and its horizon is the flight."""
        return {"kind": "manoeuvre", "start": start, "velocity": velocity,
                "jump_rate": float(rng.uniform(*self.manoeuvre_rate_range)),
                "max_accel": float(rng.uniform(*self.manoeuvre_accel_range)),
                "max_speed": max(self.max_speed, math.hypot(*velocity)), "seed": int(rng.integers(2**63 - 1)),
                "horizon": self.duration}

    def sample(self, rng: np.random.Generator) -> Scenario:
        return Scenario.from_dict(self.sample_dict(rng))
