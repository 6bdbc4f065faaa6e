"""Maximum-likelihood calibration of a sum of processes on static series (exact Kalman-filter likelihood).

Each series is modelled as in `torchins.calibration.likelihood`: WN, QN, RW and AR1 terms (with a WN or QN
term), at most one DR, plus a constant mean (estimated unless `mean=False`); mean and drift are profiled out
by generalised least squares. Parameters are optimised unconstrained: theta = [log amplitudes (WN sigma2,
QN q2, RW gamma2, AR1 sigma2, in the structure's order without DR), logit phi per AR1], per sample, for the
series scaled to unit variance (the estimates are mapped back to its unit).

Search (as `gmwm`, whose local minima the likelihood shares: sums of AR1 are weakly identifiable):
  1. starts: the GMWM fit of the same structure, and `n_polish - 1` distinct random AR1 shapes with
     non-negative least-squares amplitudes on the wavelet variance (`gmwm`'s start generator);
  2. all starts of all series are polished at once by damped Newton on the Whittle likelihood of the
     differenced series (binned periodogram: milliseconds per evaluation, autograd Hessian);
  3. the `n_exact` best distinct Whittle optima per series are refined on the exact likelihood by batched
     quasi-Newton (exact autograd gradients, BFGS updates of the Whittle Hessian), and the best is finished
     with the exact Hessian; its AR1 terms are sorted by increasing phi.

Standard errors come from the observed information: the exact Hessian of the negative log-likelihood at the
optimum with respect to theta (mean and drift profiled out, which gives the same block of the inverse as the
full information) is inverted over the parameters not at a numerical bound (`cov_theta`) and mapped to the
natural per-sample parameters by the delta method (`stderr`); the drift omega and the mean take their GLS standard errors at the optimum.
"""
from __future__ import annotations

__all__ = ["MLEResult", "fit_mle"]

import math
from dataclasses import dataclass

import torch

from .._renamed import renamed_keywords
from ..errors import bad_input
from ..processes import AR1, DR, Sum
from ..threads import intra_op
from .gmwm import (
    GMWMResult,
    Structure,
    _diverse,
    _natural,
    _parse_models,
    _starts,
    gmwm,
    objective,
    one_model,
)
from .likelihood import (
    NOISE,
    as_series,
    check_structure,
    matrices,
    periodogram,
    profile_nll,
    whittle_nll,
)

_WHERE = "fit_mle"
_LOGIT_MAX = 30.0  # phi <= 1 - 1e-13: keeps AR1(phi) valid and the stationary variance finite
# amplitudes >= e^-35 ~ 6e-16 of the series variance: a term below is absent (it cannot move the likelihood),
# and without a floor the search would follow it towards zero for ever
_LOG_AMP_MIN = -35.0
_FIELD = {"WN": "sigma2", "QN": "q2", "RW": "gamma2", "AR1": "sigma2"}


# ----------------------------------------------------------------------------------------- parameterisation

def _split(st: Structure, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """theta `(B, P)` -> amplitudes `(B, K)`, phi `(B, n_ar)` (both held inside their numerical bounds)."""
    K = len(st.kinds)
    return torch.exp(theta[:, :K].clamp(min=_LOG_AMP_MIN)), torch.sigmoid(theta[:, K:].clamp(max=_LOGIT_MAX))


def _bounds(st: Structure) -> tuple[torch.Tensor, torch.Tensor]:
    """Box (lo, hi) `(P,)` of theta: amplitudes at least e^_LOG_AMP_MIN, logit phi at most _LOGIT_MAX."""
    K, P = len(st.kinds), st.n_params
    lo = torch.full((P,), -math.inf, dtype=torch.float64)
    hi = torch.full((P,), math.inf, dtype=torch.float64)
    lo[:K], hi[K:] = _LOG_AMP_MIN, _LOGIT_MAX
    return lo, hi


def _models(st: Structure, theta: torch.Tensor) -> list[Sum]:
    """A `Sum` with tensor parameters per row of theta `(B, P)` (the autograd graph is kept)."""
    amp, phi = _split(st, theta)
    out = []
    for b in range(theta.shape[0]):
        terms, a = [], 0
        for k, kind in enumerate(st.kinds):
            if kind == "AR1":
                terms.append(AR1(phi=phi[b, a], sigma2=amp[b, k]))
                a += 1
            else:
                terms.append(NOISE[kind](amp[b, k]))
        out.append(Sum(terms))
    return out


@dataclass(frozen=True)
class _Problem:
    """Series `y (B, T)` (scaled) fitted with structure `st`; pg: their binned periodogram; mean, drift: the
    profiled mean terms; owner: the series `(b,)` of each problem in the Whittle stage (several starts each)."""

    st: Structure
    y: torch.Tensor
    pg: object
    mean: bool
    drift: bool
    owner: torch.Tensor | None = None

    def exact(self, theta: torch.Tensor, rows: torch.Tensor):
        """(NLL `(b,)`, mean coefficients `(b, r)`, their covariance) of problems `rows` at theta `(b, P)`."""
        return profile_nll(matrices(_models(self.st, theta)), self.y[rows], self.mean, self.drift)

    def exact_nll(self, theta: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        return self.exact(theta, rows)[0]

    def whittle(self, theta: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """Whittle NLL `(b,)` of problems `rows` (rows of y, or of `owner` when given) at theta `(b, P)`."""
        amp, phi = _split(self.st, theta)
        return whittle_nll(self.st.kinds, amp, phi, self.pg, rows if self.owner is None else self.owner[rows])


def _derivatives(fun, theta: torch.Tensor, rows: torch.Tensor, hessian: bool):
    """fun(theta, rows) `(b,)` with its gradient `(b, P)` and (if asked) Hessian `(b, P, P)` by autograd; the
    problems are independent, so derivatives of the sum are the per-problem ones."""
    th = theta.detach().clone().requires_grad_(True)
    with torch.enable_grad():
        f = fun(th, rows)
        (g,) = torch.autograd.grad(f.sum(), th, create_graph=hessian)
        H = None
        if hessian:
            P = th.shape[1]
            H = torch.stack([torch.autograd.grad(g[:, p].sum(), th, retain_graph=p < P - 1)[0] for p in range(P)], 1)
            H = 0.5 * (H + H.transpose(-1, -2)).detach()
    return f.detach(), g.detach(), H


def _positive_definite(H: torch.Tensor, floor: float = 1e-6) -> torch.Tensor:
    """H `(B, P, P)` with its eigenvalues replaced by their absolute values, at least floor x the largest."""
    w, V = torch.linalg.eigh(H)
    w = w.abs()
    w = torch.maximum(w, floor * w.amax(-1, keepdim=True).clamp_min(1e-300))
    return V @ torch.diag_embed(w) @ V.transpose(-1, -2)


def _minimise(fun, theta: torch.Tensor, max_iter: int, tol: float, bounds, H0: torch.Tensor | None = None):
    """Batched damped (quasi-)Newton on independent problems: theta `(B, P)` -> (theta, f `(B,)`, H
    `(B, P, P)`, converged `(B,)`).

    Without H0 every accepted step takes the autograd Hessian; with H0 (positive definite) the Hessian
    approximation starts there and takes BFGS updates from the gradients. `bounds` = (lo, hi) `(P,)` keep
    theta in a box: a coordinate at a bound whose gradient points out of the box is held there (projected
    Newton). Each problem has its own Levenberg damping and stops when its Newton decrement
    g' H^{-1} g / 2 over the free coordinates (the expected decrease, in nats) falls below `tol`, or when an
    accepted step gains less than `tol`; steps are capped at 3 per coordinate (a factor e^3 on an amplitude).
    """
    B, P = theta.shape
    quasi = H0 is not None
    rows = torch.arange(B)
    f, g, H = _derivatives(fun, theta, rows, hessian=not quasi)
    if quasi:
        H = H0.clone()
    theta = theta.clone()
    lam = torch.full((B,), 1e-4, dtype=theta.dtype)
    active = torch.isfinite(f)
    conv = torch.zeros(B, dtype=torch.bool)
    eye = torch.eye(P, dtype=theta.dtype)
    lo, hi = bounds
    for _ in range(max_iter):
        idx = active.nonzero().flatten()
        if idx.numel() == 0:
            break
        th, gi = theta[idx], g[idx]
        held = ((th <= lo + 1e-9) & (gi > 0)) | ((th >= hi - 1e-9) & (gi < 0))
        free = (~held).to(theta.dtype)
        gi = gi * free
        Hd = torch.diagonal(H[idx], dim1=-2, dim2=-1).abs().clamp_min(1e-12)
        Hi = H[idx] * free.unsqueeze(-1) * free.unsqueeze(-2) + torch.diag_embed(Hd * (1 - free))
        C, info = torch.linalg.cholesky_ex(Hi)
        dec = torch.full((len(idx),), math.inf, dtype=theta.dtype)
        pd = info == 0
        if pd.any():
            dec[pd] = 0.5 * (gi[pd].unsqueeze(-2) @ torch.cholesky_solve(gi[pd].unsqueeze(-1), C[pd])).reshape(-1)
        done = dec < tol
        conv[idx[done]] = True
        active[idx[done]] = False
        keep = ~done
        idx, th, gi, Hi, Hd = idx[keep], th[keep], gi[keep], Hi[keep], Hd[keep]
        if idx.numel() == 0:
            break
        while True:  # damping until the local model is convex
            C, info = torch.linalg.cholesky_ex(Hi + (lam[idx, None] * Hd).unsqueeze(-1) * eye)
            if bool((info == 0).all()):
                break
            lam[idx[info != 0]] *= 10.0
        step = torch.cholesky_solve(-gi.unsqueeze(-1), C).squeeze(-1)
        step = step * (3.0 / step.abs().amax(-1, keepdim=True).clamp_min(3.0))
        cand = torch.maximum(torch.minimum(th + step, hi), lo)
        step = cand - th
        fc, gc, Hc = _derivatives(fun, cand, idx, hessian=not quasi)
        ok = torch.isfinite(fc) & (fc <= f[idx])
        gain = f[idx] - fc
        acc = idx[ok]
        if quasi and ok.any():
            s, yv = step[ok], gc[ok] - g[acc]
            Hs = (H[acc] @ s.unsqueeze(-1)).squeeze(-1)
            sy, sHs = (s * yv).sum(-1), (s * Hs).sum(-1)
            upd = (sy > 1e-12 * sHs.abs()) & (sHs > 0)
            Hn = H[acc] - Hs.unsqueeze(-1) * Hs.unsqueeze(-2) / sHs.clamp_min(1e-300)[:, None, None] \
                + yv.unsqueeze(-1) * yv.unsqueeze(-2) / sy.clamp_min(1e-300)[:, None, None]
            H[acc] = torch.where(upd[:, None, None], Hn, H[acc])
        elif ok.any():
            H[acc] = Hc[ok]
        theta[acc], f[acc], g[acc] = cand[ok], fc[ok], gc[ok]
        # a rejected step halves its length at the next try (the damping grows with 1 / lam)
        lam[idx] = torch.where(ok, lam[idx] / 5.0, (lam[idx] * 4.0).clamp_min(1.0)).clamp(1e-10, 1e12)
        # an accepted step that no longer changes f materially (a flat valley: weakly identified terms), or
        # damping at its limit, ends the problem
        stall = (ok & (gain.abs() < tol)) | (lam[idx] >= 1e12)
        conv[idx[stall & ok]] = True
        active[idx[stall]] = False
    return theta, f, H, conv


# ------------------------------------------------------------------------------------------------- result

@dataclass(frozen=True)
class MLEResult:
    """Result of `fit_mle` for a batch of series (flattened in C order; `...` is the batch shape).

    Attributes:
        models: fitted `Sum` per series (float per-sample parameters, AR1 terms in increasing phi, the
            structure's term order otherwise).
        loglik: `(...)` maximised exact log-likelihood (mean profiled), for the series in its own unit.
        names: per series, the natural parameter names in term order ("WN[1].sigma2", "AR1[1].phi", ...,
            "DR[1].omega"), as in `gmwm_bootstrap`.
        estimate: per series, `(P,)` natural parameter values in the order of `names`.
        stderr: per series, ``{name: standard error}`` of the natural parameters from the observed information
            (delta method from theta; DR omega from the GLS covariance).
        cov_theta: per series, `(p, p)` inverse Hessian of the NLL with respect to theta = [log amplitudes,
            logit phi] of the noise terms, AR1 in increasing phi (names in `theta_names`); NaN for parameters
            at a numerical bound (an amplitude below e^-35 of the series variance, phi at 1 - 1e-13: the term
            is absent or a random walk) and where the information is singular.
        theta_names: per series, the entries of theta ("log WN[1].sigma2", ..., "logit AR1[1].phi").
        mean: `(...)` estimated constant mean (0 with `mean=False`); mean_stderr: `(...)` its GLS standard error.
        converged: `(...)` bool: the exact refinement of the best optimum met its tolerance (Newton decrement,
            or the gain of a step, below `tol`).
        polished_loglik: `(..., n_exact)` exact log-likelihood of every optimum refined on it (best first;
            -inf where fewer distinct Whittle optima were found): close values with different parameters
            flag weak identifiability.
        gmwm: the `GMWMResult` that gave the first start.
    """

    models: list
    loglik: torch.Tensor
    names: list
    estimate: list
    stderr: list
    cov_theta: list
    theta_names: list
    mean: torch.Tensor
    mean_stderr: torch.Tensor
    converged: torch.Tensor
    polished_loglik: torch.Tensor
    gmwm: object

    @property
    def model(self):
        """The fitted model: a `Sum` for one series, a `SensorModel` for three (x, y, z axes)."""
        return one_model(self.models, "fit_mle")


def _sorted_ar(st: Structure, theta: torch.Tensor) -> torch.Tensor:
    """Index permutation `(P,)` putting the AR1 slots of theta in increasing phi (amplitude with logit)."""
    K = len(st.kinds)
    perm = torch.arange(theta.shape[-1])
    order = torch.argsort(theta[K:]).tolist()
    for new, old in enumerate(order):
        perm[st.ar[new]] = st.ar[old]
        perm[K + new] = K + old
    return perm


def _labels(st: Structure) -> tuple[list[str], list[str]]:
    """Term labels ("WN[1]", "AR1[2]") in structure order and theta names."""
    counts: dict = {}
    labels = []
    for k in st.kinds:
        counts[k] = counts.get(k, 0) + 1
        labels.append(f"{k}[{counts[k]}]")
    names = [f"log {a}.{_FIELD[k]}" for a, k in zip(labels, st.kinds)] + \
        [f"logit {labels[i]}.phi" for i in st.ar]
    return labels, names


def _natural_stderr(st: Structure, theta: torch.Tensor, cov: torch.Tensor) -> dict:
    """Delta-method standard errors of the natural parameters from theta `(P,)` (AR1 sorted) and cov."""
    labels, _ = _labels(st)
    K = len(st.kinds)
    sd = torch.sqrt(torch.diagonal(cov).clamp_min(0.0))
    amp, phi = torch.exp(theta[:K]), torch.sigmoid(theta[K:])
    out = {f"{a}.{_FIELD[k]}": float(amp[i] * sd[i]) for i, (a, k) in enumerate(zip(labels, st.kinds))}
    for j, i in enumerate(st.ar):
        out[f"{labels[i]}.phi"] = float(phi[j] * (1 - phi[j]) * sd[K + j])
    return out


def _start_rows(full: Structure, noise: Structure, gres, r: int, n_starts: int, n_polish: int, gen,
                scale2: float) -> torch.Tensor:
    """Starts `(k, P)` for series r in scaled units: the GMWM optimum, then distinct random GMWM starts."""
    keep = [i for i, kind in enumerate(full.kinds) if kind != "DR"] + \
        [len(full.kinds) + j for j in range(len(full.ar))]
    shift = torch.zeros(len(keep), dtype=torch.float64)
    shift[: len(noise.kinds)] = math.log(scale2)
    rows = [gres.theta[r][keep]]
    if n_polish > 1 and full.ar:
        J = len(gres.wv)
        nu = gres.wv.variance.reshape(-1, J)[r : r + 1]
        L = gres.weight_factors.reshape(-1, J, J)[r : r + 1]
        tau = gres.wv.tau.to(torch.float64)
        th0 = _starts(full, nu, L, tau, n_starts, gen)[0]
        with torch.no_grad():
            score = objective(full, th0, nu, L, tau)
        rows += [th0[i][keep] for i in _diverse(full, th0, score, n_polish - 1).tolist()]
    lo, hi = _bounds(noise)
    return torch.maximum(torch.minimum(torch.stack(rows) - shift, hi), lo)  # collapsed GMWM terms at the floor


def _distinct(theta: torch.Tensor, f: torch.Tensor, k: int, sep: float = 0.05) -> list[int]:
    """Indices of up to k rows of theta `(S, P)` in increasing f, each more than `sep` from the kept ones."""
    kept = []
    for i in torch.argsort(f).tolist():
        if not math.isfinite(float(f[i])):
            continue
        if all(float((theta[i] - theta[j]).abs().max()) > sep for j in kept):
            kept.append(i)
            if len(kept) == k:
                break
    return kept


@renamed_keywords(series="x")
def fit_mle(x: torch.Tensor, model: Sum | str, freq: float | None = None, mean: bool = True, n_starts: int = 100,
            n_polish: int = 8, n_exact: int = 2, seed: int = 0, max_iter: int = 50, tol: float = 1e-6,
            gmwm_result: GMWMResult | None = None) -> MLEResult:
    """Maximum-likelihood fit of `model` to each static series (see the module docstring).

    Args:
        x: `(..., T)` static samples, one series per channel (e.g. rad/s); T >= 8 (`series=` is its former
            name, deprecated).
        model: model string ("WN + 2*AR1"), `Sum` or process for every series, or one per series (a list, or a
            `SensorModel` for three). Terms among WN, QN, RW, AR1 and at most one DR, with a WN or QN term.
        freq: sampling rate (Hz), for the wavelet variance of the GMWM start.
        mean: estimate a constant mean (the static value); False fixes it at 0.
        n_starts: random AR1 shapes scored on the wavelet variance; n_polish: starts polished on the Whittle
            likelihood (the GMWM optimum and n_polish - 1 distinct random ones); n_exact: distinct Whittle
            optima refined on the exact likelihood; seed seeds the random starts (results are reproducible).
        max_iter: iterations of each optimisation stage; tol: Newton decrement (nats) at convergence.
        gmwm_result: a `GMWMResult` of the same series and structures to start from (else computed).
    Returns:
        `MLEResult`.

    Raises:
        TorchinsError: a series shorter than 8 samples, terms outside WN, QN, RW, AR1 and one DR, bad counts.

    Example:
        >>> import torch
        >>> from torchins.processes import AR1, WN
        >>> x = (WN(1e-2) + AR1(phi=0.99, sigma2=1e-5)).sample(1, 2**13, seed=2)[0]
        >>> fit = fit_mle(x, "WN + AR1", freq=100.0, n_starts=10, n_polish=2, n_exact=1)
        >>> bool(abs(fit.models[0].terms[0].sigma2 / 1e-2 - 1) < 0.1)
        True
    """
    for name, v in (("n_starts", n_starts), ("n_polish", n_polish), ("n_exact", n_exact), ("max_iter", max_iter)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise bad_input(_WHERE, name, v, "an integer >= 1")
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise bad_input(_WHERE, "tol", tol, "a positive number of nats")
    x = as_series(x, _WHERE)
    T = x.shape[-1]
    flat = x.reshape(-1, T)
    models = _parse_models(model, flat.shape[0])
    for m in models:
        check_structure(m, _WHERE)
    with intra_op():
        if gmwm_result is None:
            gmwm_result = gmwm(flat, models, freq=freq, n_starts=n_starts, seed=seed)
        elif len(gmwm_result.models) != flat.shape[0]:
            raise bad_input(_WHERE, "gmwm_result", f"{len(gmwm_result.models)} series",
                            f"a fit of the {flat.shape[0]} series given")
        out = _fit(flat, models, bool(mean), n_starts, n_polish, n_exact, seed, max_iter, float(tol), gmwm_result)
    shape = x.shape[:-1]

    def stack(key, **kw):
        return torch.tensor([o[key] for o in out], **kw).reshape(shape)

    return MLEResult(models=[o["model"] for o in out], loglik=stack("ll", dtype=torch.float64),
                     names=[o["names"] for o in out], estimate=[o["est"] for o in out],
                     stderr=[o["se"] for o in out], cov_theta=[o["cov"] for o in out],
                     theta_names=[o["tnames"] for o in out], mean=stack("mu", dtype=torch.float64),
                     mean_stderr=stack("mu_se", dtype=torch.float64), converged=stack("conv"),
                     polished_loglik=torch.stack([o["polished"] for o in out]).reshape(shape + (n_exact,)),
                     gmwm=gmwm_result)


def _fit(flat, models, mean, n_starts, n_polish, n_exact, seed, max_iter, tol, gres) -> list[dict]:
    Bs, T = flat.shape
    gen = torch.Generator().manual_seed(int(seed) + 1)
    # each series scaled to unit variance: the likelihood's numbers stay near 1 whatever the unit
    scale = (flat - flat.mean(-1, keepdim=True)).std(-1).clamp_min(1e-300)
    y = flat / scale[:, None]
    groups: dict = {}
    for i, m in enumerate(models):
        groups.setdefault(Structure.of(m), []).append(i)
    out = [None] * Bs
    for full, idx in groups.items():
        st = Structure(tuple(k for k in full.kinds if k != "DR"))
        drift = "DR" in full.kinds
        starts = [_start_rows(full, st, gres, r, n_starts, n_polish, gen, float(scale[r]) ** 2) for r in idx]
        owner = torch.cat([torch.full((len(s),), j) for j, s in enumerate(starts)])
        prob = _Problem(st, y[idx], periodogram(y[idx]), mean, drift, owner)
        # stage 2: Whittle polish of every start, all series at once
        box = _bounds(st)
        w_theta, w_f, w_H, _ = _minimise(prob.whittle, torch.cat(starts), max_iter, 1e-3, box)
        # stage 3: exact refinement of the best distinct Whittle optima
        picks = [torch.nonzero(owner == j).flatten()[_distinct(w_theta[owner == j], w_f[owner == j], n_exact)]
                 for j in range(len(idx))]
        sel = torch.cat(picks)
        ex_owner = owner[sel]
        ex = _Problem(st, prob.y[ex_owner], None, mean, drift)
        e_theta, e_f, _, e_conv = _minimise(ex.exact_nll, w_theta[sel], max_iter, tol, box,
                                            H0=_positive_definite(w_H[sel]))
        for j, r in enumerate(idx):
            mine = (ex_owner == j).nonzero().flatten()
            order = mine[torch.argsort(e_f[mine])]
            b = int(order[0])
            # the best one finished, and its standard errors taken, with the exact Hessian
            one = _Problem(st, prob.y[j : j + 1], None, mean, drift)
            # (at most two exact Hessians: each costs about P gradients)
            th, f, H, conv = _minimise(one.exact_nll, e_theta[b : b + 1], 1, tol, box)
            polished = torch.full((n_exact,), -math.inf, dtype=torch.float64)
            lls = torch.sort(torch.cat([-e_f[order[1:]], -f]), descending=True).values
            polished[: len(lls)] = lls
            done = bool(conv[0]) or bool(e_conv[b])
            out[r] = _describe(full, st, th[0], f[0], H[0], done, one, float(scale[r]), T, mean, polished)
    return out


def _describe(full: Structure, st: Structure, theta, f, H, conv: bool, one: _Problem, scale: float, T: int,
              mean: bool, polished: torch.Tensor) -> dict:
    """The fitted model, natural parameters and standard errors of one series from its scaled optimum."""
    s2 = scale * scale
    perm = _sorted_ar(st, theta)
    theta, H = theta[perm], H[perm][:, perm]
    K = len(st.kinds)
    # parameters at a numerical bound carry no information: standard errors of the others given them
    free = torch.cat([theta[:K] > _LOG_AMP_MIN + 1e-6, theta[K:] < _LOGIT_MAX - 1e-6])
    theta = torch.cat([theta[:K].clamp(min=_LOG_AMP_MIN), theta[K:].clamp(max=_LOGIT_MAX)])
    cov = torch.full_like(H, math.nan)
    inv, info = torch.linalg.inv_ex(H[free][:, free])
    if int(info) == 0:  # else singular information: a parameter the series does not identify
        cov[free.nonzero().flatten()[:, None], free.nonzero().flatten()[None, :]] = inv
    nat = theta.clone()
    nat[: len(st.kinds)] += math.log(s2)
    with torch.no_grad():
        _, beta, bcov = one.exact(theta.unsqueeze(0), torch.zeros(1, dtype=torch.long))
    beta, bcov = beta[0] * scale, bcov[0] * s2
    terms = list(st.to_sum(nat))
    se = _natural_stderr(st, nat, cov)
    if one.drift:
        # DR back at its place among the terms (coefficients: drift first, then the constant)
        at = sum(1 for k in full.kinds[: full.kinds.index("DR")] if k != "DR")
        terms.insert(at, DR(omega=float(beta[0])))
        se["DR[1].omega"] = math.sqrt(max(float(bcov[0, 0]), 0.0))
    fitted = Sum(terms)
    names, vals = _natural(st, fitted)
    shift = -T * math.log(scale)  # log-density of the series in its unit
    return {"model": fitted, "ll": float(-f) + shift, "names": names, "est": vals,
            "se": {n: se[n] for n in names}, "cov": cov, "tnames": _labels(st)[1],
            "mu": float(beta[-1]) if mean else 0.0,
            "mu_se": math.sqrt(max(float(bcov[-1, -1]), 0.0)) if mean else 0.0, "conv": conv,
            "polished": polished + shift}
