"""Studies (``evaluate.py landscape`` and ``evaluate.py knowledge-cost``): how much a per-scenario
``t_o`` could gain and whether a predictor could capture it (the landscape: :mod:`.landscape` runs it,
:mod:`.landscape_flights` flies one scenario, :mod:`.landscape_analysis` computes the table,
:mod:`.landscape_report` writes and formats it), and what not knowing the target's future costs
(:mod:`.knowledge_cost`). One room for the questions asked of the controllers, apart from evaluation."""
