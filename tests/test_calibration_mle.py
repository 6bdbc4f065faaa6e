"""Maximum-likelihood calibration: the exact likelihood against dense Gaussian densities, recovery of known
parameters within bounds from the standard errors, their coverage, batching, bad input.

Series are simulated with scipy's lfilter (`simulate` of the GMWM tests), independent of the package's sampler.
"""
from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import torch
from scipy.stats import binom
from test_calibration_gmwm import simulate

from torchins.calibration import fit_mle, log_likelihood
from torchins.errors import TorchinsError
from torchins.processes import SensorModel, Sum, parse_model
from torchins.statespace import ImuModel, build_state_space, error_autocovariance

LIK = sys.modules["torchins.calibration.likelihood"]

MODELS = [
    "WN(sigma2=1.0) + AR1(phi=0.9, sigma2=0.1) + AR1(phi=0.999, sigma2=0.001)",
    "WN(sigma2=2.0) + RW(gamma2=0.01)",
    "QN(q2=0.5) + WN(sigma2=0.3) + RW(gamma2=1e-3) + AR1(phi=0.5, sigma2=0.2)",
    "QN(q2=0.5)",
    "WN(sigma2=1e-3) + AR1(phi=0.999, sigma2=1e-3)",
    "WN(sigma2=1e-6) + AR1(phi=0.0, sigma2=2e-6)",
    "WN(sigma2=2.0)",
]


def dense_covariance(model: Sum, T: int) -> torch.Tensor:
    """Covariance `(T, T)` of the noise terms from the state-space propagation of `torchins.statespace`."""
    return error_autocovariance(build_state_space(ImuModel(model, model)), 0, T)


def closed_form_covariance(model: Sum, T: int) -> torch.Tensor:
    """Covariance `(T, T)` from each process's own autocovariance (an independent construction)."""
    t = torch.arange(T, dtype=torch.float64)
    lag = (t[:, None] - t[None, :]).abs()
    C = torch.zeros(T, T, dtype=torch.float64)
    for p in model:
        if p.name == "WN":
            C += p.sigma2 * (lag == 0)
        elif p.name == "QN":
            C += p.q2 * (2.0 * (lag == 0) - 1.0 * (lag == 1))
        elif p.name == "AR1":
            C += p.sigma2 / (1 - p.phi**2) * p.phi**lag
        elif p.name == "RW":
            C += p.gamma2 * (torch.minimum(t[:, None], t[None, :]) + 1.0)
    return C


@pytest.mark.parametrize("text", MODELS)
@pytest.mark.parametrize("block", [64, 4])
def test_log_likelihood_equals_dense_gaussian(text, block, monkeypatch):
    # block 4 makes T = 200 run three levels of the blocked recursion (and a partial last block)
    monkeypatch.setattr(LIK, "_BLOCK", block)
    m = parse_model(text)
    T = 200
    x = torch.as_tensor(simulate(m, 3, T, seed=5)) + 0.25
    ref = torch.distributions.MultivariateNormal(torch.full((T,), 0.25), dense_covariance(m, T)).log_prob(x)
    ll = log_likelihood(x, m, mean=0.25)
    assert torch.allclose(ll, ref, rtol=1e-10, atol=0)


def test_log_likelihood_long_series_two_levels():
    # T > 64 * 64: the block states themselves run through one level of block-Toeplitz products
    m = parse_model("QN(q2=0.2) + WN(sigma2=1.0) + AR1(phi=0.95, sigma2=0.1) + RW(gamma2=1e-4)")
    T = 4500
    x = torch.as_tensor(simulate(m, 1, T, seed=2))[0]
    ref = torch.distributions.MultivariateNormal(torch.zeros(T), closed_form_covariance(m, T)).log_prob(x)
    assert float(log_likelihood(x, m)) == pytest.approx(float(ref), rel=1e-10)


def test_drift_and_mean_profiled_by_gls():
    m = parse_model("WN(sigma2=1.0) + AR1(phi=0.8, sigma2=0.3) + RW(gamma2=1e-3)")
    T = 200
    x = torch.as_tensor(simulate(m, 2, T, seed=9)) + 3.0 + 0.01 * torch.arange(1, T + 1)
    C = dense_covariance(m, T)
    X = torch.stack([torch.arange(1, T + 1, dtype=torch.float64), torch.ones(T)], 1)  # drift, then mean
    Ci = torch.linalg.inv(C)
    beta = torch.linalg.solve(X.T @ Ci @ X, X.T @ Ci @ x.T).T  # (2, 2) per series
    ref = torch.stack([torch.distributions.MultivariateNormal(X @ b, C).log_prob(xi) for b, xi in zip(beta, x)])
    nll, b_hat, cov = LIK.profile_nll(LIK.matrices([m, m]), x, mean=True, drift=True)
    assert torch.allclose(-nll, ref, rtol=1e-10, atol=0)
    assert torch.allclose(b_hat, beta, rtol=1e-8, atol=1e-12)
    assert torch.allclose(cov[0], torch.linalg.inv(X.T @ Ci @ X), rtol=1e-8)


def check_recovery(fit, true: Sum, k: float = 4.0):
    """Every natural parameter within k standard errors of the truth."""
    true_vals = dict(zip(fit.names[0], [float(getattr(t, p)) for t in true for p in t.param_names]))
    for name, est in zip(fit.names[0], fit.estimate[0].tolist()):
        se = fit.stderr[0][name]
        assert math.isfinite(se) and se > 0, name
        assert abs(est - true_vals[name]) < k * se, (name, est, true_vals[name], se)


def test_recovers_wn_two_ar1_within_stderr():
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.99, sigma2=1e-6) + AR1(phi=0.9995, sigma2=2e-8)")
    x = simulate(true, 1, 200_000, seed=11)[0] + 0.5
    fit = fit_mle(x, "WN + 2*AR1", freq=100.0)
    assert bool(fit.converged)
    check_recovery(fit, true)
    assert abs(float(fit.mean) - 0.5) < 4 * float(fit.mean_stderr)
    # at the optimum the likelihood is at least the truth's (the truth's mean profiled)
    assert float(fit.loglik) >= float(log_likelihood(x, true, mean=float(fit.mean))) - 1e-6


def test_recovers_random_walk_and_drift():
    true = parse_model("WN(sigma2=4e-4) + RW(gamma2=1e-9) + DR(omega=2e-7)")
    x = simulate(true, 1, 100_000, seed=4)[0]
    fit = fit_mle(x, "WN + RW + DR", freq=100.0)
    check_recovery(fit, true)
    assert [t.name for t in fit.model] == ["WN", "RW", "DR"]


def test_stderr_coverage():
    # 20 series: each parameter's 95% interval should cover the truth about 19 times; 14 or fewer would have
    # probability binom(20, 0.95).cdf(14) < 0.3% if the standard errors were right
    true = parse_model("WN(sigma2=1.0) + AR1(phi=0.95, sigma2=0.2)")
    n = 20
    assert binom(n, 0.95).cdf(14) < 0.003
    x = simulate(true, n, 5000, seed=21)
    fit = fit_mle(x, "WN + AR1", freq=1.0, n_starts=30, n_polish=3)
    true_vals = [1.0, 0.95, 0.2]
    for j, name in enumerate(fit.names[0]):
        hits = sum(abs(float(fit.estimate[i][j]) - true_vals[j]) < 1.96 * fit.stderr[i][name] for i in range(n))
        assert hits >= 15, (name, hits)


def test_batched_channels_equal_single_fits():
    true = parse_model("WN(sigma2=1e-2) + AR1(phi=0.98, sigma2=1e-4)")
    x = simulate(true, 3, 20_000, seed=8)
    batch = fit_mle(x, "WN + AR1", freq=50.0)
    assert isinstance(batch.model, SensorModel)
    for i in range(3):
        one = fit_mle(x[i], "WN + AR1", freq=50.0)
        assert float(one.loglik) == pytest.approx(float(batch.loglik[i]), rel=1e-12)
        assert torch.allclose(one.estimate[0], batch.estimate[i], rtol=1e-6)
        for name in one.names[0]:
            assert one.stderr[0][name] == pytest.approx(batch.stderr[i][name], rel=1e-5)


def test_ar1_sorted_and_stderr_in_theta():
    true = parse_model("WN(sigma2=1.0) + AR1(phi=0.999, sigma2=1e-3) + AR1(phi=0.7, sigma2=0.3)")
    x = simulate(true, 1, 50_000, seed=3)[0]
    fit = fit_mle(x, "AR1 + WN + AR1", freq=10.0)
    phis = [float(t.phi) for t in fit.model if t.name == "AR1"]
    assert phis == sorted(phis)
    cov = fit.cov_theta[0]
    assert cov.shape == (5, 5) and torch.allclose(cov, cov.T)
    assert torch.linalg.eigvalsh(cov).min() > 0
    assert fit.theta_names[0][-1] == "logit AR1[2].phi"


@pytest.mark.parametrize("model, msg", [("WN + RC", "random constant"), ("AR1 + RW", "white part"),
                                        ("WN + 2*DR", "at most one DR")])
def test_bad_structures(model, msg):
    with pytest.raises(TorchinsError, match=msg):
        fit_mle(np.zeros((1, 100)) + np.random.default_rng(0).standard_normal((1, 100)), model, freq=1.0)


def test_bad_input():
    x = np.random.default_rng(0).standard_normal(100)
    with pytest.raises(TorchinsError, match="T >= 8"):
        fit_mle(x[:4], "WN", freq=1.0)
    with pytest.raises(TorchinsError, match="finite"):
        fit_mle(np.r_[x, np.nan], "WN", freq=1.0)
    with pytest.raises(TorchinsError, match="n_polish"):
        fit_mle(x, "WN", freq=1.0, n_polish=0)
    with pytest.raises(TorchinsError, match="every parameter set"):
        log_likelihood(x, "WN + AR1")
