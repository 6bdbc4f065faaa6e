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
(see `ErrorStateEKF.propagate`). Updates: Joseph form, symmetrised, gain from Cholesky solves; the estimated
error is fed back into the nominal state (R_hat <- R_hat Exp(dtheta_hat)) and reset to zero (the reset
Jacobian is taken as I).
"""
from __future__ import annotations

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
# rows of the error state measured by each GNSS/baro component, and the sign of h(x) in that state
_MEAS_ROWS = {"pn": (0, 1.0), "pe": (1, 1.0), "pd": (2, 1.0), "vn": (3, 1.0), "ve": (4, 1.0), "vd": (5, 1.0),
              "alt": (2, -1.0)}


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


def _mul3(A: tuple, Y: tuple, acc: torch.Tensor | None = None) -> torch.Tensor:
    """acc + A Y for batch-last 3x3 matrices A and (3, m) blocks Y, given as columns `A = _cols(A)` (3 x (3, 1, B))
    and rows `Y = Y.unbind(0)` (3 x (m, B)); acc (3, m, B) or None. Three fused multiply-adds, each vectorised
    along the batch."""
    out = A[0] * Y[0] if acc is None else torch.addcmul(acc, A[0], Y[0])
    out = torch.addcmul(out, A[1], Y[1])
    return torch.addcmul(out, A[2], Y[2])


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
        self.Qnn = torch.diag(torch.cat([zeros3, self.wa if self.isotropic_accel else zeros3, self.qg]))[:, :, None]
        Fnn = torch.eye(NAV, dtype=dtype, device=device)
        Fnn[0:3, 3:6] = dt * torch.eye(3, dtype=dtype, device=device)
        self.Fnn_const = Fnn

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

    def _rows(self, X: torch.Tensor, E: torch.Tensor | None, M, R, dRt) -> torch.Tensor:
        """Navigation rows of F applied to a batch-last block: Fnn X + Fns X_s (9, m, B) from X = its nav rows
        (9, m, B) and E = (-dt C) X_s (6, m, B) (None without sensor states); M = -dt R [f]x, R, dRt: the
        columns (`_cols`) of those batch-last 3x3 matrices."""
        Xp, Xv = X[0:3], X[3:6]
        Xt = X[6:9].unbind(0)
        rows_v = _mul3(M, Xt, Xv)
        if E is not None:
            rows_v = _mul3(R, E[3:].unbind(0), rows_v)
        rows_t = _mul3(dRt, Xt, None if E is None else E[:3])
        return torch.cat([torch.add(Xp, Xv, alpha=self.dt), rows_v, rows_t], 0)

    def _sens(self, X: torch.Tensor) -> torch.Tensor:
        """(-dt C) X^T (6, m, B) for a batch-last X (m, S, B): one batched GEMM."""
        return torch.matmul(self.Cdt, X).permute(1, 0, 2)

    def _sensor_step(self, x: torch.Tensor) -> torch.Tensor:
        """Sensor-error estimates (B, S) one sample later: x' = phi x (+ drift)."""
        x = x * self.phi
        return x + self.ss.drift if self.ss.has_drift else x

    def _mechanize(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> tuple:
        """Corrected specific force f (B, 3) m/s^2 and the nominal p, v, R one IMU sample later."""
        from .imu import mechanize_step

        w, f = self.corrected(st, gyro, accel)
        return (f, *mechanize_step(st.p, st.v, st.R, w, f, self.dt, self.g))

    def propagate_nominal(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> FilterState:
        """The nominal state of `propagate` (p, v, R, x) one IMU sample later; the covariance fields are kept."""
        _, p1, v1, R1 = self._mechanize(st, gyro, accel)
        return st._replace(p=p1, v=v1, R=R1, x=self._sensor_step(st.x))

    def propagate(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> FilterState:
        """One IMU sample: measured gyro (B, 3) rad/s and accel (B, 3) m/s^2 take epoch k to k + 1."""
        f, p1, v1, R1 = self._mechanize(st, gyro, accel)
        Rl, R1l = _batch_last(st.R), _batch_last(R1)  # (3, 3, B)
        dRt = _cols(_mul3(_cols(R1l.permute(1, 0, 2)), Rl.unbind(0)))  # R1^T R = Exp(w dt)^T, the increment applied
        # -dt R [f]x, row by row: r_i^T [f]x = (r_i x f)^T
        M = _cols(torch.linalg.cross(Rl, _batch_last(f)[None].expand_as(Rl), dim=1).mul_(-self.dt))
        Rc = _cols(Rl)
        Q = self.Qnn
        if not self.isotropic_accel:
            Qvv = _mul3(Rc, (self.wa[:, None, None] * Rl.permute(1, 0, 2)).unbind(0))
            Q = Q + torch.nn.functional.pad(Qvv, (0, 0, 3, 3, 3, 3))
        if not self.S:
            G = self._rows(st.Pn, None, M, Rc, dRt)
            return st._replace(p=p1, v=v1, R=R1, Pn=self._rows(G.permute(1, 0, 2), None, M, Rc, dRt) + Q)
        # F = [[Fnn, Fns], [0, Phi]]. With G = nav rows of F P = [G1 | G2]:
        #   G1 = Fnn Pnn + Fns Psn,  G2 = Fnn Pns + Fns Pss,
        #   Pnn' = G1 Fnn^T + G2 Fns^T + Qnn = (Fnn G1^T + Fns G2^T)^T,  Pns' = G2 Phi + Qns,
        #   Pss' = Phi Pss Phi + diag(q).
        # Fns is sparse (each sensor state drives one axis): its products go through E = -dt C X (a GEMM)
        # and the rotation of the accelerometer part. Pnn' is taken untransposed (it is symmetric; rounding
        # asymmetry is removed at updates and outputs).
        d = st.decay
        S = self.S
        E_sn = self._sens(st.Pn[:, NAV:])  # (-dt C) Psn
        # (-dt C) Pss with Pss = D Pss_ref D + diag(qacc)
        E_ss = torch.matmul(self.Cdt * d, st.Pss_ref.reshape(S, -1)).reshape(6, S, -1)
        E_ss = torch.addcmul((self.Cdt * st.qacc)[:, :, None], E_ss, d[:, None])
        G = self._rows(st.Pn, torch.cat([E_sn, E_ss], 1), M, Rc, dRt)  # (9, n, B)
        G2 = G[:, NAV:]
        Pn1 = torch.cat([self._rows(G[:, :NAV].permute(1, 0, 2), self._sens(G2), M, Rc, dRt) + Q,
                         G2 * self.phi[:, None]], 1)
        if self.Qns_g is not None:
            B = Rl.shape[-1]
            Qns = torch.cat([torch.zeros_like(self.Qns_g).expand(3, S, B),
                             _mul3(Rc, self.Qns_a.expand(3, S, B).unbind(0)), self.Qns_g.expand(3, S, B)], 0)
            Pn1 = Pn1 + torch.nn.functional.pad(Qns, (0, 0, NAV, 0))
        return FilterState(p1, v1, R1, self._sensor_step(st.x), Pn1, st.Pss_ref, d * self.phi,
                           st.qacc * self.phi2 + self.ss.q)

    # ---------------------------------------------------------------------------------------------------
    def measurement_matrix(self, rows: Sequence[str]) -> torch.Tensor:
        """H (m, n) of measured components `rows` (see `torchins.aiding.GNSS.rows`)."""
        H = torch.zeros(len(rows), self.n, dtype=self.phi.dtype, device=self.phi.device)
        for i, r in enumerate(rows):
            j, s = _MEAS_ROWS[r]
            H[i, j] = s
        return H

    def predict_measurement(self, st: FilterState, rows: Sequence[str]) -> torch.Tensor:
        """h(nominal state) (B, m) for measured components `rows`."""
        cols = []
        for r in rows:
            j, s = _MEAS_ROWS[r]
            src = st.p if j < 3 else st.v
            cols.append(s * src[:, j % 3])
        return torch.stack(cols, -1)

    def update(self, st: FilterState, y: torch.Tensor, H: torch.Tensor, Rm: torch.Tensor, rows) -> FilterState:
        """Measurement update with y (B, m) of GNSS components `rows`, H (m, n), noise covariance Rm (m, m);
        feedback and reset."""
        return self.update_with_gain(st, y, H, Rm, rows)[0]

    def update_with_gain(self, st: FilterState, y, H, Rm, rows) -> tuple[FilterState, torch.Tensor]:
        """`update`, and the gain K (B, n, m) it applied."""
        st, K, _ = self.innovation_update(st, y - self.predict_measurement(st, rows), H, Rm)
        return st, K

    def innovation_update(self, st: FilterState, innov: torch.Tensor, H: torch.Tensor, Rm: torch.Tensor) -> tuple:
        """Measurement update from the innovation innov (B, m) (measured minus predicted at the nominal state),
        H (m, n) or (B, m, n) and noise covariance Rm (m, m): the updated state (covariance symmetrised), the
        gain K (B, n, m) and the innovation covariance H P H^T + Rm (B, m, m)."""
        K, P, Sm = self._gain(st, H, Rm)
        st = self.feedback(st, K, innov)
        return make_state(st.p, st.v, st.R, st.x, P, symmetrise=True), K, Sm

    def correct(self, st: FilterState, K: torch.Tensor, y: torch.Tensor, rows) -> FilterState:
        """The nominal state corrected by gain K (B or 1, n, m) and measurement y (B, m) of GNSS components
        `rows` (see `feedback`)."""
        return self.feedback(st, K, y - self.predict_measurement(st, rows))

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
