"""Exact Gaussian likelihood of a static series under a sum of processes, by a steady-state Kalman filter.

A static series y_0..y_{T-1} of one channel is the sum of its error processes (WN, QN, RW, AR1) and of a
deterministic mean: a constant (the static value: gravity, Earth rate, bias) and, with a DR term, the ramp
(t + 1) omega. The noise processes take the state-space form of `torchins.statespace` (x_{k+1} = F x_k +
eta_k, y_k = H x_k + w_k, x_0 ~ N(0, P0), Cov(eta, w) = s), which is time-invariant, so the exact
log-likelihood needs no time-varying filter:

  1. the steady-state predictor covariance P solves the filtering Riccati equation (structure-preserving
     doubling, quadratic convergence); gain K = (F P H' + s) / S, S = H P H' + R, closed loop A = F - K H;
  2. the steady-state filter started at x_hat_0 = 0 gives innovations e = y - conv(h, y), h_j = H A^j K: a
     fixed linear filter, applied by blocked Toeplitz products over blocks of 64 samples and, one level up,
     over blocks of block states (exact sums: no FFT, no truncation of the impulse response);
  3. had x_0 been N(0, P), e would be white with variance S. It is N(0, P0), so e = white + G x_0 with
     G_k = H A^k, hence Cov(e) = S I + G D G', D = P0 - P, and by the matrix determinant lemma and the
     push-through identity, with M = S I + D G'G (n x n for n states),
        log det Cov(e) = T log S + log det M - n log S,
        a' Cov(e)^{-1} b = (a'b - (G'a)' M^{-1} D (G'b)) / S.
     e = L y with L unit lower triangular, so this is the exact Gaussian log-density of y.
The mean terms enter linearly and are profiled out by generalised least squares.

Every quantity is a torch expression of the process parameters, batched over problems (channels and starts),
so gradients and Hessians come from autograd. The steady state needs a white part in the model (WN or QN);
a random constant RC is excluded (one series cannot tell it from the mean).

`whittle_nll` is the Whittle approximation on the differenced series, with the periodogram averaged over
log-spaced frequency bins: cheap enough to polish many starting values before the exact refinement.
"""
from __future__ import annotations

__all__ = ["Matrices", "NOISE", "Periodogram", "as_series", "check_structure", "gaussian_terms", "log_likelihood",
           "matrices", "noise_part", "periodogram", "profile_nll", "whittle_nll"]

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import bad_input
from ..processes import AR1, DR, QN, RW, WN, Sum, as_sum
from ..statespace import ImuModel, build_state_space
from ..threads import intra_op

NOISE = {"WN": WN, "QN": QN, "RW": RW, "AR1": AR1}
_BLOCK = 64  # block length of the Toeplitz products (flops per sample grow with it, the number of levels falls)


# ------------------------------------------------------------------------------------------- linear algebra

def _solve(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """A^{-1} B, batched; a numerically singular problem gives NaN in its own batch element (a step the
    optimiser then rejects) instead of an error for the whole batch, in the forward and backward passes."""
    with torch.no_grad():
        info = torch.linalg.solve_ex(A, B)[1]
    bad = (info != 0).reshape(info.shape + (1, 1))
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
    X = torch.linalg.solve(torch.where(bad, eye, A), B)
    return torch.where(bad, torch.full_like(X, math.nan), X)


def _powers(A: torch.Tensor, N: int) -> torch.Tensor:
    """A^t for t = 0..N: `(B, N + 1, n, n)` from A `(B, n, n)`, by doubling (log2 N batched products)."""
    B, n, _ = A.shape
    P = torch.eye(n, dtype=A.dtype, device=A.device).expand(B, 1, n, n)
    top = A  # A^(number of powers held)
    while P.shape[1] < N + 1:
        P = torch.cat([P, P @ top.unsqueeze(1)], 1)
        top = top @ top
    return P[:, : N + 1]


def _toeplitz_index(L: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Index i - 1 - k (clamped) and mask k < i of the strictly lower triangular Toeplitz (L, L)."""
    i = torch.arange(L, device=device)
    d = i[:, None] - 1 - i[None, :]
    return d.clamp_min(0), d >= 0


def _block_states(Bm: torch.Tensor, u: torch.Tensor, L: int) -> torch.Tensor:
    """States s_i = sum_{k<i} Bm^(i-1-k) u_k of s_{i+1} = Bm s_i + u_i, s_0 = 0.

    Bm `(B, n, n)`, u `(B, m, N, n)` -> s `(B, m, N, n)`. Blocks of L inputs are handled by one block-Toeplitz
    product each, the block starts by the same recursion one level up (transition Bm^L).
    """
    B, m, N, n = u.shape
    if N <= L:
        s, out = torch.zeros_like(u[:, :, 0]), []
        for i in range(N):
            out.append(s)
            s = s @ Bm.transpose(-1, -2) + u[:, :, i]
        return torch.stack(out, 2)
    nb = -(-N // L)
    ub = torch.nn.functional.pad(u, (0, 0, 0, nb * L - N)).reshape(B, m, nb, L, n)
    P = _powers(Bm, L)  # (B, L+1, n, n)
    idx, mask = _toeplitz_index(L, u.device)
    T2 = P[:, idx] * mask[None, :, :, None, None].to(u.dtype)  # (B, L, L, n, n): [i, k] = Bm^(i-1-k), k < i
    T2 = T2.permute(0, 1, 3, 2, 4).reshape(B, L * n, L * n)
    s_loc = (ub.reshape(B, m * nb, L * n) @ T2.transpose(-1, -2)).reshape(B, m, nb, L, n)
    ends = s_loc[:, :, :, L - 1] @ Bm.transpose(-1, -2).unsqueeze(1) + ub[:, :, :, L - 1]  # (B, m, nb, n)
    starts = _block_states(P[:, L], ends, L)
    s = s_loc + torch.einsum("bide,bmje->bmjid", P[:, :L], starts)
    return s.reshape(B, m, nb * L, n)[:, :, :N]


def _innovations(A: torch.Tensor, K: torch.Tensor, H: torch.Tensor, y: torch.Tensor):
    """Steady-state innovations from x_hat_0 = 0, with the products of G_k = H A^k (k < T) they need.

    A `(B, n, n)`, K, H `(B, n)`, y `(B, m, T)` -> e `(B, m, T)`, G'e `(B, m, n)`, G'G `(B, n, n)`, where
    e_k = y_k - H x_hat_k, x_hat_{k+1} = A x_hat_k + K y_k.
    """
    B, m, T = y.shape
    L = _BLOCK
    nb = -(-T // L)
    P = _powers(A, L)  # (B, L+1, n, n)
    GL = torch.einsum("bd,bide->bie", H, P[:, :L])  # (B, L, n): H A^i
    h = (GL * K.unsqueeze(1)).sum(-1)  # (B, L): h_i = H A^i K
    idx, mask = _toeplitz_index(L, y.device)
    T1 = h[:, idx] * mask.to(y.dtype)  # (B, L, L): [i, k] = h_{i-1-k}, k < i
    yb = torch.nn.functional.pad(y, (0, nb * L - T)).reshape(B, m * nb, L)
    Mloc = torch.einsum("bkde,be->bkd", P[:, L - torch.arange(1, L + 1, device=y.device)], K)  # A^(L-1-k) K
    ends = (yb @ Mloc).reshape(B, m, nb, -1)  # state after each block started from zero
    starts = _block_states(P[:, L], ends, L)  # (B, m, nb, n) state entering each block
    # within a block: the block's own samples through h, the entering state through H A^i
    pred = torch.cat([yb, starts.reshape(B, m * nb, -1)], -1) @ torch.cat([T1, GL], -1).transpose(-1, -2)
    e = (yb - pred).reshape(B, m, nb * L)[:, :, :T]
    # G_{jL+i} = H A^i (A^L)^j: sums over the samples of each block, then over blocks (the padding excluded)
    eb = torch.nn.functional.pad(e, (0, nb * L - T)).reshape(B, m * nb, L)
    w = (eb @ GL).reshape(B, m, nb, -1)  # (B, m, nb, n)
    PL = _powers(P[:, L], nb - 1)  # (B, nb, n, n): A^(L j)
    Ge = torch.einsum("bjde,bmjd->bme", PL, w)
    rem = T - (nb - 1) * L
    gram = GL.transpose(-1, -2) @ GL
    gram_last = GL[:, :rem].transpose(-1, -2) @ GL[:, :rem]
    PLf = PL[:, : nb - 1]
    GG = PLf.transpose(-1, -2).matmul(gram.unsqueeze(1)).matmul(PLf).sum(1) + \
        PL[:, -1].transpose(-1, -2) @ gram_last @ PL[:, -1]
    return e, Ge, GG


def _dare(F, Q, s, H, R, max_iter: int = 80):
    """Steady-state predictor covariance `(B, n, n)` of x_{k+1} = F x_k + eta, y = H x + w.

    F, Q `(B, n, n)`, s = Cov(eta, w) and H `(B, n)`, R = Var(w) `(B,)` > 0. The correlation is removed
    (F~ = F - s H / R, Q~ = Q - s s' / R), then the structure-preserving doubling algorithm solves
    P = F~ P (I + G P)^{-1} F~' + Q~ with G = H'H / R (Chu, Fan, Lin 2005), to machine precision.
    """
    Ft = F - s.unsqueeze(-1) * H.unsqueeze(-2) / R[:, None, None]
    Hk = Q - s.unsqueeze(-1) * s.unsqueeze(-2) / R[:, None, None]
    Hk = 0.5 * (Hk + Hk.transpose(-1, -2))
    Gk = H.unsqueeze(-1) * H.unsqueeze(-2) / R[:, None, None]
    Ak = Ft.transpose(-1, -2)
    eye = torch.eye(F.shape[-1], dtype=F.dtype, device=F.device)
    for _ in range(max_iter):
        W = eye + Gk @ Hk
        WA = _solve(W, Ak)  # W^{-1} A_k
        WG = _solve(W, Gk)
        H_new = Hk + Ak.transpose(-1, -2) @ Hk @ WA
        Gk = Gk + Ak @ WG @ Ak.transpose(-1, -2)
        Ak = Ak @ WA
        H_new = 0.5 * (H_new + H_new.transpose(-1, -2))
        done = ((H_new - Hk).abs().amax((-1, -2)) <= 1e-15 * H_new.abs().amax((-1, -2))).all()
        Hk = H_new
        if bool(done):
            break
    return Hk


# ------------------------------------------------------------------------------------------- likelihood

@dataclass(frozen=True)
class Matrices:
    """Per-problem state space of one channel: F, Q, P0 `(B, n, n)`, s, H `(B, n)`, R `(B,)`."""

    F: torch.Tensor
    Q: torch.Tensor
    P0: torch.Tensor
    s: torch.Tensor
    H: torch.Tensor
    R: torch.Tensor


def matrices(models: list[Sum], dtype=torch.float64) -> Matrices:
    """Stack the channel state spaces of `models` (noise terms only, tensor parameters keep their graph)."""
    cols = {k: [] for k in ("phi", "q", "p0", "cross", "c", "white")}
    for m in models:
        ss = build_state_space(ImuModel(m, m), dtype=dtype)  # channel 0 = gyro x holds `m`
        idx = (ss.channel == 0).nonzero().flatten()
        for k in ("phi", "q", "p0", "cross", "c"):
            cols[k].append(getattr(ss, k)[idx])
        cols["white"].append(ss.white[0])
    phi, q, p0 = (torch.stack(cols[k]) for k in ("phi", "q", "p0"))
    return Matrices(F=torch.diag_embed(phi), Q=torch.diag_embed(q), P0=torch.diag_embed(p0),
                     s=torch.stack(cols["cross"]), H=torch.stack(cols["c"]), R=torch.stack(cols["white"]))


def gaussian_terms(mats: Matrices, y: torch.Tensor):
    """Log-determinant `(B,)` of Cov(y) and the quadratic forms `(B, m, m)` a' Cov^{-1} b of the columns of
    y `(B, m, T)` (a series and, for the profiled mean, its regressors)."""
    B, _, T = y.shape
    n = mats.F.shape[-1]
    if n == 0:  # white noise only
        R = mats.R[:, None, None]
        return T * torch.log(mats.R), y @ y.transpose(-1, -2) / R
    P = _dare(mats.F, mats.Q, mats.s, mats.H, mats.R)
    S = (mats.H.unsqueeze(-2) @ P @ mats.H.unsqueeze(-1)).reshape(B) + mats.R
    K = ((mats.F @ P @ mats.H.unsqueeze(-1)).squeeze(-1) + mats.s) / S.unsqueeze(-1)
    A = mats.F - K.unsqueeze(-1) * mats.H.unsqueeze(-2)
    e, Ge, GG = _innovations(A, K, mats.H, y)
    D = mats.P0 - P
    M = S[:, None, None] * torch.eye(n, dtype=y.dtype, device=y.device) + D @ GG
    corr = Ge @ _solve(M, D @ Ge.transpose(-1, -2))
    quad = (e @ e.transpose(-1, -2) - corr) / S[:, None, None]
    quad = 0.5 * (quad + quad.transpose(-1, -2))
    logdet = (T - n) * torch.log(S) + torch.linalg.slogdet(M)[1]
    return logdet, quad


def profile_nll(mats: Matrices, y: torch.Tensor, mean: bool, drift: bool):
    """Negative log-likelihood `(B,)` of y `(B, T)` with its mean profiled out by generalised least squares:
    a constant (`mean`) and the DR ramp t + 1 (`drift`). Also returns the coefficients `(B, r)` (drift first,
    then the constant) and their GLS covariance `(B, r, r)`."""
    B, T = y.shape
    cols = [y.unsqueeze(1)]
    if drift:
        cols.append(torch.arange(1, T + 1, dtype=y.dtype, device=y.device).expand(B, 1, T))
    if mean:
        cols.append(torch.ones(B, 1, T, dtype=y.dtype, device=y.device))
    logdet, Qm = gaussian_terms(mats, torch.cat(cols, 1))
    q = Qm[:, 0, 0]
    r = Qm.shape[-1] - 1
    if r:
        Qxx, Qxy = Qm[:, 1:, 1:], Qm[:, 1:, :1]
        beta = _solve(Qxx, Qxy)  # (B, r, 1)
        q = q - (Qxy.transpose(-1, -2) @ beta).reshape(B)
        cov = _solve(Qxx, torch.eye(r, dtype=y.dtype, device=y.device).expand_as(Qxx))
        beta = beta.squeeze(-1)
    else:
        beta = cov = torch.zeros(B, 0, dtype=y.dtype)
    return 0.5 * (T * math.log(2 * math.pi) + logdet + q), beta, cov


def noise_part(model: Sum) -> tuple[Sum, DR | None]:
    """The model without its DR term (the drift is a mean term here), and that term."""
    drifts = [t for t in model if isinstance(t, DR)]
    return Sum([t for t in model if not isinstance(t, DR)]), (drifts[0] if drifts else None)


def check_structure(model: Sum, where: str) -> None:
    """Raise unless `model` has a likelihood here: WN, QN, RW, AR1 terms with a white part, at most one DR."""
    if sum(isinstance(t, DR) for t in model) > 1:
        raise bad_input(where, "model", model.to_string(), "at most one DR term")
    for t in model:
        if t.name not in NOISE and t.name != "DR":
            raise bad_input(where, "model", t.name, "terms among WN, QN, RW, AR1 and DR (a random constant RC "
                            "is indistinguishable from the mean of a single series)")
    if not any(t.name in ("WN", "QN") for t in model):
        raise bad_input(where, "model", model.to_string() or "(empty)", "a white part (a WN or QN term): the "
                        "likelihood's filter form needs measurement noise")


def as_series(x, where: str) -> torch.Tensor:
    try:
        t = torch.as_tensor(np.asarray(x, dtype=np.float64))
    except (TypeError, ValueError):
        raise bad_input(where, "series", type(x).__name__, "an array (..., T) of floats") from None
    if t.ndim < 1 or t.shape[-1] < 8:
        raise bad_input(where, "series.shape", tuple(t.shape), "(..., T) with T >= 8 samples")
    if not torch.isfinite(t).all():
        raise bad_input(where, "series", "non-finite values", "finite samples")
    return t


def log_likelihood(x: torch.Tensor, model: Sum | str, mean: float = 0.0) -> torch.Tensor:
    """Exact Gaussian log-density `(...)` of series `x (..., T)` under a fully set `model` (a `Sum`, process or
    string) with the constant `mean` added; a DR term adds (t + 1) omega. Same unit as the model (e.g. rad/s)."""
    where = "log_likelihood"
    y = as_series(x, where)
    m = as_sum(model)
    if not m.is_set:
        raise bad_input(where, "model", m.to_string(), "every parameter set")
    check_structure(m, where)
    noise, dr = noise_part(m)
    T = y.shape[-1]
    flat = y.reshape(-1, T) - float(mean)
    if dr is not None:
        flat = flat - float(dr.omega) * torch.arange(1, T + 1, dtype=torch.float64)
    with intra_op():
        mats = matrices([noise] * flat.shape[0])
        logdet, q = gaussian_terms(mats, flat.unsqueeze(1))
    out = -0.5 * (T * math.log(2 * math.pi) + logdet + q[:, 0, 0])
    return out.reshape(y.shape[:-1])


# ---------------------------------------------------------------------------------------------------- Whittle

@dataclass(frozen=True)
class Periodogram:
    """Binned periodogram of differenced series: cos of the bin frequencies `(M,)`, mean periodogram per bin
    `(B, M)` (|DFT|^2 / N of y_t - y_{t-1}, N = T - 1), bin sizes `(M,)`."""

    cos: torch.Tensor
    mean: torch.Tensor
    count: torch.Tensor


def periodogram(y: torch.Tensor, n_single: int = 512, ratio: float = 1.01) -> Periodogram:
    """Periodogram of the differenced series y `(B, T)` at the Fourier frequencies in (0, pi): the lowest
    `n_single` one by one, the others in bins whose width grows by `ratio` (the spectral densities here are
    smooth there, and the bins make every evaluation cost a few thousand frequencies)."""
    z = torch.diff(y, dim=-1)
    N = z.shape[-1]
    I = torch.fft.rfft(z).abs() ** 2 / N
    J = (N - 1) // 2  # frequencies j = 1..J in (0, pi)
    edges = list(range(1, min(n_single, J) + 1))
    width = 1.0
    while edges[-1] < J + 1:
        width *= ratio
        edges.append(min(J + 1, edges[-1] + max(1, int(width))))
    edges = torch.tensor(edges)
    j = torch.arange(1, J + 1)
    b = torch.bucketize(j, edges[1:], right=True)  # bin of each frequency
    M = len(edges) - 1
    count = torch.zeros(M, dtype=torch.float64).index_add_(0, b, torch.ones(J, dtype=torch.float64))
    w = 2.0 * math.pi * j.to(torch.float64) / N
    cos = torch.zeros(M, dtype=torch.float64).index_add_(0, b, torch.cos(w)) / count
    mean = torch.zeros(y.shape[0], M, dtype=torch.float64).index_add_(1, b, I[:, 1:J + 1]) / count
    return Periodogram(cos=cos, mean=mean, count=count)


def whittle_nll(kinds: tuple, amp: torch.Tensor, phi: torch.Tensor, pg: Periodogram, rows) -> torch.Tensor:
    """Whittle negative log-likelihood `(B,)` of the differenced series (up to a constant).

    kinds: term kinds (WN, QN, RW, AR1); amp `(B, K)` their per-sample amplitudes, phi `(B, n_ar)`; `rows`
    `(B,)` the series of `pg` each problem fits. Spectral density (times 2 pi) of y_t - y_{t-1} at cos c, with
    d = 2 - 2c: sum RW gamma2 + d (sum WN sigma2 + sum AR1 sigma2 / (1 - 2 phi c + phi^2)) + d^2 sum QN q2.
    """
    c = pg.cos
    d = 2.0 - 2.0 * c
    f = torch.zeros(amp.shape[0], c.shape[0], dtype=amp.dtype)
    a = 0
    for k, kind in enumerate(kinds):
        A = amp[:, k : k + 1]
        if kind == "RW":
            f = f + A
        elif kind == "WN":
            f = f + A * d
        elif kind == "QN":
            f = f + A * d * d
        else:
            p = phi[:, a : a + 1]
            f = f + A * d / (1.0 - 2.0 * p * c + p * p)
            a += 1
    return (pg.count * (torch.log(f) + pg.mean[rows] / f)).sum(-1)
