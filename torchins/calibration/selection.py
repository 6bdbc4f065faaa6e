"""GMWM model selection with the wavelet variance information criterion (WIC, also WVIC, of the GMWM
literature: Stebler, Guerrier, Skaloud and Victoria-Feser, IEEE Trans. Aerosp. Electron. Syst. 50(3), 2014).

The WIC estimates the expected weighted prediction error of a model's WV for a new, independent empirical WV:

    WIC = Q(theta_hat) + 2 tr(Omega V Omega D (D^T Omega D)^+ D^T)

with Q the GMWM objective at the optimum, D = d nu / d theta (J x P) at the optimum, Omega the weight matrix
and V the covariance of nu_hat. The penalty is the optimism of the fit, from the first-order expansion
``nu(theta_hat) - nu(theta_0) = D (D^T Omega D)^{-1} D^T Omega (nu_hat - nu_0)``; with Omega = V^{-1} it is
2 P, an AIC. Here V is diagonal, ``V_jj = 2 nu_hat_j^2 / eta_j`` (the chi-square law behind the intervals),
which neglects the correlation between scales (the paper also allows a bootstrap estimate of V). The
pseudo-inverse makes a term whose amplitude has collapsed to zero count for nothing, so on ties the smaller
model is preferred.
"""
from __future__ import annotations

__all__ = ["ModelRanking", "rank_models", "select_model", "submodels", "wic"]

import itertools
import math
from dataclasses import dataclass, replace

import torch

from ..errors import TorchinsError, bad_input
from ..processes import SensorModel, as_sum
from .gmwm import GMWMResult, Structure, gmwm
from .variance import WaveletVariance


def wic(result: GMWMResult) -> tuple[torch.Tensor, torch.Tensor]:
    """(WIC, penalty), each `(...)` over the fitted series of `result` (module docstring)."""
    wv = result.wv
    J = len(wv)
    B = len(result.models)
    nu_hat = wv.variance.reshape(B, J)
    V = torch.diag_embed(2.0 * nu_hat**2 / wv.dof)
    L = result.weight_factors.reshape(B, J, J)
    Om = L @ L.transpose(-1, -2)
    tau = wv.tau.to(torch.float64)
    pen = torch.empty(B, dtype=torch.float64)
    for i, (st, th) in enumerate(zip(result.structures, result.theta)):
        D = st.wv_jacobian(th, tau)[1]  # (J, P)
        F = D.T @ Om[i] @ D
        H = D @ torch.linalg.pinv(F, hermitian=True, rtol=1e-10) @ D.T
        pen[i] = 2.0 * torch.trace(Om[i] @ V[i] @ Om[i] @ H)
    shape = wv.batch_shape
    return result.objective + pen.reshape(shape), pen.reshape(shape)


@dataclass(frozen=True)
class ModelRanking:
    """Candidates fitted to the same WV, with their WIC.

    Attributes:
        labels: candidate structures ("WN + 2*AR1", ...), in the order given.
        wic, objective, penalty: `(n_candidates, ...)` per candidate and series.
        results: the `GMWMResult` of each candidate.
    """

    labels: list
    wic: torch.Tensor
    objective: torch.Tensor
    penalty: torch.Tensor
    results: list

    n_params: list = None

    def best_index(self) -> torch.Tensor:
        """`(...)` index of the smallest WIC per series; among candidates within 1e-6 (relative) of it, the one
        with the fewest parameters (a model whose extra term collapsed fits exactly as well as the smaller one)."""
        w = self.wic.reshape(len(self.labels), -1)
        tie = w <= w.amin(0) * (1 + 1e-6) + 1e-12
        size = torch.tensor(self.n_params, dtype=torch.float64).unsqueeze(-1) + 1e-3 * w / w.abs().amax(0).clamp_min(1e-300)
        return torch.where(tie, size, math.inf).argmin(0).reshape(self.wic.shape[1:])

    @property
    def models(self) -> list:
        """The selected `Sum` per series (flattened batch order)."""
        best = self.best_index().reshape(-1)
        return [self.results[int(k)].models[i] for i, k in enumerate(best)]

    @property
    def model(self):
        """The selected model: a `Sum` for one series, a `SensorModel` for three."""
        ms = self.models
        if len(ms) == 1:
            return ms[0]
        if len(ms) == 3:
            return SensorModel(ms)
        raise TorchinsError(f"model selection: {len(ms)} series; use .models (one Sum per series)")

    def table(self, series: int = 0) -> str:
        """Markdown table of the candidates for one series, best first."""
        w = self.wic.reshape(len(self.labels), -1)[:, series]
        o = self.objective.reshape(len(self.labels), -1)[:, series]
        p = self.penalty.reshape(len(self.labels), -1)[:, series]
        rows = ["| model | WIC | objective | penalty |", "|---|---|---|---|"]
        best = int(self.best_index().reshape(-1)[series])
        for k in [best] + [k for k in w.argsort().tolist() if k != best]:
            rows.append(f"| {self.labels[k]} | {float(w[k]):.4g} | {float(o[k]):.4g} | {float(p[k]):.3g} |")
        return "\n".join(rows)


def rank_models(wv: WaveletVariance, candidates: list, weights: str | torch.Tensor = "ci", **gmwm_kwargs: object
                ) -> ModelRanking:
    """Fit every candidate model (strings, `Sum`s) to `wv` with `gmwm` and compute their WIC."""
    if not isinstance(wv, WaveletVariance):
        raise bad_input("rank_models", "wv", type(wv).__name__, "a WaveletVariance (see wavelet_variance)")
    cands = [as_sum(c) for c in candidates]
    if not cands:
        raise bad_input("rank_models", "candidates", candidates, "at least one model")
    results = [gmwm(wv, c, weights=weights, **gmwm_kwargs) for c in cands]
    labels = [Structure.of(c).label() for c in cands]
    n_params = [Structure.of(c).n_params for c in cands]
    for _ in range(4):
        wics, pens = zip(*(wic(r) for r in results))
        ranking = ModelRanking(labels=labels, wic=torch.stack(wics), objective=torch.stack([r.objective for r in results]),
                               penalty=torch.stack(pens), results=results, n_params=n_params)
        if not _refit_pruned(ranking, wv, gmwm_kwargs):
            break
    return ranking


def _negligible(result: GMWMResult, i: int, tol: float = 1e-3) -> list[int]:
    """Terms of series i's fit whose WV moves the standardised fit by less than `tol` at every scale."""
    J = len(result.wv)
    L = result.weight_factors.reshape(-1, J, J)[i]
    comp = result.components(i) @ L
    return [k for k in range(comp.shape[0]) if float(comp[k].abs().max()) < tol]


def _refit_pruned(rk: ModelRanking, wv: WaveletVariance, gmwm_kwargs) -> bool:
    """When a series' selected model has collapsed terms, refit the candidate without them from the pruned
    fit: a smaller structure can miss that optimum in its own search, and then loses the tie it should win.
    Updates `rk.results` in place; True when some candidate improved."""
    J = len(wv)
    changed = False
    for i, k in enumerate(rk.best_index().reshape(-1).tolist()):
        res = rk.results[k]
        drop = _negligible(res, i)
        if not drop or len(drop) == len(res.models[i]):
            continue
        pruned = type(res.models[i])([t for j, t in enumerate(res.models[i]) if j not in drop])
        label = Structure.of(pruned).label()
        if label not in rk.labels:
            continue
        k2 = rk.labels.index(label)
        one = _series_wv(wv, i)
        kw = {key: v for key, v in gmwm_kwargs.items() if key not in ("start",)}
        Lw = res.weight_factors.reshape(-1, J, J)[i]
        refit = gmwm(one, pruned, weights=(Lw @ Lw.T).numpy(), start=pruned, **kw)  # the same Omega
        target = rk.results[k2]
        if float(refit.objective) < float(target.objective.reshape(-1)[i]) * (1 - 1e-9):
            target.models[i], target.theta[i] = refit.models[0], refit.theta[0]
            target.objective.view(-1)[i] = refit.objective.reshape(())
            target.implied.view(-1, J)[i] = refit.implied.reshape(J)
            changed = True
    return changed


def _series_wv(wv: WaveletVariance, i: int) -> WaveletVariance:
    J = len(wv)
    return replace(wv, variance=wv.variance.reshape(-1, J)[i], ci_low=wv.ci_low.reshape(-1, J)[i],
                   ci_high=wv.ci_high.reshape(-1, J)[i], channels=None)


def submodels(max_model: str | object) -> list[str]:
    """Every non-empty sub-model of `max_model` (up to the count of each process), smallest first."""
    counts: dict[str, int] = {}
    for t in as_sum(max_model):
        counts[t.name] = counts.get(t.name, 0) + 1
    kinds = list(counts)
    out = []
    for combo in itertools.product(*(range(counts[k] + 1) for k in kinds)):
        if sum(combo):
            out.append(" + ".join(k if c == 1 else f"{c}*{k}" for k, c in zip(kinds, combo) if c))
    out.sort(key=lambda s: Structure.of(s).n_params)
    return out


def select_model(wv: WaveletVariance, max_model: str | object = "WN + QN + RW + DR + 3*AR1",
                 weights: str | torch.Tensor = "ci", **gmwm_kwargs: object) -> ModelRanking:
    """Automatic GMWM model selection: rank every sub-model of `max_model` that the WV can identify (no more
    parameters than scales) by WIC. Cost grows with the number of sub-models (63 for the default)."""
    J = len(wv)
    cands = [c for c in submodels(max_model) if Structure.of(c).n_params <= J]
    return rank_models(wv, cands, weights=weights, **gmwm_kwargs)
