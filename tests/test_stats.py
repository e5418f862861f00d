"""Censored statistics over seeds against scipy and hand-worked cases."""

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy import stats as sps

from lapjax import jsonout
from lapjax.report import stats


@given(st.lists(st.floats(0, 1e6, allow_nan=False), min_size=1, max_size=40))
def test_iqm_is_scipy_trim_mean_and_median_is_numpy(xs):
    assert stats.iqm(xs) == pytest.approx(sps.trim_mean(xs, 0.25), rel=1e-9, abs=1e-6)
    assert stats.median(xs) == pytest.approx(float(np.median(xs)), rel=1e-12, abs=1e-9)


def test_censored_seeds_are_kept_not_dropped():
    # 5 seeds, 2 never reached: the median is the 3rd smallest, the IQM keeps the middle
    # three (20k, 30k, inf) -> censored; dropping them would have said 15k / 15k
    v = [10e3, 20e3, 30e3, math.inf, math.inf]
    assert stats.median(v) == 30e3
    assert math.isinf(stats.iqm(v))
    s = stats.summarize_reach(v)
    assert s["reached"] == 3 and s["seeds"] == 5
    assert math.isinf(stats.median([1.0, math.inf]))
    assert math.isinf(stats.median([math.inf] * 3))
    assert stats.first_reach([10, 20, 30], [0.5, 0.96, 0.94], 0.95) == 20
    assert math.isinf(stats.first_reach([10, 20], [0.5, 0.9], 0.95))


def test_bootstrap_ci_matches_direct_resampling_and_covers():
    rng = np.random.default_rng(1)
    x = rng.normal(100.0, 10.0, 12)
    lo, hi = stats.bootstrap_ci(x, np.mean, n_boot=4000, seed=3)
    # the same resamples, done directly
    idx = np.random.default_rng(3).integers(0, x.size, (4000, x.size))
    boots = x[idx].mean(1)
    assert lo == np.percentile(boots, 2.5, method="lower")
    assert hi == np.percentile(boots, 97.5, method="higher")
    # and close to scipy's percentile bootstrap of the mean
    ref = sps.bootstrap((x,), np.mean, n_resamples=4000, method="percentile",
                        random_state=np.random.default_rng(0)).confidence_interval
    assert abs(lo - ref.low) < 2.0 and abs(hi - ref.high) < 2.0
    assert lo < x.mean() < hi


def test_bootstrap_with_censoring_has_an_open_end():
    lo, hi = stats.bootstrap_ci([10.0, 20.0, math.inf, math.inf, 30.0], stats.median)
    assert math.isfinite(lo) and math.isinf(hi)
    assert jsonout.finite_or_none({"a": [math.inf, 1.0]}) == {"a": [None, 1.0]}


@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=30),
       st.floats(0, 1))
def test_censored_quantile_is_numpy_linear_on_finite_data(xs, q):
    assert stats.censored_quantile(xs, q) == pytest.approx(float(np.quantile(xs, q)), rel=1e-9, abs=1e-6)


def test_censored_quantile_orders_inf_last():
    v = [1.0, 2.0, math.inf, math.inf, math.inf]  # positions 0..4, h = 4q
    assert stats.censored_quantile(v, 0.25) == 2.0  # h = 1 exactly: no weight on inf
    assert stats.censored_quantile(v, 0.1) == pytest.approx(1.4)
    assert math.isinf(stats.censored_quantile(v, 0.3))  # between 2 and inf
    assert math.isinf(stats.censored_quantile(v, 0.5))  # np.quantile says nan here
    with np.errstate(invalid="ignore"):
        assert math.isnan(float(np.quantile(v, 0.5)))


def test_iqm_along_is_trim_mean_per_row_and_profile_is_a_count():
    x = np.random.default_rng(0).random((7, 9))
    np.testing.assert_allclose(stats.iqm_along(x, axis=1), sps.trim_mean(x, 0.25, axis=1), rtol=1e-12)
    np.testing.assert_allclose(stats.iqm_along(x, axis=0), sps.trim_mean(x, 0.25, axis=0), rtol=1e-12)
    s = [0.2, 0.5, 0.5, 0.9]
    taus = [0.0, 0.2, 0.5, 0.89, 0.9, 1.0]
    brute = [sum(v > t for v in s) / len(s) for t in taus]
    assert stats.performance_profile(s, taus).tolist() == brute


def test_scipy_bootstrap_ci_is_scipys_interval_and_too_few_seeds_is_none():
    x = np.random.default_rng(2).random(9)
    ci = sps.bootstrap((x,), lambda v, axis: sps.trim_mean(v, 0.25, axis=axis), n_resamples=500,
                       method="percentile", rng=np.random.default_rng(4)).confidence_interval
    got = stats.scipy_bootstrap_ci(x, n_resamples=500, seed=4)
    assert got == pytest.approx((ci.low, ci.high), rel=1e-12)
    assert all(math.isnan(v) for v in stats.scipy_bootstrap_ci([0.5]))


# ------------------------------------------------ probability of improvement (Agarwal et al. 2021)


def _poi_direct(x, y):
    """P(X > Y) by a double loop over the pairs, ties one half."""
    total = 0.0
    for a in x:
        for b in y:
            total += 1.0 if a > b else 0.5 if a == b else 0.0
    return total / (len(x) * len(y))


def test_probability_of_improvement_is_the_pairwise_count():
    import math

    from scipy.stats import mannwhitneyu

    rng = np.random.default_rng(5)
    cases = [([0.9, 0.95, 0.97], [0.5, 0.95, 0.99, 0.2]),  # a tie across the two
             ([1.0, 1.0, 1.0], [1.0, 1.0]),  # all ties: 0.5
             ([math.inf, 3e4, 5e4], [math.inf, math.inf, 2e4]),  # censored seeds
             (list(rng.integers(0, 4, 7).astype(float)), list(rng.integers(0, 4, 9).astype(float)))]
    for x, y in cases:
        p = stats.probability_of_improvement(x, y)
        assert p == pytest.approx(_poi_direct(x, y), abs=1e-12)
        if all(map(math.isfinite, x + y)):
            u = mannwhitneyu(x, y, method="asymptotic").statistic  # U of x (ties one half)
            assert p == pytest.approx(u / (len(x) * len(y)), abs=1e-12)
        assert stats.probability_of_improvement(y, x) == pytest.approx(1.0 - p, abs=1e-12)
    # fewer steps is better: negate; a censored seed (inf -> -inf) loses to every finite one
    assert stats.probability_of_improvement([-3e4], [-math.inf]) == 1.0
    assert stats.probability_of_improvement([-math.inf], [-math.inf]) == 0.5


def test_probability_of_improvement_ci_brackets_it_and_tightens():
    rng = np.random.default_rng(6)
    x, y = rng.normal(1.0, 1.0, 10), rng.normal(0.0, 1.0, 10)
    p = stats.probability_of_improvement(x, y)
    lo, hi = stats.probability_of_improvement_ci(x, y, n_resamples=2000)
    assert lo <= p <= hi and 0.0 <= lo and hi <= 1.0
    xs, ys = np.repeat(x, 4), np.repeat(y, 4)  # 4x the seeds, same distribution
    lo4, hi4 = stats.probability_of_improvement_ci(xs, ys, n_resamples=2000)
    assert hi4 - lo4 < hi - lo
    assert all(math.isnan(v) for v in stats.probability_of_improvement_ci([1.0], [0.0, 1.0]))


@pytest.mark.parametrize("n,m", [(10, 10), (10, 5), (2, 2), (3, 4)])
def test_complete_separation_is_counted_with_the_exact_rank_test(n, m):
    """Every seed of A above every seed of B: the bootstrap interval is [1, 1] whatever the
    seed counts; compare() says "n of n above all m" and the exact two-sided p is the
    closed form 2 / C(n + m, n), so 2 against 2 seeds is not called separated."""
    a, b = 10.0 + np.arange(n), np.arange(m, dtype=float)
    c = stats.compare(a, b)
    assert c["p"] == 1.0 and c["ci"] == (1.0, 1.0)
    assert c["separation"] == f"{n} of {n} above all {m}" and c["ahead"] == "a"
    assert c["rank_p"] == pytest.approx(min(1.0, 2 / math.comb(n + m, n)), rel=1e-9)
    assert c["separated"] == (2 / math.comb(n + m, n) < 0.05)
    r = stats.compare(b, a)  # the other way round: B's seeds are the ones above
    assert r["separation"] == f"{n} of {n} above all {m}" and r["ahead"] == "b"
    assert r["rank_p"] == pytest.approx(c["rank_p"])


def test_rank_test_is_scipys_exact_mann_whitney_without_ties():
    rng = np.random.default_rng(3)
    for n, m in [(5, 5), (10, 5), (7, 9)]:
        a, b = rng.normal(0.5, 1, n), rng.normal(0, 1, m)
        want = sps.mannwhitneyu(a, b, alternative="two-sided", method="exact").pvalue
        assert stats.rank_test_p(a, b) == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("a,b", [
    ([math.inf, math.inf, 30e3, 20e3], [math.inf, 45e3, 50e3]),  # censored seeds tie
    ([1, 1, 1, 2], [1, 1, 3]),  # ties make the null distribution of U asymmetric
    ([0, 0, 0, 1, 1], [0, 1, 1, 1, 1, 1]),
    ([0.9, 0.95, 0.97], [0.9, 0.95, 0.97]),  # no difference: p = 1
])
def test_rank_test_with_ties_counts_every_split(a, b):
    """With ties (censored seeds, equal success rates) the p is the direct count of the
    splits of the pooled seeds whose |U - nm/2| is at least the observed one."""
    import itertools

    pooled, n = list(a) + list(b), len(a)
    obs = abs(stats.probability_of_improvement(a, b) - 0.5)
    hits = total = 0
    for idx in itertools.combinations(range(len(pooled)), n):
        x = [pooled[i] for i in idx]
        y = [pooled[i] for i in range(len(pooled)) if i not in idx]
        hits += abs(stats.probability_of_improvement(x, y) - 0.5) >= obs - 1e-12
        total += 1
    assert stats.rank_test_p(a, b) == pytest.approx(hits / total)


def test_rank_test_is_scipys_permutation_test_with_ties_and_censoring():
    """Random tied, censored samples: the counting programme gives the p of scipy's
    exact permutation test of |P - 1/2| over every split."""
    from lapjax.report.stats import _poi_along

    def distance(u, v, axis=-1):
        return np.abs(_poi_along(u, v, axis) - 0.5)

    rng = np.random.default_rng(11)
    for _ in range(12):
        n, m = rng.integers(2, 9, 2)
        a = rng.choice([10e3, 15e3, 20e3, math.inf], n)
        b = rng.choice([15e3, 20e3, 25e3, math.inf], m)
        res = sps.permutation_test((a, b), distance, permutation_type="independent",
                                   vectorized=True, alternative="greater",
                                   n_resamples=math.inf)
        assert stats.rank_test_p(a, b) == pytest.approx(min(res.pvalue, 1.0), rel=1e-9)
    assert math.isnan(stats.rank_test_p([1.0, math.nan], [0.0, 2.0]))


def test_no_interval_is_never_separated():
    """One seed on a side: no bootstrap interval (nan) and no rank test; never separated,
    even when the one seed is above all the others."""
    c = stats.compare([0.99], [0.1, 0.2, 0.3])
    assert math.isnan(c["ci"][0]) and math.isnan(c["rank_p"]) and c["separated"] is False
    assert c["separation"] == "1 of 1 above all 3"


def test_p_cell_prints_counts_for_a_separation_and_never_a_nan_interval():
    sep = stats.compare([5.0, 6.0, 7.0], [1.0, 2.0])
    assert stats.p_cell(sep) == "1.00: 3 of 3 above all 2"
    assert stats.p_cell(stats.compare([1.0, 2.0], [5.0, 6.0, 7.0]), ("A", "B")) == \
        "0.00: 3 of 3 above all 2 (B)"
    mixed = stats.compare([1.0, 3.0, 5.0], [2.0, 4.0])
    lo, hi = mixed["ci"]
    assert stats.p_cell(mixed) == f"{mixed['p']:.2f} [{lo:.2f}, {hi:.2f}]" and lo < 0.5 < hi
    assert stats.p_cell({"p": 0.5, "ci": (math.nan, math.nan), "separation": None}) == \
        "0.50 [no interval]"
