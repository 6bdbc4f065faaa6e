"""Calibration benchmarks (run them for real with `--benchmark-enable`; by default each runs once).

- Haar WV (and the octave Allan variance) of 10 M samples x 6 channels, against allantools' `oadev` on the
  same data when allantools is installed;
- GMWM fit of WN + 2 AR1 (one series, and six channels at once);
- a whole WN + 3 AR1 calibration of 1 M samples: WV and multi-start GMWM.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from test_calibration_gmwm import simulate

from torchins.calibration import allan_variance, gmwm, wavelet_variance
from torchins.processes import parse_model

T_BIG, C_BIG = 10_000_000, 6


@pytest.fixture(scope="module")
def big():
    g = torch.Generator().manual_seed(0)
    return torch.randn(C_BIG, T_BIG, generator=g, dtype=torch.float64)


def test_bench_wv_10M_x6(benchmark, big):
    wv = benchmark.pedantic(wavelet_variance, args=(big, 100.0), rounds=1, iterations=1)
    assert wv.variance.shape == (C_BIG, 22)
    # unit white noise: WV = 1 / tau; eta3 overstates the estimator's sd (by ~sqrt 3), so 6 of them never miss
    err = (wv.variance * wv.tau - 1).abs()[:, :10]
    assert (err < 6 * torch.sqrt(2 / wv.dof[:10])).all()


def test_bench_av_vs_allantools(benchmark, big):
    allantools = pytest.importorskip("allantools", reason="allantools is not installed (pip install allantools)")
    taus = 2.0 ** np.arange(0, 22) / 100.0
    av = benchmark.pedantic(allan_variance, args=(big, 100.0), kwargs={"taus": taus}, rounds=1, iterations=1)
    t0 = time.perf_counter()
    ref = [allantools.oadev(big[c].numpy(), rate=100.0, data_type="freq", taus=taus) for c in range(C_BIG)]
    t_ref = time.perf_counter() - t0
    benchmark.extra_info["allantools_oadev_s"] = t_ref
    print(f"\nallantools oadev, {C_BIG} x {T_BIG}: {t_ref:.2f} s")
    for c in range(C_BIG):
        taus_ref, adev = ref[c][0], ref[c][1]
        np.testing.assert_allclose(taus_ref, taus)
        np.testing.assert_allclose(adev**2, av.variance[c].numpy(), rtol=1e-8)


def test_bench_gmwm_wn_2ar1(benchmark):
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.98, sigma2=4e-7) + AR1(phi=0.9995, sigma2=1e-8)")
    wv = wavelet_variance(simulate(true, 1, 2**20, seed=3), 100.0)
    res = benchmark.pedantic(gmwm, args=(wv, "WN + 2*AR1"), rounds=3, iterations=1)
    assert [t.name for t in res.model] == ["WN", "AR1", "AR1"]


def test_bench_gmwm_wn_2ar1_six_channels(benchmark):
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.98, sigma2=4e-7) + AR1(phi=0.9995, sigma2=1e-8)")
    wv = wavelet_variance(simulate(true, 6, 2**18, seed=4), 100.0)
    res = benchmark.pedantic(gmwm, args=(wv, "WN + 2*AR1"), rounds=1, iterations=1)
    assert res.objective.shape == (6,)


def test_bench_gmwm_wn_3ar1_1M_with_wv(benchmark):
    """The whole calibration of one channel: Haar WV of 1 M samples, multi-start GMWM of WN + 3 AR1."""
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.9, sigma2=1e-6) + AR1(phi=0.999, sigma2=4e-9) "
                       "+ AR1(phi=0.99995, sigma2=2e-11)")
    x = torch.from_numpy(simulate(true, 1, 1_000_000, seed=3)[0])

    def fit():
        return gmwm(wavelet_variance(x, 100.0), "WN + 3*AR1")

    res = benchmark.pedantic(fit, rounds=3, iterations=1)
    assert [t.name for t in res.model] == ["WN", "AR1", "AR1", "AR1"]
    phis = [float(t.phi) for t in res.model.terms[1:]]
    assert phis == sorted(phis)
    # the fit is never worse than the truth on the objective it minimises
    from torchins.calibration import objective_at

    assert float(res.objective.reshape(-1)[0]) <= float(objective_at(res, [true]).reshape(-1)[0]) * (1 + 1e-9)
