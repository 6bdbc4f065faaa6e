"""A process defined here only, through the `Process` protocol, works in simulation, in the filter and in GMWM.

`TGM` is a first-order Gauss-Markov process parameterised by its correlation length (samples) and stationary
variance, fitted by GMWM on log scales (the built-in AR1 uses logit phi): nothing outside this file knows it. It
is declared with ``register=False`` and registered per test (`monkeypatch`), so that the other tests see the
built-in family only.
"""
import math

import numpy as np
import pytest
import torch
from scipy import stats

from torchins.aiding import GNSS
from torchins.calibration.gmwm import gmwm
from torchins.generators import static
from torchins.montecarlo import monte_carlo
from torchins.noise import ModelNoise
from torchins.processes import (
    AR1,
    PROCESS_TYPES,
    WN,
    Process,
    Recursion,
    StateBlock,
    StateRow,
    Sum,
    ar1_haar_wv,
    parse_model,
)
from torchins.statespace import ImuModel, build_state_space

POS = (0.0, math.inf, True, True)  # (0, inf)


class TGM(Process, register=False):
    """Gauss-Markov process of correlation `length` (samples) and stationary `variance` (unit^2):
    x_t = phi x_{t-1} + e_t, phi = exp(-1 / length), Var(e) = variance (1 - phi^2), x_{-1} stationary."""

    name, param_names, n_states = "TGM", ("length", "variance"), 1
    bounds = {"length": POS, "variance": (0.0, math.inf, False, True)}
    transforms = {"length": "log", "variance": "log"}
    wv_amplitude, wv_shape = "variance", ("length",)

    @classmethod
    def unit_wv(cls, shape, tau):
        (length,) = shape
        return ar1_haar_wv(torch.exp(-1.0 / length), -torch.expm1(-2.0 / length), tau / 2.0)

    def _haar_wv(self, tau):
        what = "computing its wavelet variance"
        return self._p("variance", what) * self.unit_wv((self._p("length", what),), tau)

    def state_block(self, p):
        length, v = p("length"), p("variance")
        return StateBlock(rows=(StateRow(phi=torch.exp(-1.0 / length), q=v * -torch.expm1(-2.0 / length),
                                         c=p.one, p0=v),))

    def sampler_term(self):
        length, v = self._float("length", "sampling"), self._float("variance", "sampling")
        one_minus_phi2 = -math.expm1(-2.0 / length)
        return Recursion(math.exp(-1.0 / length), math.sqrt(v * one_minus_phi2), init_div=math.sqrt(one_minus_phi2))

    def resampled(self, r):
        return TGM(length=self.length * r, variance=self.variance)

    @classmethod
    def random_shapes(cls, gen, size, max_scale):
        lo, hi = math.log(0.25), math.log(4.0 * max_scale)
        return (torch.exp(lo + (hi - lo) * torch.rand(size, generator=gen, dtype=torch.float64)).sort(-1).values,)


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(PROCESS_TYPES, "TGM", TGM)


def as_ar1(p: TGM) -> AR1:
    phi = math.exp(-1.0 / p.length)
    return AR1(phi=phi, sigma2=p.variance * (1.0 - phi * phi))


def brute_wv(p: TGM, tau: int) -> float:
    """Var of the Haar coefficient from the autocovariance variance phi^|h| (numpy, no torchins formula)."""
    i = np.arange(tau)
    cov = p.variance * np.exp(-np.abs(i[:, None] - i[None, :]) / p.length)
    h = np.r_[-np.ones(tau // 2), np.ones(tau // 2)] / tau
    return float(h @ cov @ h)


def test_closed_forms_match_the_autocovariance_and_the_model_string(registered):
    p = TGM(length=40.0, variance=2e-3)
    taus = [2, 4, 16, 64, 256, 1024]
    wv = p.haar_wv(torch.tensor(taus))
    for tau, got in zip(taus, wv.tolist()):
        assert got == pytest.approx(brute_wv(p, tau), rel=1e-10)
    assert torch.allclose(p.allan_variance(torch.arange(1, 9)), 2 * p.haar_wv(2 * torch.arange(1, 9)), rtol=1e-15)
    assert parse_model(p.to_string() + " + WN(1e-4)") == Sum([p, WN(1e-4)])


def test_samples_have_its_wavelet_variance_within_chi_square_bounds():
    model = Sum([TGM(length=200.0, variance=1e-2), WN(1e-4)])
    T = 2**17
    x = model.sample(1, T, seed=11, tag="tgm")[0].numpy()
    c = np.r_[0.0, np.cumsum(x)]
    for j in range(1, 14):
        tau, half = 2**j, 2 ** (j - 1)
        w = ((c[tau:] - c[half:len(c) - half]) - (c[half:len(c) - half] - c[:len(c) - tau])) / tau
        eta = max(len(w) / tau, 1.0)  # conservative equivalent degrees of freedom (eta_3)
        lo, hi = stats.chi2.ppf([1e-5, 1 - 1e-5], eta) / eta
        nu = float(model.haar_wv(torch.tensor([tau]))[0])
        assert lo < float(np.mean(w**2)) / nu < hi, (tau, float(np.mean(w**2)), nu)
    # the stationary start: x_{-1} has the stationary variance, so x_0 does (over many replicates)
    x0 = Sum([TGM(length=200.0, variance=1e-2)]).sample(4000, 1, seed=12, tag="tgm0")[:, 0].numpy()
    lo, hi = stats.chi2.ppf([1e-5, 1 - 1e-5], len(x0)) / len(x0)
    assert lo < float(np.mean(x0**2)) / 1e-2 < hi
    zero = Sum([TGM(length=200.0, variance=1e-2)]).sample(3, 1, seed=12, tag="tgm0", stationary=False)
    assert float(zero.abs().max()) < 1.0  # one innovation of sd 0.014, not the stationary spread


def test_state_space_is_that_of_the_equivalent_ar1():
    p = TGM(length=1500.0, variance=1e-8)
    a = build_state_space(ImuModel(gyro=Sum([WN(1e-6), p]), accel=WN(1e-4)))
    b = build_state_space(ImuModel(gyro=Sum([WN(1e-6), as_ar1(p)]), accel=WN(1e-4)))
    for k in ("phi", "q", "p0", "c", "white"):
        assert torch.allclose(getattr(a, k), getattr(b, k), rtol=1e-13, atol=0), k
    assert a.labels == ("gyro.x.TGM[0]", "gyro.y.TGM[0]", "gyro.z.TGM[0]")


def test_true_model_filter_stays_consistent():
    """Per replicate the time-averaged NEES has expectation 6 for a consistent filter; the replicates are
    independent, so their mean lies within a few standard errors of 6 (as tests/test_consistency.py)."""
    gyro = Sum([WN(1e-3**2), TGM(length=2000.0, variance=1e-4**2)])
    accel = Sum([WN(1e-2**2), TGM(length=5000.0, variance=5e-3**2)])
    traj = static(duration=60.0, freq=100.0)
    gnss = GNSS(rate=1.0, sigma_h=1.0, sigma_v=2.0, outages=[(20.0, 40.0)])
    res = monte_carlo(traj, truth=ModelNoise(gyro=gyro, accel=accel), filter_model=ImuModel(gyro=gyro, accel=accel),
                      aiding=gnss, n_runs=200, seed=5)
    e = torch.cat([res.position_error, res.orientation_error], -1)
    nees = torch.einsum("nei,neij,nej->ne", e, torch.linalg.inv(res.covariance), e).mean(1).numpy()
    se = nees.std(ddof=1) / math.sqrt(len(nees))
    assert abs(nees.mean() - 6.0) < 5.0 * se, (nees.mean(), se)


def test_gmwm_recovers_its_parameters(registered):
    true = TGM(length=50.0, variance=1e-2)
    T = 2**17
    x = Sum([true, WN(1e-3)]).sample(1, T, seed=21, tag="tgm-fit")[0]
    fit = gmwm(x, Sum([TGM(), WN()]), freq=100.0, seed=0)
    got = fit.model.terms[0]
    assert isinstance(got, TGM)
    # relative standard deviation of a variance (and correlation) estimate of a Gauss-Markov series of
    # T / length independent stretches: about sqrt(2 length / T); 5 of them
    tol = 5.0 * math.sqrt(2.0 * true.length / T)
    assert got.length == pytest.approx(true.length, rel=tol)
    assert got.variance == pytest.approx(true.variance, rel=tol)
    # the same fit as the built-in AR1 of the same WV (an independent parameterisation of one objective)
    ref = gmwm(x, "AR1 + WN", freq=100.0, seed=0)
    assert float(fit.objective) == pytest.approx(float(ref.objective), rel=1e-6)
    assert -1.0 / math.log(float(ref.model.terms[0].phi)) == pytest.approx(got.length, rel=1e-4)


def test_unregistered_process_is_refused_by_name():
    from torchins.errors import TorchinsError

    x = Sum([WN(1.0)]).sample(1, 1024, seed=0)[0]
    with pytest.raises(TorchinsError, match="TGM.*registered process"):
        gmwm(x, Sum([TGM(), WN()]), freq=100.0)
    with pytest.raises(TorchinsError, match="TGM"):
        parse_model("WN + TGM")
