"""What every experiment shares, so that no room imports another for it: the options of a long run
(:mod:`.options`), a training run's configuration and folder (:mod:`.run_config`, :mod:`.run_dir`),
tasks flown in parallel with their journal (:mod:`.tasks`), scenario sets (:mod:`.scenario_sets`),
statistics (:mod:`.stats`), ``t_o`` grids (:mod:`.grids`), the full-information ceilings
(:mod:`.ceilings`), Optuna search spaces (:mod:`.optuna_space`) and the compile warm-up (:mod:`.warmup`)."""
