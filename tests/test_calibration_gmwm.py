"""GMWM: closed-form pieces, parameter recovery with bootstrap intervals, global optimality, bad input.

Series are simulated here with scipy's lfilter (independent of the package's noise generator).
"""
from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import torch
from scipy.optimize import nnls
from scipy.signal import lfilter

from torchins.calibration import gmwm, gmwm_bootstrap, objective_at, wavelet_variance
from torchins.errors import TorchinsError
from torchins.processes import SensorModel, Sum, parse_model

G = sys.modules["torchins.calibration.gmwm"]


def simulate(model: Sum, n: int, T: int, seed: int) -> np.ndarray:
    """`(n, T)` realisations of a fully set model (stationary AR1, RW and DR from 0, QN as in processes)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, T))
    for p in model:
        if p.name == "WN":
            x += math.sqrt(p.sigma2) * rng.standard_normal((n, T))
        elif p.name == "AR1":
            e = math.sqrt(p.sigma2) * rng.standard_normal((n, T))
            e[:, 0] /= math.sqrt(1 - p.phi**2)
            x += lfilter([1.0], [1.0, -p.phi], e, axis=-1)
        elif p.name == "RW":
            x += np.cumsum(math.sqrt(p.gamma2) * rng.standard_normal((n, T)), -1)
        elif p.name == "QN":
            x += math.sqrt(p.q2) * np.diff(rng.standard_normal((n, T + 1)), axis=-1)
        elif p.name == "DR":
            x += p.omega * np.arange(1, T + 1)
        else:
            raise AssertionError(p.name)
    return x


def params(model: Sum) -> dict:
    out, count = {}, {}
    for t in model:
        count[t.name] = count.get(t.name, 0) + 1
        for k in t.param_names:
            out[f"{t.name}[{count[t.name]}].{k}"] = float(getattr(t, k))
    return out


# -------------------------------------------------------------------------------------------- pieces

def test_jacobian_matches_autograd():
    st = G.Structure.of("WN + QN + RW + DR + 2*AR1")
    th = torch.tensor([[-3.0, -5.0, -12.0, -20.0, -6.0, -8.0, 1.0, 6.0],
                       [-2.0, -9.0, -15.0, -25.0, -7.0, -7.5, -2.0, 9.0]], dtype=torch.float64)
    tau = 2.0 ** torch.arange(1, 15, dtype=torch.float64)
    nu, D = st.wv_jacobian(th, tau)
    for i in range(2):
        ref = torch.autograd.functional.jacobian(lambda t: st.wv(t, tau), th[i])
        torch.testing.assert_close(D[i], ref, rtol=1e-9, atol=0)
        torch.testing.assert_close(nu[i], st.wv(th[i], tau), rtol=1e-12, atol=0)
    # and the model implied by theta has the same WV through the package's own processes
    torch.testing.assert_close(st.to_sum(th[0]).haar_wv(tau), nu[0], rtol=1e-12, atol=0)


def test_nnls_matches_scipy():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((5, 3, 12))
    X[:, 2] = X[:, 0] * 0.9 + 0.1 * X[:, 2]  # nearly collinear columns
    y = rng.standard_normal((5, 12))
    got = G._nnls(torch.tensor(X), torch.tensor(y), sweeps=3000).numpy()
    for i in range(5):
        ref, _ = nnls(X[i].T, y[i])
        r_got = np.linalg.norm(X[i].T @ got[i] - y[i])
        r_ref = np.linalg.norm(X[i].T @ ref - y[i])
        assert r_got <= r_ref * (1 + 1e-8) and (got[i] >= 0).all()


def test_weights():
    x = simulate(parse_model("WN(sigma2=1.0)"), 2, 4096, 0)
    wv = wavelet_variance(x, 1.0)
    L = G.weight_factor(wv, "ci")
    torch.testing.assert_close(torch.diagonal(L @ L.mT, dim1=-2, dim2=-1), 1 / (wv.ci_high - wv.ci_low) ** 2)
    L = G.weight_factor(wv, "diag")
    torch.testing.assert_close(torch.diagonal(L @ L.mT, dim1=-2, dim2=-1), wv.dof / (2 * wv.variance**2))
    W = np.diag(np.arange(1.0, len(wv) + 1))
    L = G.weight_factor(wv, W)
    torch.testing.assert_close(L[1] @ L[1].mT, torch.tensor(W))


# ------------------------------------------------------------------------------------------- recovery

CASES = {
    "WN + AR1": ("WN(sigma2=1e-4) + AR1(phi=0.995, sigma2=2e-7)", 2**15),
    # two AR1 whose sum gives a flat WV region over about two decades of scales
    "WN + 2*AR1": ("WN(sigma2=1e-4) + AR1(phi=0.98, sigma2=4e-7) + AR1(phi=0.9995, sigma2=1e-8)", 2**16),
    "WN + RW": ("WN(sigma2=1e-4) + RW(gamma2=1e-9)", 2**15),
    "WN + QN + RW": ("QN(q2=4e-5) + WN(sigma2=1e-5) + RW(gamma2=1e-9)", 2**15),
}


@pytest.mark.parametrize("case", list(CASES))
def test_recovery_inside_bootstrap_intervals(case):
    """True parameters lie inside estimate -/+ 4 bootstrap sd (unconstrained scale): a miss has probability
    ~1e-4 per parameter under the bootstrap's normal approximation."""
    true = parse_model(CASES[case][0])
    T = CASES[case][1]
    x = simulate(true, 1, T, seed=11)
    res = gmwm(x, case, freq=100.0, seed=1)
    boot = gmwm_bootstrap(res, n_boot=30, seed=5, simulate=simulate, n_starts=60)
    iv = boot.intervals(0, z=4.0)
    for name, v in params(true).items():
        lo, hi = iv[name]
        assert lo <= v <= hi, (case, name, v, lo, hi)
    # the fitted model is a package model: its own WV is the implied WV and it round-trips as a string
    torch.testing.assert_close(res.model.haar_wv(res.wv.tau.double()), res.implied[0], rtol=1e-12, atol=0)
    assert parse_model(res.model.to_string()) == res.model


def test_three_axes_at_once():
    axes = [parse_model("WN(sigma2=1e-4) + AR1(phi=0.99, sigma2=1e-6)"),
            parse_model("WN(sigma2=4e-4) + AR1(phi=0.999, sigma2=1e-8)"),
            parse_model("WN(sigma2=2e-5) + AR1(phi=0.95, sigma2=1e-5)")]
    x = np.stack([simulate(a, 1, 2**15, seed=20 + i)[0] for i, a in enumerate(axes)])
    res = gmwm(x, "WN + AR1", freq=100.0)
    assert isinstance(res.model, SensorModel) and res.objective.shape == (3,)
    boot = gmwm_bootstrap(res, n_boot=30, seed=3, simulate=simulate, n_starts=60)
    for i, a in enumerate(axes):
        iv = boot.intervals(i, z=4.0)
        for name, v in params(a).items():
            assert iv[name][0] <= v <= iv[name][1], (i, name, v, iv[name])
    # batching does not change a fit: series 1 alone gives the same model
    alone = gmwm(x[1], "WN + AR1", freq=100.0)
    for k, v in params(alone.model).items():
        assert math.isclose(v, params(res.models[1])[k], rel_tol=1e-6)


@pytest.mark.parametrize("truth, T", [
    ("WN(sigma2=1e-4) + AR1(phi=0.98, sigma2=4e-7) + AR1(phi=0.9995, sigma2=1e-8)", 2**14),
    ("WN(sigma2=1e-4) + RW(gamma2=1e-9)", 2**14),
])
def test_optimum_never_above_truth(truth, T):
    """Over 16 seeds (fitted as one batch), the objective at the fit is never above its value at the truth."""
    true = parse_model(truth)
    x = simulate(true, 16, T, seed=100)
    res = gmwm(x, Sum([type(p)() for p in true]), freq=100.0, seed=2)
    at_truth = objective_at(res, true)
    assert (res.objective <= at_truth * (1 + 1e-9)).all(), (res.objective, at_truth)
    assert (res.objective < at_truth).float().mean() > 0.9


def test_ar1_terms_sorted_and_model_start_used():
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.9995, sigma2=1e-8) + AR1(phi=0.98, sigma2=4e-7)")
    x = simulate(true, 1, 2**15, seed=4)
    res = gmwm(x, true, freq=100.0, n_starts=1, n_polish=1)  # the set values serve as a start
    phis = [p.phi for p in res.model if p.name == "AR1"]
    assert phis == sorted(phis)
    assert float(res.objective) <= float(objective_at(res, true))


def test_drift_sign_from_series():
    true = parse_model("WN(sigma2=1e-4) + DR(omega=-2e-6)")
    res = gmwm(simulate(true, 1, 2**14, seed=0), "WN + DR", freq=10.0)
    omega = [p.omega for p in res.model if p.name == "DR"][0]
    assert omega < 0 and abs(omega / -2e-6 - 1) < 0.2


# ------------------------------------------------------------------------------------------ bad input

def test_bad_input():
    x = simulate(parse_model("WN(sigma2=1.0)"), 1, 64, 0)[0]
    with pytest.raises(TorchinsError, match="at most 5 parameters for 5 scales"):
        gmwm(x, "WN + RW + 2*AR1", freq=1.0)
    with pytest.raises(TorchinsError, match="random constant"):
        gmwm(x, "WN + RC", freq=1.0)
    with pytest.raises(TorchinsError, match="process"):
        gmwm(x, "WN + BOGUS", freq=1.0)
    with pytest.raises(TorchinsError, match="freq"):
        gmwm(x, "WN")
    with pytest.raises(TorchinsError, match="constant"):
        gmwm(np.ones(100), "WN", freq=1.0)
    with pytest.raises(TorchinsError, match="weights"):
        gmwm(x, "WN", freq=1.0, weights=np.ones(3))
    with pytest.raises(TorchinsError, match="one per series"):
        gmwm(np.stack([x, x]), ["WN", "WN", "WN"], freq=1.0)
    with pytest.raises(TorchinsError, match="optimizer"):
        gmwm(x, "WN", freq=1.0, optimizer="sgd")


def test_bootstrap_with_package_generator():
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.99, sigma2=1e-6)")
    res = gmwm(simulate(true, 1, 2**12, seed=8), "WN + AR1", freq=100.0)
    boot = gmwm_bootstrap(res, n_boot=4, seed=1)  # series drawn by Sum.sample
    assert boot.samples[0].shape == (4, 3) and torch.isfinite(boot.samples[0]).all()
    assert boot.names[0] == ["WN[1].sigma2", "AR1[1].phi", "AR1[1].sigma2"]
    iv = boot.intervals(0)
    assert all(lo <= float(v) <= hi for (lo, hi), v in zip(iv.values(), boot.estimate[0]))
