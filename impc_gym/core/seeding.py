"""The random-number streams of training and evaluation, all children of one seed.

Every stream is ``numpy.random.SeedSequence(seed, spawn_key=(STREAM, ...))`` with its own first
spawn-key word, so that no two of them coincide whatever the seeds are:

==================  ==============================  =========================================================
stream              spawn key                       what it draws
==================  ==============================  =========================================================
:data:`AGENT`       ``(AGENT,)``                    ``train.py``'s agent seed (exploration, network init)
:data:`TRAIN`       ``(TRAIN, step)``               ``train.py``'s env seed of a (re)start at ``step``
:data:`EVAL`        ``(EVAL,)``                     ``train.py``'s held-out scenarios of ``--eval-every``
:data:`TEST`        ``(TEST,)``                     ``evaluate.py policies --scenarios random:N``
:data:`TUNE`        ``(TUNE,)``                     ``evaluate.py``'s tuning set (the best fixed ``t_o``) and
                                                    ``impc-tune``'s tuning scenarios
:data:`SAMPLER`     ``(SAMPLER, trials)``           ``impc-tune``'s Optuna sampler after ``trials`` complete trials
:data:`VALIDATE`    ``(VALIDATE,)``                 ``impc-tune``'s validation scenarios of the chosen trial
==================  ==============================  =========================================================
"""

from __future__ import annotations

import numpy as np

AGENT = 0xA6E7
TRAIN = 0x7241
EVAL = 0xE7A1
TEST = 0x7E57
TUNE = 0x7E4E
SAMPLER = 0x5A3E
VALIDATE = 0x7A1D
MAX_SEED = 2**64 - 1
"""Largest ``--seed`` (any non-negative integer would do for ``SeedSequence``; a bound keeps seeds
printable and the same width in every file)."""


def stream_rng(seed: int, *key: int) -> np.random.Generator:
    """The generator of stream ``key`` (e.g. ``(TEST,)``) of ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key)))


def stream_seed(seed: int, *key: int, bits: int = 64) -> int:
    """An integer seed (``bits`` 32 or 64) drawn from stream ``key`` of ``seed``, for the APIs that take
    one (``env.reset(seed=...)``, stable-baselines3's ``seed``)."""
    dtype = {32: np.uint32, 64: np.uint64}[bits]
    state = np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key)).generate_state(1, dtype)
    return int(state[0])
