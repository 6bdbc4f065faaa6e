"""Generalised method of wavelet moments (GMWM): fit a sum of WN, QN, RW, DR and AR1 processes to a Haar WV.

    theta_hat = argmin (nu_hat - nu(theta))^T Omega (nu_hat - nu(theta))

`nu(theta)` is the theoretical Haar WV of the model (the sum of the terms' WVs, from `torchins.processes`);
every term's WV is linear in its amplitude (WN sigma2, QN q2, RW gamma2, DR omega^2, AR1 sigma2), the AR1
shape depends on phi. Parameters are optimised unconstrained: log amplitudes and logit(phi).

Search (why: sums of AR1 are weakly identifiable and the objective has several local minima; simts' single
conjugate-gradient run from one guess often stops far from the optimum, even for WN + RW):
  1. `n_starts` random AR1 shapes per series (correlation times log-uniform from 0.25 sample to 4x the
     largest scale), for each the optimal non-negative amplitudes by non-negative least squares (the model is
     linear in them), all scored at once as one `(series, starts)` tensor;
  2. `n_polish` of the best starts, with distinct AR1 shapes (plus the values set in the model, if any), are
     polished on all parameters by
     batched Levenberg-Marquardt (all series and starts at once), the best of them finished, unless already
     converged, by L-BFGS with strong-Wolfe line search (torch.optim.LBFGS);
  3. the best optimum is kept, its AR1 terms sorted by increasing phi. The spread of the polished optima is
     kept in the result (`polished_objective`, `n_distinct_optima`) to flag weak identifiability.

Weights: "ci" gives ``Omega = diag(1 / (ci_high - ci_low)^2)`` (as simts), "diag" the inverse chi-square
variances ``diag(eta_j / (2 nu_hat_j^2))``; an array `(J,)` (diagonal) or `(J, J)` is used as given.

One module, over 500 lines, because it is one estimator: the start search, both polish stages and the
parametric bootstrap share its objective and parameter transforms (which `torchins.calibration.mle` reuses).
"""
from __future__ import annotations

from typing import Any

__all__ = ["BootstrapResult", "GMWMResult", "gmwm", "gmwm_bootstrap", "objective", "objective_at", "one_model",
           "weight_factor"]

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import TorchinsError, bad_input
from ..processes import PROCESS_TYPES, SensorModel, Sum, as_sum
from ..threads import intra_op
from .structure import Structure, _unconstrained
from .variance import WaveletVariance, wavelet_variance

_WHERE = "gmwm"


def _parse_models(model, n_series: int) -> list[Sum]:
    if isinstance(model, SensorModel):
        model = list(model.axes)
    if isinstance(model, (list, tuple)):
        if len(model) != n_series:
            raise bad_input(_WHERE, "model", f"{len(model)} models", f"one model, or one per series ({n_series})")
        return [as_sum(m) for m in model]
    return [as_sum(model)] * n_series


# ------------------------------------------------------------------------------------------------ weights

def weight_factor(wv: WaveletVariance, weights) -> torch.Tensor:
    """L `(B, J, J)` with Omega = L L^T for the flattened series of `wv` (see module doc for the choices)."""
    J = len(wv)
    nu = wv.variance.reshape(-1, J)
    B = nu.shape[0]
    if isinstance(weights, str):
        if weights == "ci":
            w = 1.0 / (wv.ci_high - wv.ci_low).reshape(-1, J) ** 2
        elif weights == "diag":
            w = wv.dof / (2.0 * nu**2)
        else:
            raise bad_input(_WHERE, "weights", weights, "'ci', 'diag' or an array (J,) or (J, J)")
        return torch.diag_embed(w.sqrt())
    W = torch.as_tensor(np.asarray(weights, dtype=np.float64))
    if W.shape == (J,) or W.shape == (B, J):
        if not (W > 0).all():
            raise bad_input(_WHERE, "weights", "non-positive entries", "positive diagonal weights")
        return torch.diag_embed(W.sqrt().expand(B, J))
    if W.shape == (J, J) or W.shape == (B, J, J):
        try:
            L = torch.linalg.cholesky(0.5 * (W + W.transpose(-1, -2)))
        except RuntimeError:
            raise bad_input(_WHERE, "weights", "matrix", "a symmetric positive definite (J, J) matrix") from None
        return L.expand(B, J, J)
    raise bad_input(_WHERE, "weights", tuple(W.shape), f"'ci', 'diag', ({J},) or ({J}, {J}) for {J} scales")


def objective(st: Structure, theta: torch.Tensor, nu_hat: torch.Tensor, L: torch.Tensor,
              tau: torch.Tensor) -> torch.Tensor:
    """GMWM objective `(...)` for theta `(..., P)`, nu_hat `(..., J)`, weight factors L `(..., J, J)`."""
    r = ((nu_hat - st.wv(theta, tau)).unsqueeze(-2) @ L).squeeze(-2)
    return (r * r).sum(-1)


# ----------------------------------------------------------------------------------------------- starts

def _nnls(X: torch.Tensor, y: torch.Tensor, sweeps: int = 60) -> torch.Tensor:
    """Batched non-negative least squares min ||y - A X||, X `(..., K, J)`, y `(..., J)` -> A `(..., K)`.

    Projected coordinate descent on the normal equations with unit-diagonal scaling (K is small); enough to
    rank starting values, which L-BFGS then polishes.
    """
    Q = X @ X.transpose(-1, -2)
    b = (X @ y.unsqueeze(-1)).squeeze(-1)
    d = torch.sqrt(torch.diagonal(Q, dim1=-2, dim2=-1)).clamp_min(1e-300)
    Qn = Q / (d.unsqueeze(-1) * d.unsqueeze(-2))
    bn = b / d
    a = torch.zeros_like(bn)
    for _ in range(sweeps):
        for k in range(a.shape[-1]):
            a[..., k] = (a[..., k] + bn[..., k] - (Qn[..., k, :] * a).sum(-1)).clamp_min(0.0)
    return a / d


def _starts(st: Structure, nu_hat, L, tau, n_starts: int, gen: torch.Generator) -> torch.Tensor:
    """Random shapes (`Process.random_shapes`, AR1: correlation times) with NNLS amplitudes: theta `(B, S, P)`."""
    B, J = nu_hat.shape
    cols = st.columns
    S = n_starts if cols else 1
    groups = st._shaped_classes()
    if len(groups) == 1 and len(groups[0][0].wv_shape) == 1:
        (phi,) = groups[0][0].random_shapes(gen, (B, S, len(cols)), float(tau[-1]))
    else:
        phi = torch.empty(B, S, len(cols), dtype=torch.float64)
        for c, terms, cl in groups:
            n = len(c.wv_shape)
            for j, v in enumerate(c.random_shapes(gen, (B, S, len(terms)), float(tau[-1]))):
                phi[..., cl[j::n]] = v
    Xs = st.basis(phi, tau) @ L.unsqueeze(1)  # (B, S, K, J) standardised basis
    ys = (nu_hat.unsqueeze(-2) @ L).squeeze(-2).unsqueeze(1)  # (B, 1, J)
    amp = _nnls(Xs, ys.expand(B, S, J))
    kinds = [k for _, k in cols]
    if len(set(kinds)) <= 1:
        u = _unconstrained(kinds[0] if kinds else "logit", phi)
    else:
        u = torch.stack([_unconstrained(k, phi[..., j]) for j, k in enumerate(kinds)], -1)
    return torch.cat([_floored(amp, Xs).log(), u], -1)


def _floored(amp: torch.Tensor, Xs: torch.Tensor, level: float = 0.05) -> torch.Tensor:
    """Raise amplitudes `(..., K)` to where each term moves the standardised fit (basis `Xs (..., K, J)`) by
    `level` at its most visible scale: a log-amplitude near zero has a vanishing gradient, so a term dropped
    by NNLS or collapsed in a polish could never come back."""
    return torch.maximum(amp, level / Xs.abs().amax(-1))


def _diverse(st: Structure, th: torch.Tensor, score: torch.Tensor, k: int, sep: float = 0.5) -> torch.Tensor:
    """Indices of k good starts `th (S, P)` with distinct shapes: in increasing objective, a start is kept
    when its shape coordinates (`Process.shape_coordinate`; AR1: log correlation times) differ by more than
    `sep` from every kept one (else the best starts often sit in one basin); the best remaining fill up when
    too few are distinct."""
    order = score.argsort().tolist()
    if not st.ar:
        return torch.tensor(order[:k])
    log_tc = st.coordinates(th[:, len(st.kinds):])
    kept = []
    for i in order:
        if all((log_tc[i] - log_tc[j]).abs().max() > sep for j in kept):
            kept.append(i)
            if len(kept) == k:
                break
    kept += [i for i in order if i not in kept][: k - len(kept)]
    return torch.tensor(kept)


# -------------------------------------------------------------------------------------------------- polish

def _levenberg_marquardt(st: Structure, theta: torch.Tensor, nu_hat, L, tau, max_iter: int = 200,
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Batched Levenberg-Marquardt on independent problems: theta `(N, P)`, nu_hat `(N, J)`, L `(N, J, J)`.

    The objective is a weighted least-squares in few parameters, so Gauss-Newton steps with Marquardt's
    diagonal damping converge in tens of iterations; each problem has its own damping and stops on its own.
    Returns (theta `(N, P)`, objective `(N,)`, converged `(N,)` bool).
    """
    def eval_(th):
        nu, D = st.wv_jacobian(th, tau)
        r = ((nu_hat - nu).unsqueeze(-2) @ L).squeeze(-2)
        return r, -L.transpose(-1, -2) @ D, torch.nan_to_num((r * r).sum(-1), nan=math.inf)  # r, dr/dtheta, f

    with torch.no_grad():
        r, Jm, f = eval_(theta)
        lam = torch.full_like(f, 1e-3)
        active = torch.isfinite(f)
        P = theta.shape[-1]
        eye = torch.eye(P, dtype=theta.dtype)
        for _ in range(max_iter):
            if not active.any():
                break
            H = Jm.transpose(-1, -2) @ Jm
            g = (Jm.transpose(-1, -2) @ r.unsqueeze(-1)).squeeze(-1)
            d = torch.diagonal(H, dim1=-2, dim2=-1).clamp_min(1e-30)
            A = H + (lam.unsqueeze(-1) * d).unsqueeze(-1) * eye + 1e-14 * d.amax(-1)[:, None, None] * eye
            C, info = torch.linalg.cholesky_ex(A)
            step = torch.cholesky_solve(-g.unsqueeze(-1), C).squeeze(-1)
            step = torch.where((active & (info == 0)).unsqueeze(-1), step.nan_to_num(0.0), torch.zeros_like(step))
            # predicted decrease of the Gauss-Newton model: nothing left to gain means converged
            pred = -(step * g).sum(-1) - 0.5 * (step.unsqueeze(-2) @ H @ step.unsqueeze(-1)).reshape(-1)
            active = active & ~(pred <= 1e-12 * f.abs() + 1e-300)
            cand = theta + step
            rc, Jc, fc = eval_(cand)  # the Jacobian comes with the residual: one model evaluation per step
            ok = (fc < f) & active
            # converged: the accepted step no longer changes the objective or the parameters materially
            small = ((f - fc) <= 1e-11 * f.abs() + 1e-300) | (step.abs().amax(-1) < 1e-9)
            theta = torch.where(ok.unsqueeze(-1), cand, theta)
            r = torch.where(ok.unsqueeze(-1), rc, r)
            Jm = torch.where(ok[:, None, None], Jc, Jm)
            f = torch.where(ok, fc, f)
            lam = torch.where(ok, lam / 3.0, lam * 4.0).clamp(1e-12, 1e16)
            active = active & ~((ok & small) | (lam >= 1e16))
    return theta, f, ~active



def _polish(st: Structure, theta0: torch.Tensor, nu_hat, L, tau, max_iter: int) -> tuple[torch.Tensor, float]:
    """L-BFGS (strong Wolfe) from theta0 `(P,)` for one series; returns (theta, objective)."""
    theta = theta0.clone().requires_grad_(True)

    def closure():
        theta.grad = None
        f = objective(st, theta, nu_hat, L, tau)
        f.backward()
        return f

    with torch.no_grad():
        f0 = float(objective(st, theta, nu_hat, L, tau))
    # stationary to ~1e-8 relative: a start that Levenberg-Marquardt already converged returns at once;
    # a second run restarts the curvature memory, which L-BFGS may have filled with pairs from far away
    for _ in range(2):
        torch.optim.LBFGS([theta], lr=1.0, max_iter=max_iter, max_eval=2 * max_iter,
                          tolerance_grad=1e-8 * max(f0, 1e-3), tolerance_change=1e-15, history_size=30,
                          line_search_fn="strong_wolfe").step(closure)
    with torch.no_grad():
        f = float(objective(st, theta, nu_hat, L, tau))
    return theta.detach(), f


def _reinflate(st: Structure, th, f, conv, nu_hat, L, tau, max_iter: int, tol: float = 1e-3):
    """Second round for optima where a term collapsed (invisible in the standardised fit): raise its
    amplitude to the start floor and polish again; keep whichever optimum is lower."""
    K = len(st.kinds)
    amp, phi = st.split(th)
    Xs = st.basis(phi, tau) @ L  # (N, K, J) standardised term WVs
    collapsed = (amp.unsqueeze(-1) * Xs).abs().amax(-1) < tol
    rows = collapsed.any(-1).nonzero().reshape(-1)
    if rows.numel() == 0:
        return th, f, conv
    th2 = th[rows].clone()
    th2[:, :K] = torch.where(collapsed[rows], _floored(amp[rows], Xs[rows]).log(), th2[:, :K])
    # a useful term shows within a few steps; a useless one only crawls back to zero, so keep this round short
    th2, f2, c2 = _levenberg_marquardt(st, th2, nu_hat[rows], L[rows], tau, min(max_iter, 25))
    better = f2 < f[rows]
    th, f, conv = th.clone(), f.clone(), conv.clone()
    th[rows[better]], f[rows[better]], conv[rows[better]] = th2[better], f2[better], c2[better]
    return th, f, conv


# -------------------------------------------------------------------------------------------------- result

@dataclass(frozen=True)
class GMWMResult:
    """Result of `gmwm` for a batch of series (flattened in C order; `...` is the batch shape of the WV).

    Attributes:
        models: fitted `Sum` per series (float parameters, AR1 terms in increasing phi).
        objective: `(...)` objective value at the optimum.
        implied: `(..., J)` model wavelet variance at the WV's scales.
        wv: the empirical `WaveletVariance` fitted.
        polished_objective: `(..., n_polish)` objective of every polished start (sorted): several values
            close to the best with different parameters flag weak identifiability.
        theta: per series, the `(P,)` optimal unconstrained parameters (log amplitudes, logit phi) of its
            structure in `structures` (AR1 in the structure's order).
        structures: `Structure` per series.
        weight_factors: `(..., J, J)` L with Omega = L L^T.
    """

    models: list
    objective: torch.Tensor
    implied: torch.Tensor
    wv: WaveletVariance
    polished_objective: torch.Tensor
    theta: list
    structures: list
    weight_factors: torch.Tensor

    @property
    def model(self):
        """The fitted model: a `Sum` for one series, a `SensorModel` for three (x, y, z axes)."""
        return one_model(self.models, "gmwm")

    def components(self, i: int = 0) -> torch.Tensor:
        """Per-term WVs `(n_terms, J)` of series `i`'s fitted model, in the order of `models[i]`."""
        tau = self.wv.tau.to(torch.float64)
        return torch.stack([p.haar_wv(tau) for p in self.models[i]])

    @property
    def n_distinct_optima(self) -> torch.Tensor:
        """`(...)` number of polished optima within 1% (relative objective) of the best."""
        best = self.polished_objective[..., :1]
        return ((self.polished_objective - best) <= 0.01 * best.abs() + 1e-12).sum(-1)


def one_model(models: list, where: str):
    """A fit's models as one: the `Sum` of a single series, the `SensorModel` of three (x, y, z axes)."""
    if len(models) == 1:
        return models[0]
    if len(models) == 3:
        return SensorModel(list(models))
    raise TorchinsError(f"{where} result: {len(models)} series fitted; use .models (one Sum per series)")


def _as_wv(x_or_wv, freq, robust, max_scale) -> tuple[WaveletVariance, object]:
    if isinstance(x_or_wv, WaveletVariance):
        return (x_or_wv if max_scale is None else x_or_wv.truncate(max_scale)), None
    if freq is None:
        raise bad_input(_WHERE, "freq", None, "the sampling frequency in Hz when fitting raw series")
    return wavelet_variance(x_or_wv, freq, robust=robust, max_scale=max_scale), x_or_wv


def _drift_signs(x, B: int, needed: bool) -> list[float]:
    """Sign of the least-squares slope of each series (the WV only sees omega^2); + without the series."""
    if x is None or not needed:
        return [1.0] * B
    flat = torch.as_tensor(np.asarray(x, dtype=np.float64)).reshape(B, -1)
    t = torch.arange(flat.shape[-1], dtype=torch.float64)
    t = t - t.mean()
    slope = (flat * t).sum(-1)
    return [1.0 if float(s) >= 0 else -1.0 for s in slope]


def gmwm(x_or_wv: Any, model: Any, freq: float | None = None, weights: Any = "ci", n_starts: int = 200, n_polish: int = 6, seed: int = 0,
         optimizer: str = "lbfgs", max_iter: int = 100, robust: bool = False, max_scale: int | None = None,
         start: Any = None) -> GMWMResult:
    """Fit `model` to the Haar wavelet variance of each series by GMWM (see the module docstring).

    Args:
        x_or_wv: series `(..., T)` (then `freq` is required, and `robust`, `max_scale` pass to
            `wavelet_variance`) or a `WaveletVariance` of batch shape `...`.
        model: model string ("WN + 2*AR1"), `Sum` or process, applied to every series; or one per series
            (a list, or a `SensorModel` for three series). Parameter values set in it are used as one more start.
        weights: "ci", "diag" or an array (see module doc).
        n_starts: random AR1 shapes scored per series; n_polish: how many of the best are polished.
        seed: seeds the random starts (results are reproducible).
        optimizer: "lbfgs": the polished starts are first brought close to their optimum by batched
            Levenberg-Marquardt, then the best is finished by L-BFGS with strong-Wolfe line search when
            Levenberg-Marquardt stopped on `max_iter` (a flat valley) rather than converged;
            "lm": Levenberg-Marquardt only. `max_iter` bounds the iterations of each.
        start: optional fully set model(s) used as extra starting values (e.g. the true model in a study).
    Returns:
        `GMWMResult`.

    Raises:
        TorchinsError: an unknown process or weight kind, raw series without `freq`, a model with more parameters
            than the wavelet variance has scales.

    Example:
        >>> import torch
        >>> from torchins.processes import WN, RW
        >>> x = (WN(1e-2) + RW(1e-6)).sample(1, 2**14, seed=1)[0]
        >>> fit = gmwm(x, "WN + RW", freq=100.0, n_starts=20)
        >>> bool(abs(fit.models[0].terms[0].sigma2 / 1e-2 - 1) < 0.1)
        True
    """
    if optimizer not in ("lbfgs", "lm"):
        raise bad_input(_WHERE, "optimizer", optimizer, "'lbfgs' or 'lm'")
    for name, v, lo in (("n_starts", n_starts, 1), ("n_polish", n_polish, 1), ("max_iter", max_iter, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise bad_input(_WHERE, name, v, f"an integer >= {lo}")
    wv, x = _as_wv(x_or_wv, freq, robust, max_scale)
    with intra_op():  # tensors of a few thousand elements: thread hand-offs cost more than they save
        return _fit(wv, x, model, weights, n_starts, n_polish, seed, optimizer, max_iter, start)


def _fit(wv, x, model, weights, n_starts, n_polish, seed, optimizer, max_iter, start) -> GMWMResult:
    J = len(wv)
    nu = wv.variance.reshape(-1, J)
    B = nu.shape[0]
    if not (torch.isfinite(nu).all() and (nu > 0).all()):
        raise bad_input(_WHERE, "wavelet variance", "non-positive or non-finite values", "positive finite values")
    models = _parse_models(model, B)
    starts = _parse_models(start, B) if start is not None else [None] * B
    L = weight_factor(wv, weights)
    tau = wv.tau.to(torch.float64)
    gen = torch.Generator().manual_seed(int(seed))
    signs = _drift_signs(x, B, any(c.wv_signed for m in models for c in Structure.of(m).classes))

    # series with the same structure share the batched start scoring
    groups: dict[Structure, list[int]] = {}
    for i, m in enumerate(models):
        groups.setdefault(Structure.of(m), []).append(i)
    fitted, thetas, structs = [None] * B, [None] * B, [None] * B
    obj = torch.empty(B, dtype=torch.float64)
    polished = torch.full((B, n_polish), float("inf"), dtype=torch.float64)
    for st, idx in groups.items():
        if st.n_params > J:
            raise bad_input(_WHERE, "model", st.label(), f"at most {J} parameters for {J} scales "
                            f"(has {st.n_params}); use a longer series or a smaller model")
        sel = torch.tensor(idx)
        th0 = _starts(st, nu[sel], L[sel], tau, n_starts, gen)  # (b, S, P)
        with torch.no_grad():
            score = objective(st, th0, nu[sel].unsqueeze(1), L[sel].unsqueeze(1), tau)
        k = min(n_polish, th0.shape[1])
        cands = torch.stack([th0[r, _diverse(st, th0[r], score[r], k)] for r in range(len(idx))])  # (b, k, P)
        extra = cands[:, :1].clone()  # given starting values, else a copy of the best start
        for r, i in enumerate(idx):
            for given in (starts[i], models[i]):
                th = st.theta_of(as_sum(given)) if given is not None and Structure.of(given) == st else None
                if th is not None:
                    extra[r, 0] = th
        cands = torch.cat([cands, extra], 1)
        b, c, P = cands.shape
        nu_r, L_r = nu[sel].repeat_interleave(c, 0), L[sel].repeat_interleave(c, 0)
        th, f, conv = _levenberg_marquardt(st, cands.reshape(b * c, P), nu_r, L_r, tau, max_iter)
        th, f, conv = _reinflate(st, th, f, conv, nu_r, L_r, tau, max_iter)
        th, f, conv = th.reshape(b, c, P), f.reshape(b, c), conv.reshape(b, c)
        f_sorted, order = f.sort(-1)
        for r, i in enumerate(idx):
            best, fbest = th[r, int(order[r, 0])], float(f_sorted[r, 0])
            if optimizer == "lbfgs" and not bool(conv[r, int(order[r, 0])]):
                t2, f2 = _polish(st, best, nu[i], L[i], tau, max_iter)
                if f2 <= fbest:
                    best, fbest = t2, f2
            thetas[i], obj[i], structs[i] = best, fbest, st
            polished[i, :k] = f_sorted[r, :k]
            polished[i, 0] = fbest
            fitted[i] = st.to_sum(best, signs[i])
    implied = torch.stack([m.haar_wv(tau) for m in fitted])
    shape = wv.batch_shape
    return GMWMResult(models=fitted, objective=obj.reshape(shape), implied=implied.reshape(shape + (J,)), wv=wv,
                      polished_objective=polished.reshape(shape + (n_polish,)), theta=thetas, structures=structs,
                      weight_factors=L.reshape(shape + (J, J)))


def objective_at(result: GMWMResult, models: Any) -> torch.Tensor:
    """GMWM objective `(...)` of given fully set model(s) on the result's WV and weights (e.g. true models)."""
    B = len(result.models)
    ms = _parse_models(models, B)
    J = len(result.wv)
    nu = result.wv.variance.reshape(B, J)
    L = result.weight_factors.reshape(B, J, J)
    tau = result.wv.tau.to(torch.float64)
    out = []
    for i, m in enumerate(ms):
        r = ((nu[i] - m.haar_wv(tau)).unsqueeze(-2) @ L[i]).squeeze(-2)
        out.append((r * r).sum())
    return torch.stack(out).reshape(result.wv.batch_shape)


# ----------------------------------------------------------------------------------------------- bootstrap

def _natural(st: Structure, model: Sum) -> tuple[list[str], torch.Tensor]:
    """Names and values of a fitted model's parameters, in term order ("AR1[1].phi", ...)."""
    names, vals, count = [], [], {}
    for t in model:
        count[t.name] = count.get(t.name, 0) + 1
        for k in t.param_names:
            names.append(f"{t.name}[{count[t.name]}].{k}")
            vals.append(float(getattr(t, k)))
    return names, torch.tensor(vals, dtype=torch.float64)


def _is_logit(name: str) -> bool:
    """Whether parameter `name` ("AR1[1].phi") is fitted on the logit scale (its process's transform)."""
    kind, param = name.split("[", 1)[0], name.rsplit(".", 1)[1]
    return PROCESS_TYPES[kind].transforms[param] == "logit"


def _transform(names: list[str], v: torch.Tensor) -> torch.Tensor:
    """Natural parameters -> the unconstrained scale of the fit (logit for values in (0, 1) such as phi, else
    log of the absolute value: log amplitudes, |omega| in log)."""
    out = v.clone()
    for i, n in enumerate(names):
        out[..., i] = torch.logit(v[..., i]) if _is_logit(n) else torch.log(v[..., i].abs().clamp_min(1e-300))
    return out


def _untransform(names: list[str], u: torch.Tensor, sign: torch.Tensor) -> torch.Tensor:
    out = u.clone()
    for i, n in enumerate(names):
        out[..., i] = torch.sigmoid(u[..., i]) if _is_logit(n) else torch.exp(u[..., i]) * sign[i]
    return out


@dataclass(frozen=True)
class BootstrapResult:
    """Parametric bootstrap of a GMWM fit, per series: `names[i]`, `estimate[i] (P,)`, `samples[i] (n_boot, P)`
    (natural parameters of the refitted models, AR1 terms in increasing phi)."""

    names: list
    estimate: list
    samples: list

    def intervals(self, i: int = 0, z: float = 1.96) -> dict:
        """``{name: (low, high)}`` for series i: estimate -/+ z bootstrap standard deviations on the fit's
        unconstrained scale (log variances, logit phi), mapped back; positivity and phi in (0, 1) hold."""
        names, est, smp = self.names[i], self.estimate[i], self.samples[i]
        sign = torch.where(est < 0, -1.0, 1.0)
        u0, us = _transform(names, est), _transform(names, smp)
        sd = us.std(0)
        lo = _untransform(names, u0 - z * sd, sign)
        hi = _untransform(names, u0 + z * sd, sign)
        return {n: (min(float(a), float(b)), max(float(a), float(b))) for n, a, b in zip(names, lo, hi)}


def gmwm_bootstrap(result: GMWMResult, n_boot: int = 50, seed: int = 0, simulate: Any = None, n_starts: int = 50,
                   weights: Any = "ci") -> BootstrapResult:
    """Parametric bootstrap: simulate `n_boot` series of the WV's length from each fitted model, refit.

    `simulate(model, n, T, seed) -> (n, T)` draws the series (default: `model.sample`, the package's noise
    generator). The refits use the same structure, scales, estimator and weights, started also from the fit.
    """
    if simulate is None:
        def simulate(model, n, T, seed):
            return model.sample(n, T, seed=seed, tag="gmwm-bootstrap")
    wv = result.wv
    names, est, samples = [], [], []
    for i, (st, m) in enumerate(zip(result.structures, result.models)):
        x = torch.as_tensor(simulate(m, n_boot, wv.n, seed + 7919 * i), dtype=torch.float64)
        bw = wavelet_variance(x, wv.freq, robust=wv.robust, eff=wv.eff, alpha=wv.alpha, max_scale=int(wv.tau[-1]))
        refit = gmwm(bw, m, weights=weights, n_starts=n_starts, seed=seed + i)
        nm, e = _natural(st, m)
        names.append(nm)
        est.append(e)
        samples.append(torch.stack([_natural(st, r)[1] for r in refit.models]))
    return BootstrapResult(names=names, estimate=est, samples=samples)
