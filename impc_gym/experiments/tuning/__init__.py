"""Controller tuning (``tune.py``): the protocol that produced the shipped presets (:mod:`.tuning`).
Its own room, because tuning the controllers is a separate job from training agents or evaluating
them, run rarely and by maintainers."""
