"""WIC model ranking and automatic selection."""
from __future__ import annotations

import sys

import pytest
import torch
from test_calibration_gmwm import simulate

from torchins.calibration import gmwm, rank_models, select_model, submodels, wavelet_variance, wic
from torchins.calibration.gmwm import Structure
from torchins.errors import TorchinsError
from torchins.processes import Sum, parse_model

S = sys.modules["torchins.calibration.selection"]


def test_penalty_is_twice_the_parameter_count_with_inverse_variance_weights():
    """With Omega = V^-1 ('diag' weights are exactly the inverse chi-square variances) the WIC penalty is 2P."""
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.99, sigma2=1e-6) + RW(gamma2=1e-10)")
    wv = wavelet_variance(simulate(true, 2, 2**14, seed=1), 100.0)
    res = gmwm(wv, "WN + AR1 + RW", weights="diag")
    total, pen = wic(res)
    torch.testing.assert_close(pen, torch.full((2,), 8.0, dtype=torch.float64), rtol=1e-6, atol=0)
    torch.testing.assert_close(total, res.objective + pen)


def test_submodels():
    subs = submodels("WN + RW + 2*AR1")
    assert len(subs) == 2 * 2 * 3 - 1 and subs[0] in ("WN", "RW", "AR1")
    assert "WN + RW + 2*AR1" in subs and "2*AR1" in subs


def test_selection_keeps_every_true_component():
    """The selected model contains all processes of a clearly identifiable truth (it may add collapsed
    terms only if they tie, and ties go to the smaller model)."""
    true = parse_model("WN(sigma2=1e-4) + AR1(phi=0.995, sigma2=1e-6)")
    wv = wavelet_variance(simulate(true, 3, 2**15, seed=7), 100.0)
    rk = select_model(wv, max_model="WN + RW + 2*AR1", n_starts=60)
    for i, m in enumerate(rk.models):
        names = [t.name for t in m]
        assert "WN" in names and "AR1" in names, m
        # a selected model keeps no collapsed term when the model without it was a candidate
        best = rk.results[int(rk.best_index()[i])]
        for k in S._negligible(best, i):
            pruned = Sum([t for j, t in enumerate(m) if j != k])
            assert Structure.of(pruned).label() not in rk.labels
    labels = [rk.labels[int(k)] for k in rk.best_index()]
    wics = rk.wic[:, 0]
    # models that miss a component are clearly worse than the truth's structure
    for bad in ("WN", "AR1", "RW", "WN + RW"):
        assert wics[rk.labels.index(bad)] > 2 * wics[rk.labels.index("WN + AR1")]
    assert "| model | WIC |" in rk.table(0) and rk.table(0).splitlines()[2].startswith(f"| {labels[0]} |")


def test_rank_models_bad_input():
    with pytest.raises(TorchinsError, match="WaveletVariance"):
        rank_models([1, 2, 3], ["WN"])
    wv = wavelet_variance(simulate(parse_model("WN(sigma2=1.0)"), 1, 256, 0), 1.0)
    with pytest.raises(TorchinsError, match="at least one model"):
        rank_models(wv, [])
