"""Evaluation (``evaluate.py paper`` and ``evaluate.py policies``): the baselines (:mod:`.baselines`), the
paper reproduction (:mod:`.reproduction`), and learned ``t_o`` policies scored against them: finding
and loading a policy (:mod:`.policies`), one scenario's flights (:mod:`.evaluation_flights`), the
contextual ceilings (:mod:`.contextual`), the summary and tables (:mod:`.evaluation_report`), and the
driver (:mod:`.policy_eval`). One room, because a user evaluates, and these modules serve only that."""
