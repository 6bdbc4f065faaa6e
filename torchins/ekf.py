"""Batched error-state EKF: B replicates of a loosely coupled INS/GNSS filter stepped together.

State. The nominal (estimated) state of replicate b is position p (m, NED), velocity v (m/s, NED), attitude R
(body to NED) and the sensor-error states x (see `torchins.statespace`). The error state is

    [dp, dv, dtheta, dx]  with  p = p_hat + dp,  v = v_hat + dv,  R = R_hat Exp(dtheta),  x = x_hat + dx,

so dtheta is the body-frame rotation vector Log(R_hat^T R) used for outputs and NEES; reported position errors
are p_hat - p = -dp (the covariance is transformed accordingly, see `output_covariance`).

Propagation from epoch k to k + 1 with IMU sample k (the mechanisation of `torchins.imu.mechanize_step`, so a
noise-free IMU reproduces the trajectory exactly): corrected readings w_hat = w~ - e_hat_g, f_hat = f~ - e_hat_a
with e_hat = C x_hat, then

    dp' = dp + dt dv
    dv' = dv - dt R_hat [f_hat]x dtheta - dt R_hat de_a
    dtheta' = Exp(w_hat dt)^T dtheta - dt de_g           (first order in the error, Jacobian of Exp taken as I)
    dx' = phi dx + eta,        de = C dx + w,

so P' = F P F^T + Q with F and Q sparse: propagation works on covariance blocks and never forms F densely
(see `ErrorStateEKF.propagate`). Between two updates the samples can also be taken together
(`ErrorStateEKF.propagate_many`): for small batches, where a step costs the number of its operations rather
than its arithmetic, every operation then covers all the samples (`propagate_span`).

Updates: Joseph form, symmetrised, gain from Cholesky solves; the estimated error is fed back into the nominal
state (R_hat <- R_hat Exp(dtheta_hat)) and reset to zero (the reset Jacobian is taken as I).

One module, over 500 lines, because it is one filter: the step, span and update formulas of `ErrorStateEKF`
all read the covariance blocks and constants its constructor lays out; split, one set of formulas would be
spread over files that must change together.
"""
from __future__ import annotations

__all__ = ["ErrorStateEKF", "FilterState", "InitialError", "NAV", "SPAN_BATCH_ELEMENTS", "SPAN_ELEMENTS",
           "covariance_sqrt", "initial_covariance", "make_state", "output_covariance"]

import copy
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
import torch

from . import so3
from .errors import bad_input, from_fields
from .statespace import StateSpace

NAV = 9  # dp, dv, dtheta
SPAN_BATCH_ELEMENTS = 1 << 14
"""`ErrorStateEKF.propagate_many` batches samples over time (`propagate_span`) while B n^2 is at most this (the
composition's work grows like B n^3 per sample, a step's operations cost about the same at any small B): up to
28 replicates of 24 states, 72 of 15."""
SPAN_ELEMENTS = 1 << 21
"""Elements of one dense (T, B, n, n) tensor of `propagate_span` in `propagate_many` (16 MiB in float64)."""

@dataclass(frozen=True)
class InitialError:
    """Initial estimation uncertainty (1-sigma) of the navigation state, each a scalar or 3 values (per axis).

    position (m, NED), velocity (m/s, NED), attitude (rad, body-frame rotation vector Log(R_hat^T R)).
    Replicates start from the truth perturbed by a draw from this law, and the filter starts with this
    covariance, so the initial error is consistent with it.
    """

    position: float | Sequence[float] = 1.0
    velocity: float | Sequence[float] = 0.1
    attitude: float | Sequence[float] = 0.01

    def covariance(self) -> np.ndarray:
        """(9, 9) diagonal covariance of [dp, dv, dtheta] (m^2, m^2/s^2, rad^2)."""
        d = []
        for k in ("position", "velocity", "attitude"):
            v = np.asarray(getattr(self, k), dtype=np.float64)
            v = np.broadcast_to(v, (3,)) if v.shape in ((), (1,), (3,)) else None
            if v is None or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise bad_input("InitialError", k, getattr(self, k), "a standard deviation >= 0, or 3 of them")
            d.append(v**2)
        return np.diag(np.concatenate(d))


def initial_covariance(p0) -> np.ndarray:
    """(9, 9) covariance of [dp, dv, dtheta] from an `InitialError`, a dict of its fields, or a 9x9 matrix."""
    if p0 is None:
        p0 = InitialError()
    if isinstance(p0, dict):
        p0 = from_fields(InitialError, p0)
    if isinstance(p0, InitialError):
        return p0.covariance()
    P = np.asarray(p0.detach().cpu() if isinstance(p0, torch.Tensor) else p0, dtype=np.float64)
    if P.shape != (9, 9) or not np.all(np.isfinite(P)):
        raise bad_input("monte_carlo", "p0", p0, "an InitialError, or a finite (9, 9) covariance of [dp, dv, dtheta]")
    if np.abs(P - P.T).max() > 1e-12 * max(np.abs(P).max(), 1e-300):
        raise bad_input("monte_carlo", "p0", "non-symmetric matrix", "a symmetric positive semi-definite (9, 9) matrix")
    lam = np.linalg.eigvalsh(P)
    if lam.min() < -1e-12 * max(lam.max(), 0.0):
        raise bad_input("monte_carlo", "p0", f"matrix with eigenvalue {lam.min():.3g}",
                        "a positive semi-definite (9, 9) covariance")
    return P


def covariance_sqrt(P: np.ndarray) -> np.ndarray:
    """A square root `L` with `L L^T = P` for a PSD matrix (eigen-decomposition, so singular P is fine)."""
    lam, V = np.linalg.eigh(P)
    return V * np.sqrt(np.clip(lam, 0.0, None))


def _mul3(A: tuple, Y: tuple, acc: torch.Tensor | None = None, out: torch.Tensor | None = None) -> torch.Tensor:
    """acc + A Y for batch-last 3x3 matrices A and (3, m) blocks Y, given as columns `A = _cols(A)` (3 x (3, 1, B))
    and rows `Y = Y.unbind(0)` (3 x (m, B)); acc (3, m, B) or None. Three fused multiply-adds, each vectorised
    along the batch, written into `out` (3, m, B) when given (which may be acc itself)."""
    r = torch.mul(A[0], Y[0], out=out) if acc is None else torch.addcmul(acc, A[0], Y[0], out=out)
    r = torch.addcmul(r, A[1], Y[1], out=out)
    return torch.addcmul(r, A[2], Y[2], out=out)


def _cols(A: torch.Tensor) -> tuple:
    """Columns of batch-last 3x3 matrices A (3, 3, B) as 3 views (3, 1, B), for `_mul3`."""
    return A[:, :, None].unbind(1)


def _batch_last(X: torch.Tensor) -> torch.Tensor:
    """(B, ...) -> (..., B), contiguous."""
    return X.permute(*range(1, X.dim()), 0).contiguous()


def _batch_first(X: torch.Tensor) -> torch.Tensor:
    """(..., B) -> (B, ...) view."""
    return X.permute(X.dim() - 1, *range(X.dim() - 1))


class FilterState(NamedTuple):
    """Nominal state and error covariance of B replicates at one epoch.

    Nominal state, batch first: p (B, 3) m; v (B, 3) m/s; R (B, 3, 3); x (B, S) sensor-error estimates.
    Covariance of [dp, dv, dtheta | dx], in blocks stored batch last (the per-replicate matrices are tiny, so
    the batch is the contiguous, vectorised dimension): Pn (9, 9 + S, B), the navigation rows [Pnn | Pns], and
    the sensor block in the lazy form Pss = D Pss_ref D + diag(qacc), D = diag(decay), with Pss_ref (S, S, B):
    between two updates
    the sensor block evolves on its own (Pss' = Phi Pss Phi + diag(q), Phi diagonal), so only the
    replicate-independent vectors decay (S,) and qacc (S,) are stepped; Pss_ref is read, never rewritten.
    """

    p: torch.Tensor
    v: torch.Tensor
    R: torch.Tensor
    x: torch.Tensor
    Pn: torch.Tensor
    Pss_ref: torch.Tensor
    decay: torch.Tensor
    qacc: torch.Tensor

    def nav_covariance(self) -> torch.Tensor:
        """Covariance of [dp, dv, dtheta] (B, 9, 9)."""
        return _batch_first(self.Pn[:, :NAV])

    def sensor_variances(self) -> torch.Tensor:
        """diag(Pss) (B, S)."""
        S = self.decay.shape[0]
        if S == 0:
            return self.x
        diag = self.Pss_ref.reshape(S * S, -1)[:: S + 1]  # (S, B)
        return (diag * (self.decay * self.decay)[:, None] + self.qacc[:, None]).T

    def finite(self) -> torch.Tensor:
        """(B,) bool: whether every state and covariance entry of each replicate is finite."""
        ok = torch.isfinite(self.p).all(1) & torch.isfinite(self.v).all(1) & torch.isfinite(self.R).flatten(1).all(1)
        ok = ok & torch.isfinite(self.x).all(1) & torch.isfinite(self.Pn).flatten(0, 1).all(0)
        return ok & torch.isfinite(self.Pss_ref).flatten(0, 1).all(0)

    def covariance(self) -> torch.Tensor:
        """Full covariance (B, 9 + S, 9 + S)."""
        d = self.decay
        Pss = self.Pss_ref * (d[:, None] * d[None, :])[:, :, None] + torch.diag(self.qacc)[:, :, None]
        bottom = torch.cat([self.Pn[:, NAV:].permute(1, 0, 2), Pss], 1)
        return _batch_first(torch.cat([self.Pn, bottom], 0)).contiguous()


def make_state(p, v, R, x, P: torch.Tensor, symmetrise: bool = False) -> FilterState:
    """FilterState from a full covariance P (B, n, n), optionally replaced by (P + P^T) / 2."""
    S = P.shape[-1] - NAV
    one = torch.ones(S, dtype=P.dtype, device=P.device)
    Pl = _batch_last(P)
    if symmetrise:
        Pl = 0.5 * (Pl + Pl.permute(1, 0, 2))
    return FilterState(p, v, R, x, Pl[:NAV].contiguous(), Pl[NAV:, NAV:].contiguous(), one, 0 * one)


class ErrorStateEKF:
    """The filter for one sensor model, IMU period `dt` (s) and gravity `g` (m/s^2, down).

    Holds only constants (built once from the `StateSpace`); `propagate` and `update` are pure functions of a
    `FilterState`, batched over replicates, differentiable in the model parameters.
    """

    def __init__(self, ss: StateSpace, dt: float, g: float):
        self.ss, self.dt, self.g = ss, float(dt), float(g)
        self.S = ss.n
        self.n = NAV + self.S
        dtype, device = ss.phi.dtype, ss.phi.device
        dt = self.dt
        self.C = ss.selection()  # (6, S)
        self.CT = self.C.T.contiguous()
        self.Cdt = -dt * self.C  # (6, S): Fns X = [0; R_hat E_a; E_g] with E = (-dt C) X
        self.unit_c = bool((ss.c == 1).all()) and not ss.c.requires_grad
        self.phi = ss.phi
        self.phi2 = ss.phi * ss.phi
        Xc = self.C.abs() * ss.cross  # (6, S): Cov(eta_j, w_c), non-zero for QN only
        self.Qns_g = (-dt * Xc[:3])[:, :, None] if ss.has_cross else None  # (3, S, 1) into the dtheta rows
        self.Qns_a = (-dt * Xc[3:])[:, :, None] if ss.has_cross else None  # (3, S, 1) into dv rows, rotated
        self.qg = dt * dt * ss.white[:3]  # (3,) dtheta diagonal of Q
        self.wa = dt * dt * ss.white[3:]  # (3,) dv block of Q is R diag(wa) R^T
        # with equal accel white noise on the 3 axes R diag(wa) R^T = wa I needs no rotation (unless wa is
        # being differentiated: its per-axis gradients do depend on R)
        self.isotropic_accel = bool((ss.white[3:] == ss.white[3]).all()) and not self.wa.requires_grad
        zeros3 = torch.zeros(3, dtype=dtype, device=device)
        self.Qnn_diag = torch.cat([zeros3, self.wa if self.isotropic_accel else zeros3, self.qg])  # (9,)
        Fnn = torch.eye(NAV, dtype=dtype, device=device)
        Fnn[0:3, 3:6] = dt * torch.eye(3, dtype=dtype, device=device)
        self.Fnn_const = Fnn
        # dense F and Q (n, n) without their attitude-dependent blocks, for `propagate_span`
        self.F0 = torch.block_diag(Fnn, torch.diag(self.phi))
        self.F0[6:9, NAV:] = self.Cdt[:3]
        self.Q0 = torch.diag(torch.cat([self.Qnn_diag, ss.q]))
        if ss.has_cross:
            self.Q0[6:9, NAV:] = self.Qns_g[:, :, 0]
            self.Q0[NAV:, 6:9] = self.Qns_g[:, :, 0].T

    def to(self, device) -> "ErrorStateEKF":
        """The same filter with its constants on `device`, copied without reading any value (so also onto the
        meta device, where `torchins.roofline` counts a step's kernels and memory traffic)."""
        new = copy.copy(self)
        for k, v in vars(self).items():
            if isinstance(v, torch.Tensor):
                setattr(new, k, v.to(device))
        new.ss = self.ss.to(device)
        return new

    # ---------------------------------------------------------------------------------------------------
    def initial(self, p, v, R, P0nav: torch.Tensor) -> FilterState:
        """Start at nominal state (p, v, R) (B, ...) with nav covariance P0nav (9, 9) and the model's sensor law."""
        B = p.shape[0]
        ss = self.ss
        kw = dict(dtype=p.dtype, device=p.device)
        one = torch.ones(self.S, **kw)
        Pn = torch.cat([P0nav, torch.zeros(NAV, self.S, **kw)], 1)[:, :, None].expand(NAV, self.n, B)
        return FilterState(p, v, R, ss.x0.expand(B, self.S), Pn.contiguous(),
                           torch.diag(ss.p0)[:, :, None].expand(self.S, self.S, B).contiguous(), one, 0 * one)

    def corrected(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor):
        """IMU readings (B, 3) minus the estimated sensor errors: (w_hat rad/s, f_hat m/s^2)."""
        if self.S == 0:
            return gyro, accel
        e = st.x @ self.CT  # (B, 6)
        return gyro - e[:, :3], accel - e[:, 3:]

    def transition_nav(self, R: torch.Tensor, f: torch.Tensor, dRt: torch.Tensor) -> torch.Tensor:
        """Fnn (B, 9, 9), the navigation block of F, at attitude R, corrected specific force f, dRt = Exp(w dt)^T
        (dense and batch first, for checks; propagation never forms it)."""
        Fnn = self.Fnn_const.repeat(R.shape[0], 1, 1)
        Fnn[:, 3:6, 6:9] = -self.dt * (R @ so3.hat(f))
        Fnn[:, 6:9, 6:9] = dRt
        return Fnn

    def transition_sensor(self, R: torch.Tensor) -> torch.Tensor:
        """Fns (B, 9, S), the navigation rows of F acting on the sensor states (dense, batch first, for checks)."""
        E = self.Cdt.expand(R.shape[0], 6, self.S)
        return torch.cat([torch.zeros_like(E[:, :3]), R @ E[:, 3:], E[:, :3]], 1)

    def _rows(self, X: torch.Tensor, E: torch.Tensor | None, M, R, dRt, out: torch.Tensor | None = None):
        """Navigation rows of F applied to a batch-last block: Fnn X + Fns X_s (9, m, B) from X = its nav rows
        (9, m, B) and E = (-dt C) X_s (6, m, B) (None without sensor states); M = -dt R [f]x, R, dRt: the
        columns (`_cols`) of those batch-last 3x3 matrices. Written into `out` (9, m, B) when given (not
        aliasing X or E), else into a new tensor."""
        Xp, Xv = X[0:3], X[3:6]
        Xt = X[6:9].unbind(0)
        o = (None,) * 3 if out is None else (out[0:3], out[3:6], out[6:9])
        rows_p = torch.add(Xp, Xv, alpha=self.dt, out=o[0])
        rows_v = _mul3(M, Xt, Xv, out=o[1])
        if E is not None:
            rows_v = _mul3(R, E[3:].unbind(0), rows_v, out=o[1])
        rows_t = _mul3(dRt, Xt, None if E is None else E[:3], out=o[2])
        return torch.cat([rows_p, rows_v, rows_t], 0) if out is None else out

    def _sens(self, X: torch.Tensor) -> torch.Tensor:
        """(-dt C) X^T (6, m, B) for a batch-last X (m, S, B): the sums of the states of each channel (where every
        coefficient c_j is 1), else one batched GEMM."""
        if self.unit_c:
            E = X.new_zeros(X.shape[0], 6, X.shape[-1]).index_add_(1, self.ss.channel, X, alpha=-self.dt)
            return E.permute(1, 0, 2)
        return torch.matmul(self.Cdt, X).permute(1, 0, 2)

    def _sensor_step(self, x: torch.Tensor) -> torch.Tensor:
        """Sensor-error estimates (B, S) one sample later: x' = phi x (+ drift)."""
        x = x * self.phi
        return x + self.ss.drift if self.ss.has_drift else x

    def _mechanize(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> tuple:
        """Corrected specific force f (B, 3) m/s^2, the attitude increment Exp(w dt) (B, 3, 3) and the nominal
        p, v, R one IMU sample later (the operations of `torchins.imu.mechanize_step`)."""
        w, f = self.corrected(st, gyro, accel)
        E = so3.exp(w * self.dt)
        a = (st.R @ f[:, :, None])[:, :, 0]
        a = torch.cat((a[:, :2], a[:, 2:] + self.g), 1)
        return f, E, st.p + st.v * self.dt, st.v + a * self.dt, st.R @ E

    def propagate_nominal(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> FilterState:
        """The nominal state of `propagate` (p, v, R, x) one IMU sample later; the covariance fields are kept."""
        _, _, p1, v1, R1 = self._mechanize(st, gyro, accel)
        return st._replace(p=p1, v=v1, R=R1, x=self._sensor_step(st.x))

    def propagate(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> FilterState:
        """One IMU sample: measured gyro (B, 3) rad/s and accel (B, 3) m/s^2 take epoch k to k + 1."""
        f, E, p1, v1, R1 = self._mechanize(st, gyro, accel)
        Rl, El = _batch_last(st.R), _batch_last(E)  # (3, 3, B)
        dRt = El[:, :, None].unbind(0)  # columns of Exp(w dt)^T: the rows of Exp(w dt)
        # -dt R [f]x, row by row: r_i^T [f]x = (r_i x f)^T
        M = _cols(torch.linalg.cross(Rl, _batch_last(f)[None].expand_as(Rl), dim=1).mul_(-self.dt))
        Rc = _cols(Rl)
        B, S = Rl.shape[-1], self.S
        # without gradients every block is written in place into the new covariance (no concatenation)
        fill = not (torch.is_grad_enabled() and any(t.requires_grad for t in (*st, gyro, accel, self.phi, self.Cdt,
                                                                               self.wa, self.qg, self.ss.q)))
        if not S:
            G = self._rows(st.Pn, None, M, Rc, dRt)
            Pn1 = self._rows(G.permute(1, 0, 2), None, M, Rc, dRt, out=torch.empty_like(G) if fill else None)
            return st._replace(p=p1, v=v1, R=R1, Pn=self._add_noise(Pn1, Rl, B))
        d = st.decay
        Pn1 = self._cov_rows(st.Pn, st.Pss_ref, d, st.qacc, M, Rc, dRt, torch.empty_like(st.Pn) if fill else None)
        Pn1 = self._add_noise(Pn1, Rl, B)
        return FilterState(p1, v1, R1, self._sensor_step(st.x), Pn1, st.Pss_ref, d * self.phi,
                           st.qacc * self.phi2 + self.ss.q)

    def _cov_rows(self, Pn, Pss_ref, d, qacc, M, Rc, dRt, out=None) -> torch.Tensor:
        """Nav rows of F P F^T (9, n, B), into `out` when given, from the nav rows Pn (9, n, B) of P and its
        sensor block D Pss_ref D + diag(qacc), with the columns of the Jacobian blocks (see `_rows`).

        F = [[Fnn, Fns], [0, Phi]]. With G = nav rows of F P = [G1 | G2]:
          G1 = Fnn Pnn + Fns Psn,  G2 = Fnn Pns + Fns Pss,
          Pnn' = G1 Fnn^T + G2 Fns^T = (Fnn G1^T + Fns G2^T)^T,  Pns' = G2 Phi.
        Fns is sparse (each sensor state drives one axis): its products go through E = -dt C X (`_sens`)
        and the rotation of the accelerometer part. Pnn' is taken untransposed (it is symmetric; rounding
        asymmetry is removed at updates and outputs)."""
        E_sn = self._sens(Pn[:, NAV:])  # (-dt C) Psn
        # (-dt C) Pss = ((-dt C) D Pss_ref) D + (-dt C) diag(qacc)
        S = self.S
        E_ss = torch.matmul(self.Cdt * d, Pss_ref.reshape(S, -1)).reshape(6, S, -1)
        E_ss = torch.addcmul((self.Cdt * qacc)[:, :, None], E_ss, d[:, None])
        if out is None:
            G = self._rows(Pn, torch.cat([E_sn, E_ss], 1), M, Rc, dRt)  # (9, n, B)
            G2 = G[:, NAV:]
            return torch.cat([self._rows(G[:, :NAV].permute(1, 0, 2), self._sens(G2), M, Rc, dRt),
                              G2 * self.phi[:, None]], 1)
        # G2 is written where Pns' goes and scaled by Phi there once Pnn' is done
        G1 = self._rows(Pn[:, :NAV], E_sn, M, Rc, dRt, out=torch.empty_like(out[:, :NAV]))
        G2 = self._rows(Pn[:, NAV:], E_ss, M, Rc, dRt, out=out[:, NAV:])
        self._rows(G1.permute(1, 0, 2), self._sens(G2), M, Rc, dRt, out=out[:, :NAV])
        G2.mul_(self.phi[:, None])
        return out

    def _add_noise(self, Pn: torch.Tensor, Rl: torch.Tensor, B: int) -> torch.Tensor:
        """The process noise of the navigation rows added in place to the new Pn (9, n, B) (a fresh tensor):
        dt^2 R diag(white_a) R^T on dv, dt^2 white_g on dtheta, and the cross-covariances of QN states."""
        Pn.diagonal(0, 0, 1).add_(self.Qnn_diag)  # (B, 9) view of the diagonal
        if not self.isotropic_accel:
            Pn[3:6, 3:6] += _mul3(_cols(Rl), (self.wa[:, None, None] * Rl.permute(1, 0, 2)).unbind(0))
        if self.Qns_g is not None:
            Pn[3:6, NAV:] += _mul3(_cols(Rl), self.Qns_a.expand(3, self.S, B).unbind(0))
            Pn[6:9, NAV:] += self.Qns_g
        return Pn

    def propagate_many(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> FilterState:
        """T IMU samples, gyro (T, B, 3) rad/s and accel (T, B, 3) m/s^2, take epoch k to k + T: the filter of
        T calls of `propagate`, by `propagate_span` in pieces of bounded memory for small batches (where the
        cost of a step is the number of its operations), else sample by sample."""
        T, B = gyro.shape[:2]
        if B * self.n * self.n > SPAN_BATCH_ELEMENTS:
            for k in range(T):
                st = self.propagate(st, gyro[k], accel[k])
            return st
        step = max(1, SPAN_ELEMENTS // (B * self.n * self.n))
        for k in range(0, T, step):
            st = self.propagate_span(st, gyro[k : k + step], accel[k : k + step])
        return st

    def propagate_nominal_many(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> FilterState:
        """The nominal state of `propagate_many` (p, v, R, x) after T IMU samples, gyro and accel (T, B, 3),
        batched over time in pieces of bounded memory (see `propagate_span`); the covariance fields are kept."""
        step = max(1, SPAN_ELEMENTS // (9 * gyro.shape[1]))
        for k in range(0, gyro.shape[0], step):
            _, x, _, _, R, v, p = self._nominal_span(st, gyro[k : k + step], accel[k : k + step])
            st = st._replace(p=p[-1], v=v[-1], R=R[-1], x=x[-1])
        return st

    def _nominal_span(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> tuple:
        """The nominal states of T samples (gyro, accel (T, B, 3)) at once: phi^k (T + 1, S) for k = 0 .. T; at
        epochs 0 .. T the sensor estimates (T + 1, B, S), attitudes (T + 1, B, 3, 3), velocities and positions
        (T + 1, B, 3); of the samples the corrected specific force (T, B, 3) and Exp(w dt) (T, B, 3, 3).

        Between two updates the nominal state depends only on the IMU samples: the sensor estimates decay in
        closed form (x_k = phi^k x_0 + drift terms), the attitudes are prefix products of the increments
        (a scan: log2 T batched products), velocities and positions are cumulative sums."""
        T, S, dt = gyro.shape[0], self.S, self.dt
        one = torch.ones(1, S, dtype=st.x.dtype, device=st.x.device)
        pw = torch.cat([one, torch.cumprod(self.phi.expand(T, S), 0)])  # (T + 1, S): phi^0 .. phi^T
        xs = st.x[None] * pw[:, None]  # (T + 1, B, S): sensor estimates at epochs 0 .. T
        if self.ss.has_drift:
            xs = xs + (torch.cat([0 * one, torch.cumsum(pw[:-1], 0)]) * self.ss.drift)[:, None]
        if S:
            e = xs[:T] @ self.CT  # (T, B, 6)
            gyro, accel = gyro - e[..., :3], accel - e[..., 3:]
        E = so3.exp(gyro * dt)  # (T, B, 3, 3)
        X, d = E, 1
        while d < T:  # inclusive prefix products X_k = E_0 .. E_k (Hillis-Steele scan)
            X = torch.cat([X[:d], X[:-d] @ X[d:]])
            d *= 2
        R = torch.cat([st.R[None], st.R @ X])  # (T + 1, B, 3, 3)
        a = (R[:-1] @ accel[..., None])[..., 0]
        a = torch.cat((a[..., :2], a[..., 2:] + self.g), -1)
        v = torch.cumsum(torch.cat([st.v[None], a * dt]), 0)  # (T + 1, B, 3)
        p = torch.cumsum(torch.cat([st.p[None], v[:-1] * dt]), 0)
        return pw, xs, accel, E, R, v, p

    def propagate_span(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> FilterState:
        """`propagate_many` in one piece, every operation batched over the T samples; the working memory is a few
        dense (T, B, n, n) tensors.

        The nominal states come from `_nominal_span`. The covariance follows from the composed transition:
        pairs (F, Q) of consecutive samples combine as (F_b F_a, F_b Q_a F_b^T + Q_b) in a tree of log2 T
        levels, and P_T = F P_0 F^T + Q.
        """
        T = gyro.shape[0]
        if T == 0:
            return st
        dt, S, n = self.dt, self.S, self.n
        pw, xs, f, E, R, v, p = self._nominal_span(st, gyro, accel)
        Rk = R[:-1]
        # dense transitions and process noise of the T samples, composed
        F = self.F0.expand(*E.shape[:2], n, n).clone()  # (T, B, n, n)
        F[..., 3:6, 6:9] = -dt * (Rk @ so3.hat(f))
        F[..., 6:9, 6:9] = E.mT
        if S:
            F[..., 3:6, NAV:] = Rk @ self.Cdt[3:]
        if self.isotropic_accel and self.Qns_a is None:
            Q = self.Q0.expand(T, 1, n, n)
        else:
            Q = self.Q0.expand(*E.shape[:2], n, n).clone()
            if not self.isotropic_accel:
                Q[..., 3:6, 3:6] = (Rk * self.wa) @ Rk.mT
            if self.Qns_a is not None:
                Q[..., 3:6, NAV:] = Rk @ self.Qns_a[:, :, 0]
                Q[..., NAV:, 3:6] = Q[..., 3:6, NAV:].mT
        while F.shape[0] > 1:
            h = F.shape[0] // 2
            Fb = F[1 : 2 * h : 2]
            F1, Q1 = Fb @ F[0 : 2 * h : 2], Fb @ Q[0 : 2 * h : 2] @ Fb.mT + Q[1 : 2 * h : 2]
            if F.shape[0] > 2 * h:  # the last sample waits for the next level
                F1, Q1 = torch.cat([F1, F[-1:]]), torch.cat([Q1, Q[-1:].expand(1, *Q1.shape[1:])])
            F, Q = F1, Q1
        F, Q = F[0], Q[0]
        Pn = F[:, :NAV] @ st.covariance() @ F.mT + Q[:, :NAV]  # (B, 9, n)
        pw2 = pw * pw
        return FilterState(p[-1], v[-1], R[-1], xs[-1], _batch_last(Pn), st.Pss_ref, st.decay * pw[-1],
                           st.qacc * pw2[-1] + self.ss.q * pw2[:-1].sum(0))

    # ---------------------------------------------------------------------------------------------------
    def measurement_matrix(self, measurement) -> torch.Tensor:
        """H (m, n) of a `torchins.aiding.Measurement` whose Jacobian is constant (`constant_jacobian`), zero on
        the sensor-error states."""
        z = torch.zeros(1, 3, dtype=self.phi.dtype, device=self.phi.device)
        H9 = measurement.predict(z, z, torch.eye(3, dtype=z.dtype, device=z.device)[None])[1][0]
        return torch.nn.functional.pad(H9, (0, self.S))

    def update(self, st: FilterState, measurement, y: torch.Tensor, Rm: torch.Tensor,
               H: torch.Tensor | None = None) -> tuple:
        """Measurement update by `measurement` (a `torchins.aiding.Measurement`) measured y (B, m), noise
        covariance Rm (m, m): the innovation from its prediction at the nominal state, its Jacobian H (m, n) when
        given (a constant one, see `measurement_matrix`) else its batched one; returns `innovation_update`'s
        (state, gain K (B, n, m), innovation covariance (B, m, m), innovation (B, m))."""
        h, H = self.predict(st, measurement, H)
        innov = measurement.innovation(y, h)
        return (*self.innovation_update(st, innov, H, Rm), innov)

    def predict(self, st: FilterState, measurement, H: torch.Tensor | None = None) -> tuple:
        """`measurement`'s prediction h (B, m) at the nominal states of `st` and its Jacobian: `H` (m, n) when
        given (constant), else its batched one (B, m, n) at each replicate's state, zero on the sensor states."""
        if H is not None:
            return measurement.h(st.p, st.v, st.R), H
        h, H9 = measurement.predict(st.p, st.v, st.R)
        return h, torch.nn.functional.pad(H9, (0, self.S))

    def innovation_update(self, st: FilterState, innov: torch.Tensor, H: torch.Tensor, Rm: torch.Tensor) -> tuple:
        """Measurement update from the innovation innov (B, m) (measured minus predicted at the nominal state),
        H (m, n) or (B, m, n) and noise covariance Rm (m, m): the updated state (covariance symmetrised), the
        gain K (B, n, m) and the innovation covariance H P H^T + Rm (B, m, m)."""
        K, P, Sm = self._gain(st, H, Rm)
        st = self.feedback(st, K, innov)
        return make_state(st.p, st.v, st.R, st.x, P, symmetrise=True), K, Sm

    def feedback(self, st: FilterState, K: torch.Tensor, innov: torch.Tensor) -> FilterState:
        """The nominal state corrected by gain K (B or 1, n, m) and innovation innov (B, m): the error estimate
        dx = K innov fed back (R <- R Exp(dtheta)); the covariance fields are kept."""
        dx = (K @ innov[:, :, None])[:, :, 0]
        R = st.R @ so3.exp(dx[:, 6:9])
        return st._replace(p=st.p + dx[:, 0:3], v=st.v + dx[:, 3:6], R=R, x=st.x + dx[:, NAV:])

    def gain(self, st: FilterState, H: torch.Tensor, Rm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Kalman gain K (B, n, m) and updated covariance (B, n, n), before symmetrisation, for H (m, n) or
        (B, m, n) and noise covariance Rm (m, m)."""
        return self._gain(st, H, Rm)[:2]

    def _gain(self, st: FilterState, H: torch.Tensor, Rm: torch.Tensor) -> tuple:
        """`gain` and the innovation covariance Sm (B, m, m)."""
        P = st.covariance()
        Ht = H.mT  # (n, m) or (B, n, m)
        PH = P @ Ht  # (B, n, m), one GEMM over the batch; H P = PH^T since P is symmetric
        Sm = PH.mT @ Ht + Rm
        L, info = torch.linalg.cholesky_ex(Sm)
        # a failed factorisation poisons that replicate only; it is reported once per chunk
        L = torch.where((info > 0)[:, None, None], torch.full_like(L, math.nan), L)
        Kt = torch.cholesky_solve(PH.mT, L)  # (B, m, n) = S^-1 H P = K^T
        K = Kt.mT.contiguous()
        # Joseph form (I - K H) P (I - K H)^T + K Rm K^T, with the products by H taken through PH:
        # A P = P - K H P;  (A P) H^T - K Rm = PH - K S;  result = A P - (PH - K S) K^T
        return K, P - K @ PH.mT - (PH - K @ Sm) @ Kt, Sm


def output_covariance(P: torch.Tensor) -> torch.Tensor:
    """(B, 6, 6) covariance of the reported errors [p_hat - p, Log(R_hat^T R)] = [-dp, dtheta] from P (B, >=9, >=9)."""
    idx = torch.tensor([0, 1, 2, 6, 7, 8], device=P.device)
    Pe = P[:, idx][:, :, idx]
    Pe = 0.5 * (Pe + Pe.mT)
    sign = torch.tensor([-1.0, -1, -1, 1, 1, 1], dtype=P.dtype, device=P.device)
    return Pe * sign[:, None] * sign[None, :]
