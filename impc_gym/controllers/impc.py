"""The IMPC term both MPC families add to their stage weights: ``J_i``'s multiplier and how its time
is read.

``J_i = sum_k |e_k|^2 Q_i |exp(-alpha (t_k - t_o)) - 1|`` scales each stage's error weight by
``m_k = 1 + q_i |exp(-alpha (t_k - t_o)) - 1|``; ``q_i = 0`` gives the standard MPC. ``t_k`` is the
current flight time ``t`` (the paper's wording) or the stage's own time ``t + k dt``
(``time_reading="per_stage"``).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import casadi as ca

TimeReading = Literal["current", "per_stage"]
"""How ``t`` in ``J_i`` is read: the flight time at every stage, or each stage's own predicted time."""


class ImpcTerm(NamedTuple):
    """The IMPC term's run-time parameters, as a controller passes them to its compiled step."""

    t_o: float
    """The time the term is centred on, s."""
    alpha: float
    """The exponential's rate, 1/s."""
    q_i: float
    """The term's weight; 0 gives the standard MPC."""


def impc_weight(t, t_o, alpha, q_i):
    """The IMPC stage-weight multiplier ``1 + q_i |exp(-alpha (t - t_o)) - 1|`` (numbers or CasADi)."""
    return 1 + q_i * ca.fabs(ca.exp(-alpha * (t - t_o)) - 1)


def stage_multipliers(t, t_o, alpha, q_i, time_reading: TimeReading, step: float, stages: int, first: int = 0) -> list:
    """The multipliers ``m_k`` of ``stages`` stages (numbers or CasADi).

    Args:
        t: the flight time of the control step, s.
        t_o, alpha, q_i: the IMPC parameters.
        time_reading: ``"current"`` (every stage reads ``t``) or ``"per_stage"`` (stage ``k`` reads
            ``t + (k + first) step``).
        step: the prediction step, s.
        stages: how many multipliers.
        first: the node of the first multiplier (the cascade weighs node ``k`` with ``m_k``, the NMPC
            the end of stage ``k``, node ``k + 1``).
    """
    per_stage = time_reading == "per_stage"
    return [impc_weight(t + ((k + first) * step if per_stage else 0.0), t_o, alpha, q_i) for k in range(stages)]
