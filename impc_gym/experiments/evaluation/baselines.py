"""The fixed controllers a learned ``t_o`` is compared against, under the package's two protocols.

* ``shared`` (shared weights, the structure ablation): the LQR flies the cascade MPC's ``damped``
  weights, the NMPC its defaults (whose ``q`` and ``q_v`` are the cascade's; its ``r`` weighs rotor
  inputs, another unit), IMPC the paper's ``alpha`` and ``q_i``. A difference between two of them is
  the control law's with the weights held (as far as the laws share weights).
* ``tuned`` (each tuned, the fair comparison): every controller flies its preset of the tuning
  protocol (:mod:`impc_gym.experiments.tuning.tuning`: one objective, the same tuning scenarios and the same number of
  flights for each), and IMPC its best fixed ``J_i`` (``t_o``, ``alpha`` and ``q_i`` tuned on top of
  the tuned MPC or NMPC). A difference between two of them is the control law's, each at its best.

:data:`COMPARISONS` are the paired differences every table reports under both protocols, in
:data:`METRICS` scored as the tuning objective scores a flight (:func:`flight_score`), so a flight that
never reaches or settles counts, with its penalty, instead of dropping out of the mean.
"""

from __future__ import annotations

import dataclasses

from impc_gym.controllers import NMPC_PRESETS, PRESETS, Controller, MPCSettings, NMPCSettings, make_controller

UNREACHED_PENALTY = 1.0
"""Seconds added to the duration of a flight that never reaches (or never settles): worse than
reaching (settling) at its last step."""
CRASH_FACTOR = 2.0
"""A crash scores this many times its flight's duration: worse than any flight that did not crash."""


@dataclasses.dataclass(frozen=True)
class Baseline:
    """One fixed controller of a protocol.

    Attributes:
        controller: its :func:`~impc_gym.controllers.make_controller` name.
        family: ``"cascade"`` (a preset of :data:`~impc_gym.controllers.PRESETS`) or ``"nmpc"``
            (:data:`~impc_gym.controllers.NMPC_PRESETS`).
        preset: the preset it flies.
    """

    controller: str
    family: str
    preset: str

    @property
    def settings(self) -> MPCSettings | NMPCSettings:
        return (NMPC_PRESETS if self.family == "nmpc" else PRESETS)[self.preset]

    def build(self) -> Controller:
        return make_controller(self.controller, settings=self.settings)


ROLES = ("lqr", "mpc", "best_ji", "nmpc", "nmpc_best_ji")
"""The baselines of a protocol: LQR, cascade MPC, the cascade's best fixed ``J_i``, NMPC, the NMPC's."""
ROLE_LABELS = {"lqr": "LQR", "mpc": "MPC", "best_ji": "best fixed J_i", "nmpc": "NMPC",
               "nmpc_best_ji": "NMPC best fixed J_i"}
PROTOCOLS: dict[str, dict[str, Baseline]] = {
    "shared": {"lqr": Baseline("lqr", "cascade", "damped"), "mpc": Baseline("mpc", "cascade", "damped"),
               "best_ji": Baseline("impc", "cascade", "damped"), "nmpc": Baseline("nmpc", "nmpc", "default"),
               "nmpc_best_ji": Baseline("nmpc-impc", "nmpc", "default")},
    "tuned": {"lqr": Baseline("lqr", "cascade", "tuned_lqr"), "mpc": Baseline("mpc", "cascade", "tuned"),
              "best_ji": Baseline("impc", "cascade", "tuned_impc"), "nmpc": Baseline("nmpc", "nmpc", "tuned"),
              "nmpc_best_ji": Baseline("nmpc-impc", "nmpc", "tuned_impc")},
}
"""Each protocol's baselines by role. The shared IMPCs fly the paper's ``alpha`` and ``q_i`` at the
``t_o`` their table states (chosen on the tuning set in ``evaluate.py policies --scenarios``, the paper's 2.4
on the paper circle)."""
PROTOCOL_LABELS = {"shared": "shared weights", "tuned": "each tuned"}
COMPARISONS = (("mpc", "lqr"), ("nmpc", "mpc"), ("best_ji", "mpc"), ("nmpc_best_ji", "nmpc"))
"""The paired differences ``first - second`` every table reports (negative: the first is faster)."""
METRICS = ("flight_time", "settling_time")
"""First crossing of the tolerance ball (the paper's flight time) and settling time (the tuning
objective)."""


def flight_score(time: float | None, crashed: bool, duration: float) -> float:
    """A flight's score in one of :data:`METRICS`, s: ``time``, or with the penalty of a flight that
    never got there (``time`` ``None``) or crashed (see :data:`UNREACHED_PENALTY`, :data:`CRASH_FACTOR`).
    For flights longer than :data:`UNREACHED_PENALTY` (every sampler's are) a crash scores worse than
    any flight without one, and a flight that never got there worse than any that did."""
    if crashed:
        return CRASH_FACTOR * duration
    return duration + UNREACHED_PENALTY if time is None else float(time)

