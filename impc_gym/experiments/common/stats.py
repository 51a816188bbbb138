"""Bootstrap statistics of paired per-scenario samples: a mean and a share of a gain, each with its
95 % BCa interval, the scenarios resampled together so that differences stay paired; and the
binomial interval of a rate (crashes, reached flights), which a bootstrap cannot give: 0 crashes
in 200 flights resample to the point interval [0, 0], while the rate is only bounded below 1.9 %.

``scipy.stats`` is imported where an interval is computed: it takes more than a second to import,
which every command and every worker process of an evaluation would pay at its start, most of them
without computing an interval (a worker flies flights, ``train.py`` trains).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

N_BOOT = 9999


def _interval(samples: tuple[np.ndarray, ...], statistic, n: int, seed: int) -> tuple[float | None, float | None]:
    """95 % BCa interval of ``statistic`` over the paired ``samples`` (resampled together, scenario by
    scenario). A sample without spread (every flight reached, say) has a point interval: each
    resample gives the same value, and BCa's acceleration would divide by zero."""
    if samples[0].size < 2 or all(np.ptp(x) == 0 for x in samples):
        value = float(statistic(*samples, axis=-1))
        return value, value
    from scipy.stats import DegenerateDataWarning, bootstrap  # heavy to import (module docstring)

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
    """Mean of the finite values of ``x`` with its 95 % BCa bootstrap interval; ``None`` when there are
    none. A paired difference is the mean of the per-scenario differences.

    Args:
        x: the values (``None`` and non-finite ones are left out).
        n: bootstrap resamples.
        seed: of the resampling, so the interval is reproducible.
    """
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], float)
    if x.size == 0:
        return None
    lo, hi = _interval((x,), np.mean, n, seed)
    return {"mean": float(x.mean()), "lo": lo, "hi": hi, "n": int(x.size)}


def _share(pol: np.ndarray, best: np.ndarray, orc: np.ndarray, axis: int = -1) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return (pol.mean(axis) - best.mean(axis)) / (orc.mean(axis) - best.mean(axis))


def gain_share(pol, best, orc, n: int = N_BOOT, seed: int = 0) -> dict | None:
    """``(mean pol - mean best) / (mean oracle - mean best)`` with a paired 95 % BCa bootstrap interval
    (the three rewards of a scenario are resampled together).

    Args:
        pol, best, orc: per scenario, the rewards of the policy, the best fixed choice and the oracle.
        n: bootstrap resamples.
        seed: of the resampling.
    """
    a = np.array([pol, best, orc], float)
    if a.shape[1] == 0:
        return None
    if not a[2].mean() - a[1].mean() > 1e-12:
        return {"mean": None, "lo": None, "hi": None, "n": int(a.shape[1]), "note": "oracle gain is zero"}
    lo, hi = _interval(tuple(a), _share, n, seed)
    return {"mean": float(_share(*a)), "lo": lo, "hi": hi, "n": int(a.shape[1])}


def above_zero(stat: dict | None) -> bool:
    """Whether the interval of a :func:`bootstrap_mean`-style dict lies above 0: ``False`` for a
    missing statistic or a missing lower bound, so that an interval too few samples leave open never
    counts as evidence.

    Args:
        stat: ``{"mean", "lo", "hi"}`` or ``None``.
    """
    return bool(stat) and stat.get("lo") is not None and stat["lo"] > 0


def format_interval(stat: dict | None, fmt: str = "{:.2f}") -> str:
    """``mean [lo, hi]`` of a :func:`bootstrap_mean`-style dict for a table, each number by ``fmt``;
    ``—`` for a missing statistic or a missing bound (an interval of too few samples).

    Args:
        stat: ``{"mean", "lo", "hi"}`` or ``None``.
        fmt: the format of each number.
    """
    if not stat or stat.get("mean") is None:
        return "—"

    def bound(value):
        return "—" if value is None else fmt.format(value)

    return f"{fmt.format(stat['mean'])} [{bound(stat.get('lo'))}, {bound(stat.get('hi'))}]"


def rate_interval(k: int, n: int) -> dict:
    """The rate ``k / n`` of an event (a crash, say) with its 95 % Wilson score interval (``scipy.stats.binomtest``).

    Args:
        k: how many of the ``n`` flights had the event.
        n: the flights (``>= 1``).
    """
    if not (isinstance(n, (int, np.integer)) and isinstance(k, (int, np.integer)) and 0 <= k <= n and n >= 1):
        raise ValueError(f"a rate needs integers 0 <= k <= n, n >= 1; got k={k!r}, n={n!r}")
    from scipy.stats import binomtest  # heavy to import (module docstring)

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=0.95, method="wilson")
    return {"k": int(k), "n": int(n), "rate": k / n, "lo": float(ci.low), "hi": float(ci.high)}


def count_of(stat: dict, name: str) -> int:
    """The number of events behind a :func:`bootstrap_mean` of 0/1 values (``mean * n``), checked whole.

    Args:
        stat: ``{"mean", "n", ...}`` of a rate.
        name: what it is, for the error.
    """
    k = stat["mean"] * stat["n"]
    if abs(k - round(k)) > 1e-6:
        raise ValueError(f"{name}: mean {stat['mean']!r} of n = {stat['n']!r} is not a count over n flights")
    return int(round(k))


def format_rate(k: int, n: int) -> str:
    """``k/n (rate % [lo, hi])`` for a table: a count with its rate and 95 % Wilson interval, in %
    (``—`` without flights).

    Args:
        k: the events.
        n: the flights.
    """
    if n == 0:
        return "—"
    r = rate_interval(k, n)
    return f"{k}/{n} ({100 * r['rate']:.1f} % [{100 * r['lo']:.1f}, {100 * r['hi']:.1f}])"


def format_rate_stat(stat: dict | None, name: str) -> str:
    """:func:`format_rate` of a :func:`bootstrap_mean` of 0/1 values (its count recovered by
    :func:`count_of`); ``—`` for a missing statistic.

    Args:
        stat: ``{"mean", "n", ...}`` or ``None``.
        name: what it is, for the error of a mean that is no count.
    """
    if not stat:
        return "—"
    return format_rate(count_of(stat, name), int(stat["n"]))
