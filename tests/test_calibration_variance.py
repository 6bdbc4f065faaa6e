"""Empirical Haar wavelet variance and Allan variance: brute-force references, sampling distribution, bad input."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import integrate
from scipy.stats import chi2

from torchins.calibration import allan_variance, load_av_json, load_wv_json, wavelet_variance
from torchins.calibration.variance import biweight_constants, robust_scale
from torchins.errors import TorchinsError


def brute_wv(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Direct definition, explicit loops: scales 2..2^J and mean of squared Haar coefficients."""
    T = len(x)
    J = int(math.floor(math.log2(T))) - 1
    taus, out = [], []
    for j in range(1, J + 1):
        tau, h = 2**j, 2 ** (j - 1)
        acc, cnt = 0.0, 0
        for t in range(tau - 1, T):
            latest = sum(x[t - i] for i in range(h))
            previous = sum(x[t - h - i] for i in range(h))
            acc += ((latest - previous) / tau) ** 2
            cnt += 1
        assert cnt == T - tau + 1
        taus.append(tau)
        out.append(acc / cnt)
    return np.array(taus), np.array(out)


def brute_av(x: np.ndarray, m: int) -> float:
    means = [sum(x[t:t + m]) / m for t in range(len(x) - m + 1)]
    d = [(means[t + m] - means[t]) ** 2 for t in range(len(x) - 2 * m + 1)]
    return 0.5 * sum(d) / len(d)


def test_wv_equals_brute_force_batched():
    rng = np.random.default_rng(3)
    # a large offset and a trend make long cumulative sums lose digits; the pyramid must not
    x = rng.standard_normal((2, 3, 301)) + 1e4 + np.cumsum(rng.standard_normal((2, 3, 301)), -1) * 0.1
    wv = wavelet_variance(x, 50.0)
    assert wv.variance.shape == (2, 3, 7) and wv.variance.dtype == torch.float64
    for i in range(2):
        for c in range(3):
            tau, ref = brute_wv(x[i, c])
            np.testing.assert_array_equal(wv.tau.numpy(), tau)
            np.testing.assert_allclose(wv.variance[i, c].numpy(), ref, rtol=1e-10, atol=0)
    np.testing.assert_allclose(wv.scales.numpy(), tau / 50.0)
    np.testing.assert_array_equal(wv.n_coef.numpy(), 301 - tau + 1)


def test_wv_interval_is_eta3_chi_square():
    x = np.random.default_rng(4).standard_normal(1000)
    wv = wavelet_variance(x, 1.0, alpha=0.1, max_scale=64)
    assert wv.tau.tolist() == [2, 4, 8, 16, 32, 64]
    eta = np.maximum((1000 - wv.tau.numpy() + 1) / wv.tau.numpy(), 1)
    nu = wv.variance.numpy()
    np.testing.assert_allclose(wv.ci_low.numpy(), eta * nu / chi2.ppf(0.95, eta), rtol=1e-12)
    np.testing.assert_allclose(wv.ci_high.numpy(), eta * nu / chi2.ppf(0.05, eta), rtol=1e-12)


@pytest.mark.parametrize("taus", [None, [0.1, 0.3, 0.7, 1.2]])
def test_av_equals_brute_force(taus):
    rng = np.random.default_rng(5)
    x = rng.standard_normal((2, 157)) + 3.0
    av = allan_variance(x, 10.0, taus=taus)
    m = [2, 4, 8, 16, 32, 64] if taus is None else [1, 3, 7, 12]
    assert av.m.tolist() == m
    for c in range(2):
        ref = [brute_av(x[c], k) for k in m]
        np.testing.assert_allclose(av.variance[c].numpy(), ref, rtol=1e-10, atol=0)
    np.testing.assert_allclose(av.adev.numpy(), np.sqrt(av.variance.numpy()))


def test_av_is_twice_wv_at_double_scale():
    x = np.random.default_rng(6).standard_normal(4096)
    wv, av = wavelet_variance(x, 1.0), allan_variance(x, 1.0)
    # AV at m = 2..2^J equals 2 WV at 2m = 4..2^(J+1); the last AV level has no WV counterpart
    np.testing.assert_allclose(av.variance[:-1].numpy(), 2 * wv.variance[1:].numpy(), rtol=1e-12)
    np.testing.assert_allclose(av.ci_low[:-1].numpy(), 2 * wv.ci_low[1:].numpy(), rtol=1e-12)


# ------------------------------------------------------------------------------ sampling distribution

def haar_matrix(T: int, tau: int) -> np.ndarray:
    """Rows: the Haar MODWT filters of every full window, so that W = H x."""
    h = tau // 2
    H = np.zeros((T - tau + 1, T))
    for r in range(T - tau + 1):
        H[r, r:r + h] = -1.0 / tau
        H[r, r + h:r + tau] = 1.0 / tau
    return H


def imhof_cdf(lam: np.ndarray, q: float) -> float:
    """P(sum lam_k Z_k^2 <= q) for independent standard normals (Imhof 1961)."""
    def f(u):
        theta = 0.5 * np.arctan(lam * u).sum() - 0.5 * q * u
        rho = np.exp(0.25 * np.log1p((lam * u) ** 2).sum())
        return math.sin(theta) / (u * rho)

    val, _ = integrate.quad(f, 0, np.inf, limit=2000, epsabs=1e-9)
    return 0.5 - val / math.pi


def predicted_coverage(cov: np.ndarray, tau: int, alpha: float = 0.05) -> tuple[float, float]:
    """Exact coverage of the eta3 interval for a Gaussian series with covariance `cov`, and the true WV."""
    T = cov.shape[0]
    H = haar_matrix(T, tau)
    M = H.shape[0]
    L = np.linalg.cholesky(cov + 1e-14 * np.eye(T))
    G = H @ L
    lam = np.linalg.eigvalsh(G @ G.T) / M  # nu_hat = z^T (G^T G / M) z, z standard normal
    nu = lam.sum()
    eta = max(M / tau, 1.0)
    # nu in [eta nu_hat / q_hi, eta nu_hat / q_lo]  <=>  nu_hat in [nu q_lo / eta, nu q_hi / eta]
    return imhof_cdf(lam, nu * chi2.ppf(1 - alpha / 2, eta) / eta) - imhof_cdf(lam, nu * chi2.ppf(alpha / 2, eta) / eta), nu


@pytest.mark.parametrize("process", ["wn", "rw", "ar1"])
def test_interval_coverage_matches_exact_sampling_distribution(process):
    """Simulated coverage of the interval equals the coverage implied by the exact law of nu_hat
    (a weighted sum of chi-square(1) variables), within a 4.5-sigma binomial bound."""
    T, R, scales = 128, 4000, (2, 8)
    t = np.arange(T)
    cov = {"wn": np.eye(T), "rw": np.minimum.outer(t, t) + 1.0,
           "ar1": 0.9 ** np.abs(np.subtract.outer(t, t)) / (1 - 0.81)}[process]
    z = np.random.default_rng(7).standard_normal((R, T))
    x = z @ np.linalg.cholesky(cov).T
    wv = wavelet_variance(x, 1.0)
    for tau in scales:
        p, nu = predicted_coverage(cov, tau)
        j = int(math.log2(tau)) - 1
        got = float(((wv.ci_low[:, j] <= nu) & (nu <= wv.ci_high[:, j])).double().mean())
        bound = 4.5 * math.sqrt(max(p * (1 - p), 1e-4) / R)
        assert abs(got - p) <= bound, (process, tau, got, p)
        # eta3 is conservative for these spectra: coverage at or above nominal
        assert p >= 0.95 - 1e-3


# ------------------------------------------------------------------------------------------- robust

def test_biweight_constants_give_requested_efficiency():
    c, a = biweight_constants(0.6)
    z = np.linspace(-c, c, 400001)
    phi = np.exp(-z * z / 2) / math.sqrt(2 * math.pi)
    psi2 = z * z * (1 - z * z / c**2) ** 4
    a_ref = np.trapezoid(psi2 * phi, z)
    m = np.trapezoid(z * z * psi2 * phi, z) - a_ref
    eff = m * m / (2 * (np.trapezoid(psi2**2 * phi, z) - a_ref**2))
    assert abs(a - a_ref) < 1e-9 and abs(eff - 0.6) < 1e-8
    assert 4.39 < c < 4.41


def test_robust_scale_solves_its_equation_and_efficiency():
    g = torch.Generator().manual_seed(8)
    W = 3.0 * torch.randn(4000, 400, generator=g, dtype=torch.float64)
    s = robust_scale(W, 0.6)
    c, a = biweight_constants(0.6)
    r2 = W * W / s[:, None]
    resid = (r2 * torch.clamp(1 - r2 / c**2, min=0) ** 4).mean(-1) - a
    assert resid.abs().max() < 1e-10
    # consistent at the Gaussian; variance ratio to the mean of squares ~ 1 / eff (asymptotic)
    classic = (W * W).mean(-1)
    assert abs(float(s.mean()) / 9.0 - 1) < 4 * float(s.std()) / 9.0 / math.sqrt(4000) + 2e-3
    ratio = float(classic.var() / s.var())
    assert abs(ratio - 0.6) < 0.06  # sd of a variance ratio from 4000 pairs is ~0.02


def test_robust_wv_resists_outliers_classic_does_not():
    rng = np.random.default_rng(9)
    x = rng.standard_normal(2**14)
    dirty = x.copy()
    dirty[rng.choice(x.size, 20, replace=False)] += 200.0
    clean = wavelet_variance(x, 1.0)
    rob = wavelet_variance(dirty, 1.0, robust=True)
    cls = wavelet_variance(dirty, 1.0)
    j = slice(0, 6)
    assert (cls.variance[j] / clean.variance[j]).min() > 3.0
    rel = (rob.variance[j] / clean.variance[j] - 1).abs()
    assert rel.max() < 0.15
    # robust interval: chi-square with eff * eta3 degrees of freedom, always positive
    dof = 0.6 * np.maximum(clean.n_coef.numpy() / clean.tau.numpy(), 1)
    np.testing.assert_allclose(rob.dof.numpy(), dof)
    assert (rob.ci_low > 0).all() and (rob.ci_low < rob.variance).all()


# ------------------------------------------------------------------------------------------ published

def test_published_wv_and_av_files(shared_data):
    wv = load_wv_json(shared_data / "variances" / "kvh1750_wv.json")
    av = load_av_json(shared_data / "variances" / "kvh1750_av.json")
    assert wv.batch_shape == (6,) and wv.channels[0] == "Gyro. X" and wv.freq == 1000.0
    assert wv.tau.tolist() == [2**j for j in range(1, 19)]
    # the published intervals follow the same eta3 chi-square rule
    from scipy.stats import chi2 as c2
    eta = wv.dof.numpy()
    np.testing.assert_allclose(wv.ci_low.numpy(), wv.variance.numpy() * eta / c2.ppf(0.975, eta), rtol=1e-9)
    # the published AV is twice the published WV at double scale (the two exports agree to ~1e-5 only)
    np.testing.assert_allclose(av.variance[:, :-1].numpy(), 2 * wv.variance[:, 1:].numpy(), rtol=1e-4)
    assert wv[3].channels == ("Accel. X",) and wv[4:6].channels == ("Accel. Y", "Accel. Z")


def test_roundtrip_dict():
    wv = wavelet_variance(np.random.default_rng(1).standard_normal((2, 100)), 2.0)
    back = type(wv).from_dict(wv.to_dict())
    assert torch.equal(back.variance, wv.variance) and back.freq == 2.0 and back.n == 100


# -------------------------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("x, msg", [
    (np.ones(100), "constant"),
    (np.r_[np.zeros(50), np.nan, np.zeros(49)], "non-finite"),
    (np.arange(3.0), "at least 4"),
    (5.0, "not a scalar"),
    ("abc", "array of numbers"),
])
def test_bad_series(x, msg):
    with pytest.raises(TorchinsError, match=msg):
        wavelet_variance(x, 100.0)
    with pytest.raises(TorchinsError, match=msg):
        allan_variance(x, 100.0)


def test_bad_options():
    x = np.random.default_rng(0).standard_normal(100)
    with pytest.raises(TorchinsError, match="freq"):
        wavelet_variance(x, 0.0)
    with pytest.raises(TorchinsError, match="max_scale"):
        wavelet_variance(x, 1.0, max_scale=128)
    with pytest.raises(TorchinsError, match="multiple of the sample period"):
        allan_variance(x, 10.0, taus=[0.15])
    with pytest.raises(TorchinsError, match="at most 5 s"):
        allan_variance(x, 10.0, taus=[6.0])
    with pytest.raises(TorchinsError, match="eff"):
        wavelet_variance(x, 1.0, robust=True, eff=1.5)
    x[3, ] = np.inf
    with pytest.raises(TorchinsError, match=r"series \(\)"):
        wavelet_variance(x, 1.0)
