"""AVLR: exact recovery on closed-form Allan variances, the bias-instability substitute, automatic regions."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchins.calibration import allan_variance, avlr, avlr_auto
from torchins.errors import TorchinsError
from torchins.processes import DR, QN, RW, WN, parse_model

F = 200.0
M = 2.0 ** np.arange(0, 24)  # cluster sizes in samples
TAUS = M / F


def theoretical(model):
    return TAUS, model.allan_variance(torch.tensor(M)).numpy()


@pytest.mark.parametrize("proc, region, key", [
    (WN(sigma2=3e-6), (0.005, 1e4), "N"),
    (QN(q2=2e-7), (0.005, 1e4), "Q"),
    (DR(omega=5e-9), (0.005, 1e4), "R"),
    (RW(gamma2=4e-12), (1e2, 4e4), "K"),  # the discrete RW's AV has slope 1/2 up to O(1/m^2)
])
def test_pure_process_recovered_exactly(proc, region, key):
    """One process alone: the IEEE coefficient matches the process's own conversion, the model is the process."""
    name = proc.name.lower()
    res = avlr(theoretical(proc), freq=F, **{name: region})
    assert math.isclose(res.coefficients[key], float(proc.ieee952(F)), rel_tol=1e-8)
    (term,) = [t for t in res.model if t.name == proc.name]
    for k in proc.param_names:
        assert math.isclose(float(getattr(term, k)), float(getattr(proc, k)), rel_tol=2e-8)


def test_bias_instability_as_ar1():
    B = 1e-4
    level = 2 * math.log(2) / math.pi * B * B
    taus = TAUS[5:15]
    av = np.full(taus.shape, level)
    av[4] *= 0.999  # the flat region's minimum fixes where the AR1 peaks
    res = avlr((taus, av), bi=(taus[0], taus[-1]), freq=F)
    assert math.isclose(res.coefficients["B"], B * math.sqrt(0.999) ** (1 / len(taus)), rel_tol=1e-12)
    assert res.tau_bi == taus[4]
    (ar,) = res.model.terms
    m_b = round(res.tau_bi * F)
    grid = torch.arange(max(1, m_b // 3), 3 * m_b, dtype=torch.float64)
    model_av = ar.allan_variance(grid)
    # the AR1's AV equals the BI level at tau_b and peaks within 1% of it
    lvl = 2 * math.log(2) / math.pi * res.coefficients["B"] ** 2
    assert math.isclose(float(ar.allan_variance(torch.tensor([float(m_b)]))[0]), lvl, rel_tol=1e-10)
    assert abs(float(grid[model_av.argmax()]) / m_b - 1) < 0.01
    dropped = avlr((taus, av), bi=(taus[0], taus[-1]), wn=(taus[0], taus[1]), freq=F, bi_model=None)
    assert [t.name for t in dropped.model] == ["WN"] and "B" in dropped.coefficients


def test_auto_regions_white_noise_and_random_walk():
    true = parse_model("WN(sigma2=1e-4) + RW(gamma2=1e-14)")
    res = avlr_auto(theoretical(true), freq=F)
    assert res.regions["wn"][0] == TAUS[0] and res.regions["rw"][1] == TAUS[-1] and not res.notes
    # the regions include levels where the other process still contributes: allow 10%
    assert abs(res.coefficients["N"] / float(true.terms[0].ieee952(F)) - 1) < 0.1
    assert abs(res.coefficients["K"] / float(true.terms[1].ieee952(F)) - 1) < 0.1
    assert [t.name for t in res.model] == ["WN", "RW"]


def test_auto_on_simulated_series_and_tangent_fallback():
    rng = np.random.default_rng(0)
    x = 1e-2 * rng.standard_normal(2**16)  # white noise only: no rising part
    res = avlr_auto(allan_variance(x, 100.0))
    assert abs(res.coefficients["N"] / (1e-2 / math.sqrt(100.0)) - 1) < 0.05
    assert res.notes and "tangent" in res.notes[0]
    assert res.adev_line("wn", [1.0])[0] == pytest.approx(res.coefficients["N"])


def test_bad_input():
    av = allan_variance(np.random.default_rng(1).standard_normal((2, 1000)), 10.0)
    with pytest.raises(TorchinsError, match="one series"):
        avlr(av, wn=(0.1, 1))
    with pytest.raises(TorchinsError, match="containing some of the taus"):
        avlr(av[0], wn=(1e3, 1e4))
    with pytest.raises(TorchinsError, match="tau_min <= tau_max"):
        avlr(av[0], wn=(1.0, 0.1))
    with pytest.raises(TorchinsError, match="no region"):
        avlr(av[0])
    with pytest.raises(TorchinsError, match="freq"):
        avlr((av.taus, av.variance[0]), wn=(0.1, 1))
    with pytest.raises(TorchinsError, match="bi_model"):
        avlr(av[0], bi=(0.2, 2), bi_model="three AR1")


def test_long_rule_takes_white_noise_from_the_long_scale_line_of_a_gauss_markov_peak():
    """WN + one AR1 whose ADEV rises to a peak near 1.9 tau_c and falls with slope -1/2 beyond it: the short
    rule takes white noise as the tangent at the first level, the long rule from the -1/2 line beyond the peak,
    whose level is the AR1's long-term white-noise equivalent N^2 = 2 var tau_c (the AV of a GM process at
    tau >> tau_c is 2 var tau_c / tau)."""
    tau_c, var = 2.0, 5e-8
    phi = math.exp(-1 / (tau_c * F))
    model = WN(sigma2=1e-14) + parse_model(f"AR1(phi={phi!r}, sigma2={var * (1 - phi * phi)!r})")
    taus, av = theoretical(model)
    keep = taus < 1000  # as a recording of a few hours shows it: the ADEV's minimum is at the first level
    av = (taus[keep], av[keep])
    short, long = avlr_auto(av, freq=F), avlr_auto(av, freq=F, rule="long")
    assert short.regions["wn"][1] <= TAUS[1]  # at the shortest scales (a tangent or the first levels)
    assert long.regions["wn"][0] > 4 * tau_c  # beyond the peak (1.9 tau_c), where the slope is near -1/2
    assert long.coefficients["N"] == pytest.approx(math.sqrt(2 * var * tau_c), rel=0.05)
    assert short.regions["rw"][1] < 10 * tau_c  # the short rule's random walk is the AR1's rise
    assert long.regions["rw"][0] >= long.regions["wn"][1]  # the long rule's comes after its white noise
    # beyond the white-noise line there is no rise: the tangent from below, far smaller than the rise's
    assert long.coefficients["K"] < 1e-2 * short.coefficients["K"]
    assert any("long-scale" in n for n in long.notes)


def test_rules_agree_without_a_correlated_process():
    true = parse_model("WN(sigma2=1e-4) + RW(gamma2=1e-14)")
    a, b = avlr_auto(theoretical(true), freq=F), avlr_auto(theoretical(true), freq=F, rule="long")
    assert a.coefficients == b.coefficients and a.regions == b.regions
    with pytest.raises(TorchinsError, match="rule"):
        avlr_auto(theoretical(true), freq=F, rule="middle")


def test_turn_on_bias_is_the_recording_variance_beyond_white_noise():
    """A stationary AR1 recorded 500 correlation times: the RC variance estimates its stationary variance,
    within the sampling error of a variance from ~250 effectively independent stretches (+-4 sd)."""
    from torchins.calibration import turn_on_bias
    from torchins.processes import AR1

    phi, s2, wn = 0.99, 1e-6, 4e-6
    ar = AR1(phi=phi, sigma2=s2)
    x = (ar + WN(sigma2=wn)).sample([0], 50_000, seed=2)[0].numpy()
    rc = turn_on_bias(x, WN(sigma2=wn) + RW(gamma2=1e-12))
    var = s2 / (1 - phi**2)
    n_eff = x.size * (1 - phi) / (1 + phi)
    assert abs(float(rc.sigma2) / var - 1) < 4 * math.sqrt(2 / n_eff)
    assert turn_on_bias(np.zeros(10), WN(sigma2=1.0)) is None
