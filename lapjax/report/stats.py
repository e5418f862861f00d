"""Statistics over seeds for learning curves, with censoring (host-side NumPy).

A seed whose evaluation never reaches a target within its budget is *censored*: its
"env steps to target" is only known to exceed the budget.  It is kept as ``inf``, never
dropped, so every statistic below is honest about it: a median or IQM that depends on a
censored seed is ``inf`` (reported as "not reached"), and bootstrap intervals take their
ends with the ``lower``/``higher`` percentile rules, so an ``inf`` end means the data
cannot bound that side.

:func:`first_reach` (the first evaluation at or above a threshold, ``inf`` if none),
:func:`iqm` (the interquartile mean of Agarwal et al. 2021, scipy's ``trim_mean(x, 0.25)``)
and :func:`iqm_along` (vectorized), :func:`bootstrap_ci` and :func:`scipy_bootstrap_ci`
(percentile bootstrap over seeds, censoring-aware ends), :func:`censored_quantile` (``inf``
ordered above every finite value) and :func:`performance_profile`.  How the sweep report
uses them: docs/SWEEP_REPORT.md.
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
    v = np.asarray(values, np.float64).ravel()
    if v.size == 0:
        return math.nan
    return float(iqm_along(v))


def iqm_along(x, axis: int = -1) -> np.ndarray:
    """Interquartile mean of ``x`` along ``axis`` (``floor(n/4)`` trimmed at each end).

    Vectorized, so it serves as ``scipy.stats.bootstrap``'s statistic; an entry is
    ``inf`` when a kept value is ``inf`` (a censored seed in the middle half).
    """
    v = np.sort(np.moveaxis(np.asarray(x, np.float64), axis, -1), axis=-1)
    n = v.shape[-1]
    k = n // 4
    return np.mean(v[..., k:n - k], axis=-1)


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


def censored_quantile(values: Sequence[float], q: float) -> float:
    """The ``q`` quantile with linear interpolation between order statistics (NumPy's
    and scipy's default, Hyndman & Fan type 7), where ``inf`` sorts above every finite
    value: the answer is ``inf`` as soon as the interpolation uses an ``inf`` order
    statistic with a non-zero weight.  (``np.quantile`` answers ``nan`` there, from
    ``inf - inf``.)"""
    v = np.sort(np.asarray(values, np.float64).ravel())
    if v.size == 0 or np.isnan(v).any():
        return math.nan
    h = (v.size - 1) * float(q)
    lo = int(math.floor(h))
    hi = min(lo + 1, v.size - 1)
    t = h - lo
    if not np.isfinite(v[lo]) or (t > 0 and not np.isfinite(v[hi])):
        return math.inf
    return float(v[lo] + t * (v[hi] - v[lo])) if t > 0 else float(v[lo])


def scipy_bootstrap_ci(values: Sequence[float], statistic: Callable = iqm_along, *,
                       n_resamples: int = 9999, level: float = 0.95,
                       seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of a vectorized ``statistic`` over seeds, by
    ``scipy.stats.bootstrap(..., method="percentile", rng=np.random.default_rng(seed))``.

    With no ``inf`` in the bootstrap distribution this is scipy's own interval.  When
    censored seeds (``inf``) make some resampled statistics ``inf``, the ends are the
    :func:`censored_quantile` of scipy's bootstrap distribution: the upper end is
    ``inf`` when more than about ``(1 - level) / 2`` of the resamples (2.5 % at 95 %)
    are censored, the lower end when more than about ``(1 + level) / 2`` are (97.5 %),
    i.e. the data cannot bound that side.  Fewer than two seeds give no interval:
    ``(nan, nan)``.
    """
    import warnings

    from scipy import stats as sps

    v = np.asarray(values, np.float64).ravel()
    if v.size < 2:
        return math.nan, math.nan
    with warnings.catch_warnings():
        # inf resamples: scipy's std of the distribution and its own quantile warn
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("ignore", sps.DegenerateDataWarning)
        res = sps.bootstrap((v,), statistic, n_resamples=n_resamples, vectorized=True,
                            confidence_level=level, method="percentile",
                            rng=np.random.default_rng(seed))
    dist = np.asarray(res.bootstrap_distribution, np.float64)
    if np.all(np.isfinite(dist)):
        ci = res.confidence_interval
        return float(ci.low), float(ci.high)
    a = (1.0 - level) / 2.0
    return censored_quantile(dist, a), censored_quantile(dist, 1.0 - a)


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """``P(X > Y)`` of one seed of X against one of Y (Agarwal et al. 2021, the
    Mann-Whitney U statistic over ``len(x) * len(y)``): the fraction of pairs in which X's
    value is larger, a tie counting one half.  ``inf`` (a censored seed) is larger than
    every finite value and ties with ``inf``; for "fewer env steps is better" pass the
    values negated (``-inf`` then ranks below every finite value)."""
    a, b = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    if a.size == 0 or b.size == 0:
        return math.nan
    return float(_poi_along(a, b))


def _poi_along(u, v, axis: int = -1):
    """P(U > V) over all pairs along ``axis`` (ties one half); batched over the rest."""
    u, v = np.moveaxis(u, axis, -1), np.moveaxis(v, axis, -1)
    a, b = u[..., :, None], v[..., None, :]
    return np.mean((a > b) + 0.5 * (a == b), axis=(-2, -1))


def probability_of_improvement_ci(x: Sequence[float], y: Sequence[float], *,
                                  n_resamples: int = 9999, level: float = 0.95,
                                  seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of :func:`probability_of_improvement`, the seeds of X and
    of Y resampled independently (stratified, ``scipy.stats.bootstrap`` with two samples,
    ``paired=False``); fewer than two seeds on a side: ``(nan, nan)``."""
    from scipy import stats as sps

    a = np.asarray(x, np.float64).ravel()
    b = np.asarray(y, np.float64).ravel()
    if a.size < 2 or b.size < 2:
        return math.nan, math.nan

    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sps.DegenerateDataWarning)  # all pairs equal
        res = sps.bootstrap((a, b), _poi_along, n_resamples=n_resamples, vectorized=True,
                            paired=False, confidence_level=level, method="percentile",
                            rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def performance_profile(scores: Sequence[float], taus: Sequence[float]) -> np.ndarray:
    """Fraction of runs whose score is strictly above each ``tau`` (Agarwal et al. 2021's
    run-score distribution: ``P(score > tau)``)."""
    s = np.asarray(scores, np.float64).ravel()
    t = np.asarray(taus, np.float64).ravel()
    if s.size == 0:
        return np.full(t.shape, math.nan)
    return (s[None, :] > t[:, None]).mean(axis=1)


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




def rank_test_p(x: Sequence[float], y: Sequence[float]) -> float:
    """Exact two-sided p of the Mann-Whitney (Wilcoxon rank-sum) test of X against Y,
    ties and ``inf`` (censored seeds) included: the share of the C(n + m, n) splits of the
    pooled seeds whose U is at least as far from nm/2 as the observed one.  With complete
    separation of n and m seeds it is ``2 / C(n + m, n)`` (10 vs 10: 1.1e-5; 2 vs 2:
    0.33).  Fewer than two seeds on a side, or a NaN: nan.

    Computed by counting subsets of the pooled mid-ranks by their sum (a dynamic
    programme, O((n + m) * n * rank sum)), not by enumerating splits: scipy's
    ``mannwhitneyu(method="exact")`` ignores ties, and ``permutation_test`` over every
    split took 3.8 s for 10 vs 10 seeds on this project's 2-core CPU (under load) against
    3 ms here; the tests check it against scipy's two exact tests and a direct count."""
    from scipy.stats import rankdata

    a = np.asarray(x, np.float64).ravel()
    b = np.asarray(y, np.float64).ravel()
    n, m = a.size, b.size
    if n < 2 or m < 2 or np.isnan(a).any() or np.isnan(b).any():
        return math.nan
    # doubled mid-ranks are integers; 2U = 2 R_a - n (n + 1), and |2U - nm| is the distance
    r2 = np.rint(2.0 * rankdata(np.concatenate([a, b]))).astype(np.int64)
    total = int(r2.sum())
    # ways[k, s]: subsets of k of the pooled seeds whose doubled ranks sum to s (float64 is
    # exact below 2**53 ways: C(n + m, n) for up to ~55 seeds in all)
    ways = np.zeros((n + 1, total + 1))
    ways[0, 0] = 1.0
    for r in r2:
        ways[1:, r:] += ways[:-1, : total + 1 - r].copy()
    sums = np.arange(total + 1)
    dist = np.abs(sums - n * (n + 1) - n * m)
    observed = abs(int(r2[:n].sum()) - n * (n + 1) - n * m)
    p = ways[n, dist >= observed].sum() / ways[n].sum()
    return float(min(p, 1.0))


def above_all(x: Sequence[float], y: Sequence[float]) -> int:
    """How many seeds of X are above every seed of Y (``inf`` above every finite value)."""
    a = np.asarray(x, np.float64).ravel()
    b = np.asarray(y, np.float64).ravel()
    return int(np.sum(a > b.max())) if b.size else int(a.size)


def separation(x: Sequence[float], y: Sequence[float]) -> tuple[str | None, str | None]:
    """``("k of n above all m", side)`` when every seed of one side beats every seed of the
    other (``side`` "a" for X, "b" for Y), else ``(None, None)``."""
    a = np.asarray(x, np.float64).ravel()
    b = np.asarray(y, np.float64).ravel()
    p = probability_of_improvement(a, b)
    if p == 1.0:
        return f"{above_all(a, b)} of {a.size} above all {b.size}", "a"
    if p == 0.0:
        return f"{above_all(b, a)} of {b.size} above all {a.size}", "b"
    return None, None


def p_cell(c: dict, names: tuple[str, str] | None = None) -> str:
    """A comparison (:func:`compare`'s dict, or any with ``p``, ``ci``, ``separation``) as
    a table cell: ``"P [lo, hi]"``; a complete separation as ``"P: k of n above all m"``
    (its interval is [1, 1] or [0, 0] whatever the seed counts), followed by the leading
    side's name from ``names`` (A's, B's) when given; ``"P [no interval]"`` with fewer
    than two seeds on a side."""
    if c.get("separation"):
        lead = "" if names is None else f" ({names[0] if c.get('ahead', 'a') == 'a' else names[1]})"
        return f"{c['p']:.2f}: {c['separation']}{lead}"
    lo, hi = c["ci"]
    if lo != lo or hi != hi:
        return f"{c['p']:.2f} [no interval]"
    return f"{c['p']:.2f} [{lo:.2f}, {hi:.2f}]"


def compare(x: Sequence[float], y: Sequence[float], *, level: float = 0.95,
            seed: int = 0) -> dict:
    """X against Y, as the benchmark tables print it: the probability of improvement
    ``p`` with its stratified-bootstrap ``ci``, the exact rank test's ``rank_p``, and
    ``separation``: ``"k of n above all m"`` when every seed of one side beats every seed
    of the other (the bootstrap interval is then [1, 1] or [0, 0] whatever the seed
    counts, so it is not printed), with ``ahead`` the side ("a" or "b"), else None.  ``separated``: the
    interval exists, excludes 1/2, and the rank test's p is below ``1 - level``; an
    interval that does not exist (fewer than two seeds on a side) is never separated."""
    a = np.asarray(x, np.float64).ravel()
    b = np.asarray(y, np.float64).ravel()
    p = probability_of_improvement(a, b)
    lo, hi = probability_of_improvement_ci(a, b, level=level, seed=seed)
    rank_p = rank_test_p(a, b)
    sep, ahead = separation(a, b)
    has_ci = math.isfinite(lo) and math.isfinite(hi)
    separated = bool(has_ci and not lo <= 0.5 <= hi and rank_p < 1.0 - level)
    return {"p": p, "ci": (lo, hi), "rank_p": rank_p, "separation": sep, "ahead": ahead,
            "separated": separated}
