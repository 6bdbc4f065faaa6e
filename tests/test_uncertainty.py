"""Monte-Carlo intervals of study conclusions: their coverage on simulated cases, and the summary windows."""
import math

import numpy as np
import pytest
from scipy import stats

from torchins.study.uncertainty import mean_interval, ratio_interval, run_window_means, window_masks

TRIALS = 600


def _coverage_band(p: float = 0.95, n: int = TRIALS, z: float = 4.0) -> tuple[float, float]:
    """Bounds for the observed coverage of a p-interval over n independent trials (z binomial sds)."""
    sd = math.sqrt(p * (1 - p) / n)
    return p - z * sd, p + z * sd


def test_ratio_interval_covers_the_true_ratio_of_paired_skewed_errors():
    """Paired per-run errors as two filters on common random numbers give them: correlated, right-skewed
    (lognormal), N = 500; the true ratio of the means is known in closed form."""
    rng = np.random.default_rng(12)
    n, rho, s = 500, 0.8, 0.6
    mu_a, mu_b = 0.1, 0.0  # E[exp(mu + s z)] = exp(mu + s^2 / 2): true ratio exp(mu_a - mu_b)
    truth = math.exp(mu_a - mu_b)
    hits = 0
    for _ in range(TRIALS):
        z1 = rng.standard_normal(n)
        z2 = rho * z1 + math.sqrt(1 - rho**2) * rng.standard_normal(n)
        e = ratio_interval(np.exp(mu_a + s * z1), np.exp(mu_b + s * z2))
        hits += e.low <= truth <= e.high
    lo, hi = _coverage_band()
    assert lo <= hits / TRIALS <= hi, f"coverage {hits / TRIALS:.3f}, expected 0.95 in [{lo:.3f}, {hi:.3f}]"


def test_mean_interval_covers_a_coverage_probability():
    """Per-run fractions of 60 correlated epochs inside a region (an AR(1) latent per run): the interval of
    their mean covers the true probability 0.7 at its level."""
    rng = np.random.default_rng(5)
    n, epochs, phi = 500, 60, 0.9
    hits = 0
    for _ in range(TRIALS):
        z = np.empty((n, epochs))
        z[:, 0] = rng.standard_normal(n)
        for t in range(1, epochs):
            z[:, t] = phi * z[:, t - 1] + math.sqrt(1 - phi**2) * rng.standard_normal(n)
        inside = (z <= stats.norm.ppf(0.7)).mean(1)
        e = mean_interval(inside)
        hits += e.low <= 0.7 <= e.high
    lo, hi = _coverage_band()
    assert lo <= hits / TRIALS <= hi, f"coverage {hits / TRIALS:.3f}, expected 0.95 in [{lo:.3f}, {hi:.3f}]"


def test_interval_of_equal_filters_is_one_exactly():
    a = np.random.default_rng(0).exponential(size=100)
    e = ratio_interval(a, a)
    assert (e.value, e.low, e.high) == (1.0, 1.0, 1.0)


def test_window_masks_follow_the_outages_in_any_order():
    t = np.arange(0, 200, 1.0)
    m = window_masks(t, [(120, 140), (60, 80)], converge=10, after=15)
    assert list(m) == ["before", "outage", "after"]
    np.testing.assert_array_equal(t[m["before"]], np.arange(10, 60))
    np.testing.assert_array_equal(t[m["outage"]], np.r_[np.arange(60, 80), np.arange(120, 140)])
    np.testing.assert_array_equal(t[m["after"]], np.r_[np.arange(80, 95), np.arange(140, 155)])
    none = window_masks(t, [], converge=60)
    assert list(none) == ["before"] and t[none["before"]][0] == 60


@pytest.mark.parametrize("after", [5.0, 30.0])
def test_run_window_means_are_the_means_over_each_window(after):
    t = np.arange(0, 100, 1.0)
    m = window_masks(t, [(50, 60)], converge=0, after=after)
    v = np.random.default_rng(1).normal(size=(7, t.size))
    w = run_window_means(v, m)
    assert w.shape == (3, 7)
    for j, mask in enumerate(m.values()):
        np.testing.assert_allclose(w[j], v[:, mask].mean(1))
