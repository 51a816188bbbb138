"""Training (``train.py``): one run of an agent (:mod:`.training`), its learning curves (:mod:`.curves`),
and many runs at once, a seed study or a hyperparameter search (:mod:`.sweeps`). One room, because a
user trains, and these modules serve only that."""
