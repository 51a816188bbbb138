"""Statistics of paired samples: means with bootstrap intervals."""

from __future__ import annotations

import math
import warnings

import numpy as np

N_BOOT = 9999
"""Bootstrap resamples of an interval."""


def _interval(samples: tuple[np.ndarray, ...], statistic, n: int, seed: int) -> tuple[float | None, float | None]:
    """95 % BCa interval of ``statistic`` over the paired ``samples`` (resampled together, scenario by
    scenario). A sample without spread (every flight reached, say) has a point interval: each
    resample gives the same value, and BCa's acceleration would divide by zero."""
    from scipy.stats import bootstrap

    if samples[0].size < 2 or all(np.ptp(x) == 0 for x in samples):
        value = float(statistic(*samples, axis=-1))
        return value, value
    from scipy.stats import DegenerateDataWarning

    with warnings.catch_warnings():
        # a statistic that no resample changes (a policy that always flies the best fixed t_o, say)
        # has no BCa interval; it is the point interval below
        warnings.simplefilter("ignore", DegenerateDataWarning)
        warnings.simplefilter("ignore", RuntimeWarning)  # BCa's acceleration 0/0 on such a statistic
        res = bootstrap(samples, statistic, n_resamples=n, paired=True, vectorized=True, method="BCa",
                        confidence_level=0.95, rng=np.random.default_rng(seed))
    if np.ptp(res.bootstrap_distribution) == 0:
        value = float(res.bootstrap_distribution[0])
        return value, value
    lo, hi = (float(v) for v in (res.confidence_interval.low, res.confidence_interval.high))
    return (lo if math.isfinite(lo) else None), (hi if math.isfinite(hi) else None)


def bootstrap_mean(x, n: int = N_BOOT, seed: int = 0) -> dict | None:
    """Mean of the finite values of ``x`` with its 95 % BCa bootstrap interval (``n`` resamples).
    A paired difference is the mean of the per-scenario differences."""
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], float)
    if x.size == 0:
        return None
    lo, hi = _interval((x,), np.mean, n, seed)
    return {"mean": float(x.mean()), "lo": lo, "hi": hi, "n": int(x.size)}
