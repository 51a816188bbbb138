"""The experiments: what a user runs with the package, one room per kind of run.

* :mod:`~impc_gym.experiments.common`: what every run shares (run options, run folders, tasks and
  their journal, scenario sets, statistics, grids, the full-information ceilings, the compile warm-up).
* :mod:`~impc_gym.experiments.evaluation`: ``evaluate.py``: the paper reproduction and the evaluation
  of learned ``t_o`` policies against the baselines.
* :mod:`~impc_gym.experiments.training`: ``train.py``: one training run, its curves, and sweeps of runs.
* :mod:`~impc_gym.experiments.tuning`: ``tune.py``: the controller tuning protocol.
* :mod:`~impc_gym.experiments.studies`: ``evaluate.py landscape`` and ``knowledge-cost``: studies of
  what ``t_o`` could gain and what not knowing the target's future costs.

Rooms import :mod:`~impc_gym.experiments.common` and, where a study reuses an evaluation's flights,
:mod:`~impc_gym.experiments.evaluation`; never the other way.
"""
