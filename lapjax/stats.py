"""Statistics over seeds for learning curves, with censoring (host-side NumPy).

A seed whose evaluation never reaches a target within its budget is *censored*: its
"env steps to target" is only known to exceed the budget.  It is kept as ``inf``, never
dropped, so every statistic below is honest about it: a median or IQM that depends on a
censored seed is ``inf`` (reported as "not reached"), and bootstrap intervals take their
ends with the ``lower``/``higher`` percentile rules, so an ``inf`` end means the data
cannot bound that side.

* :func:`first_reach` -- env steps (or any x) of the first evaluation at or above a
  threshold, ``inf`` if none;
* :func:`iqm` -- interquartile mean (Agarwal et al. 2021): the mean of the middle 50 %
  after trimming ``floor(n / 4)`` values at each end (scipy's ``trim_mean(x, 0.25)``);
* :func:`bootstrap_ci` -- percentile bootstrap over seeds of any statistic.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np


def first_reach(xs: Sequence[float], ys: Sequence[float], threshold: float) -> float:
    """The first ``x`` whose ``y >= threshold`` (curves in increasing ``x``), else inf."""
    for x, y in zip(xs, ys):
        if y >= threshold:
            return float(x)
    return math.inf


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: trim ``floor(n/4)`` smallest and largest, average the rest
    (``inf`` if a kept value is censored)."""
    v = np.sort(np.asarray(values, np.float64))
    if v.size == 0:
        return math.nan
    k = int(math.floor(0.25 * v.size))
    mid = v[k:v.size - k]
    return float(np.mean(mid)) if np.all(np.isfinite(mid)) else math.inf


def median(values: Sequence[float]) -> float:
    """Median that treats ``inf`` (censored) as larger than every finite value."""
    v = np.sort(np.asarray(values, np.float64))
    if v.size == 0:
        return math.nan
    n = v.size
    if n % 2:
        return float(v[n // 2])
    a, b = v[n // 2 - 1], v[n // 2]
    return float(a + (b - a) / 2) if np.isfinite(b) else math.inf


def bootstrap_ci(values: Sequence[float], stat: Callable = median, *, n_boot: int = 2000,
                 level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of ``stat`` over the seeds (resampled with replacement)."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, (n_boot, v.size))
    boots = np.array([stat(v[i]) for i in idx])
    a = (1.0 - level) / 2.0
    lo = float(np.percentile(boots, 100 * a, method="lower"))
    hi = float(np.percentile(boots, 100 * (1 - a), method="higher"))
    return lo, hi


def summarize_reach(values: Sequence[float], seed: int = 0) -> dict:
    """Median and IQM with 95 % bootstrap CIs and the count of seeds that got there."""
    v = [float(x) for x in values]
    return {
        "per_seed": v,
        "reached": int(sum(math.isfinite(x) for x in v)),
        "seeds": len(v),
        "median": median(v),
        "median_ci": bootstrap_ci(v, median, seed=seed),
        "iqm": iqm(v),
        "iqm_ci": bootstrap_ci(v, iqm, seed=seed),
    }


def finite_or_none(x):
    """JSON-friendly: NaN/inf -> None (inf means censored / not reached)."""
    if isinstance(x, (list, tuple)):
        return [finite_or_none(y) for y in x]
    if isinstance(x, dict):
        return {k: finite_or_none(y) for k, y in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
