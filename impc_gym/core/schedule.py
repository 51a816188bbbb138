"""The IMPC schedule's action set, shared by the envs, the agents, the best fixed ``J_i`` and the
landscape study, so that a learned ``t_o`` and every fixed baseline choose from one set."""

T_O_RANGE = (0.5, 10.0)
"""Range of the action ``t_o``, s: the paper's values (1 to 10 s) and a little below."""
ALPHA_RANGE = (0.1, 2.0)
"""Range of ``alpha`` (1/s) in the ``"schedule"`` action: the paper's 0.5 with a factor 5 down and 4 up
(at 2 /s and ``t_o = 10`` s the early weight ``e^(alpha t_o)`` is already 5e8 times ``Q_i``)."""
Q_I_RANGE = (0.1, 10.0)
"""Range of ``Q_i`` in the ``"schedule"`` action: a decade either side of the default 1."""
DEFAULT_T_O_GRID = (0.5, 1.0, 1.5, 2.0, 2.4, 3.0, 4.0, 5.0, 7.0, 10.0)
"""The fixed ``t_o`` values, s, that the bandits pull and that the evaluation flies as fixed IMPC
baselines: the paper's five (1, 2, 2.4, 5, 10) and the points between them, over :data:`T_O_RANGE`."""
