"""Statistics of Monte-Carlo results on synthetic results with known laws (bounds from the sampling laws)."""
import math

import numpy as np
import pytest
import torch
from scipy.stats import binom, chi2

from torchins import metrics
from torchins.errors import TorchinsError
from torchins.results import MonteCarloResult


def synthetic(N, E, scale=1.0, seed=0):
    """Errors drawn from N(0, Sigma_e) while the result claims `scale * Sigma_e` (scale < 1: overconfident)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((E, 6, 6))
    Sig = A @ A.transpose(0, 2, 1) / 6 + 0.1 * np.eye(6)
    L = np.linalg.cholesky(Sig)
    e = np.einsum("eij,nej->nei", L, rng.standard_normal((N, E, 6)))
    cov = np.broadcast_to(scale * Sig, (N, E, 6, 6)).copy()
    t = torch.arange(E, dtype=torch.float64)
    z = torch.zeros(N, E, 0)
    return MonteCarloResult(times=t, run_ids=torch.arange(N), position_error=torch.tensor(e[..., :3]),
                            velocity_error=torch.zeros(N, E, 3), orientation_error=torch.tensor(e[..., 3:]),
                            covariance=torch.tensor(cov), sensor_states=z, sensor_variances=z)


def test_nees_is_the_quadratic_form():
    r = synthetic(5, 7, scale=1.3)
    e = torch.cat([r.position_error, r.orientation_error], -1).numpy()
    want = np.einsum("nei,neij,nej->ne", e, np.linalg.inv(r.covariance.numpy()), e)
    np.testing.assert_allclose(metrics.nees(r).numpy(), want, rtol=1e-10)


def test_average_nees_bounds_and_their_level():
    N, E = 200, 400
    s = metrics.average_nees(synthetic(N, E), alpha=0.05)
    assert s.lower == pytest.approx(chi2.ppf(0.025, 6 * N) / N) and s.upper == pytest.approx(chi2.ppf(0.975, 6 * N) / N)
    # epochs are independent here: the count inside is Binomial(E, 0.95)
    assert s.fraction_inside >= binom.ppf(1e-4, E, 0.95) / E
    assert s.inside.shape == (E,) and s.mean.shape == (E,)
    over = metrics.average_nees(synthetic(N, E, scale=0.8), alpha=0.05)  # NEES mean 7.5 > upper ~6.5
    assert over.overconfident == 1.0 and over.fraction_inside == 0.0
    under = metrics.average_nees(synthetic(N, E, scale=1.25))
    assert under.underconfident == 1.0


def test_coverage_counts_runs_inside_the_ellipsoid():
    N, E = 300, 200
    r = synthetic(N, E, seed=1)
    c = metrics.coverage(r, level=0.7)
    thr = chi2.ppf(0.7, 6)
    np.testing.assert_allclose(c.coverage, (metrics.nees(r).numpy() <= thr).mean(0))
    half = 1.96 * math.sqrt(0.21 / N)
    assert (c.lower, c.upper) == pytest.approx((0.7 - half, 0.7 + half))
    p_in = binom.cdf(math.floor(c.upper * N), N, 0.7) - binom.cdf(math.ceil(c.lower * N) - 1, N, 0.7)
    assert c.fraction_inside >= binom.ppf(1e-4, E, p_in) / E
    over = metrics.coverage(synthetic(N, E, scale=0.7, seed=2))
    assert over.overconfident == 1.0


def test_mean_and_relative_errors():
    N, E = 4, 3
    base = synthetic(N, E)
    pos = torch.zeros(N, E, 3)
    pos[:, :, 0] = torch.tensor([1.0, -2.0, 3.0])  # |x| per epoch; y = z = 0
    a = MonteCarloResult(**{**base.__dict__, "position_error": pos})
    b = MonteCarloResult(**{**base.__dict__, "position_error": 2 * pos})
    m = metrics.mean_error(a)
    np.testing.assert_allclose(m.position_axis[:, 0], [1, 2, 3])
    np.testing.assert_allclose(m.position_mean, [1 / 3, 2 / 3, 1])
    np.testing.assert_allclose(m.position_norm, [1, 2, 3])
    np.testing.assert_allclose(m.position_rms, [1, 2, 3])
    np.testing.assert_allclose(metrics.relative_error(a, b), [0.5] * 3)
    np.testing.assert_allclose(metrics.relative_error(a, a, "orientation_norm"), [1.0] * 3)
    with pytest.raises(TorchinsError, match="quantity"):
        metrics.relative_error(a, b, "speed")
    c = MonteCarloResult(**{**base.__dict__, "times": base.times + 1})
    with pytest.raises(TorchinsError, match="epochs"):
        metrics.relative_error(a, c)


def test_fraction_inside_and_bad_levels():
    assert metrics.fraction_inside([1, 2, 3, 4], 2, 3) == 0.5
    assert metrics.fraction_inside(np.array([1.0, 5.0]), np.array([0, 6]), np.array([2, 7])) == 0.5
    r = synthetic(3, 2)
    with pytest.raises(TorchinsError, match="alpha"):
        metrics.average_nees(r, alpha=1.5)
    with pytest.raises(TorchinsError, match="level"):
        metrics.coverage(r, level=0)
