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

so P' = F P F^T + Q with F and Q sparse; F P F^T is applied as two structured row operations instead of dense
products. Updates: Joseph form, symmetrised, gain from Cholesky solves; the estimated error is fed back into
the nominal state (R_hat <- R_hat Exp(dtheta_hat)) and reset to zero (the reset Jacobian is taken as I).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
import torch

from . import so3
from .errors import TorchinsError, bad_input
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
            v = np.broadcast_to(np.asarray(getattr(self, k), dtype=np.float64), (3,)) if np.ndim(getattr(self, k)) <= 1 else None
            if v is None or v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise bad_input("InitialError", k, getattr(self, k), "a standard deviation >= 0, or 3 of them")
            d.append(v**2)
        return np.diag(np.concatenate(d))


def initial_covariance(p0) -> np.ndarray:
    """(9, 9) covariance of [dp, dv, dtheta] from an `InitialError`, a dict of its fields, or a 9x9 matrix."""
    if p0 is None:
        p0 = InitialError()
    if isinstance(p0, dict):
        try:
            p0 = InitialError(**p0)
        except TypeError as e:
            raise TorchinsError(f"InitialError: {e}") from None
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


class FilterState(NamedTuple):
    """Nominal state and error covariance of B replicates at one epoch.

    p (B, 3) m; v (B, 3) m/s; R (B, 3, 3); x (B, S) sensor-error estimates. The covariance of
    [dp, dv, dtheta | dx] is kept in blocks: Pnn (B, 9, 9), Pns (B, 9, S), Pss (B, S, S), so that propagation
    touches each block once and never writes the redundant lower-left block.
    """

    p: torch.Tensor
    v: torch.Tensor
    R: torch.Tensor
    x: torch.Tensor
    Pnn: torch.Tensor
    Pns: torch.Tensor
    Pss: torch.Tensor

    def covariance(self) -> torch.Tensor:
        """Full covariance (B, 9 + S, 9 + S)."""
        top = torch.cat([self.Pnn, self.Pns], 2)
        bottom = torch.cat([self.Pns.mT, self.Pss], 2)
        return torch.cat([top, bottom], 1)


def split_covariance(P: torch.Tensor):
    """(Pnn, Pns, Pss) blocks of a full covariance (B, n, n)."""
    return P[:, :NAV, :NAV], P[:, :NAV, NAV:], P[:, NAV:, NAV:]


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
        self.phi_row = ss.phi[None, None, :]  # scales the columns of Pns
        self.phi2 = ss.phi[:, None] * ss.phi[None, :]  # (S, S)
        Xc = self.C.abs() * ss.cross  # (6, S): Cov(eta_j, w_c), non-zero for QN only
        self.Qns_g = -dt * Xc[:3] if ss.has_cross else None  # (3, S) into the dtheta rows
        self.Qns_a = -dt * Xc[3:] if ss.has_cross else None  # (3, S) into dv rows, rotated by R_hat
        self.qg = dt * dt * ss.white[:3]  # (3,) dtheta diagonal of Q
        self.wa = dt * dt * ss.white[3:]  # (3,) dv block of Q is R diag(wa) R^T
        self.q = ss.q
        self.Qss = torch.diag(ss.q)
        self.Qnn_const = torch.diag(torch.cat([torch.zeros(6, dtype=dtype, device=device), self.qg]))
        eye3 = torch.eye(3, dtype=dtype, device=device)
        Fnn = torch.eye(NAV, dtype=dtype, device=device)
        Fnn[0:3, 3:6] = dt * eye3
        self.Fnn_const = Fnn
        self.Ca_dt = -dt * self.C[3:]  # (3, S): dv rows of Fns before rotation by R_hat
        self.Fns_const = torch.cat([torch.zeros(6, self.S, dtype=dtype, device=device), -dt * self.C[:3]], 0)

    # ---------------------------------------------------------------------------------------------------
    def initial(self, p, v, R, P0nav: torch.Tensor) -> FilterState:
        """Start at nominal state (p, v, R) (B, ...) with nav covariance P0nav (9, 9) and the model's sensor law."""
        B = p.shape[0]
        ss = self.ss
        zeros = torch.zeros(B, NAV, self.S, dtype=p.dtype, device=p.device)
        return FilterState(p, v, R, ss.x0.expand(B, self.S), P0nav.expand(B, NAV, NAV), zeros,
                           torch.diag(ss.p0).expand(B, self.S, self.S))

    def corrected(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor):
        """IMU readings (B, 3) minus the estimated sensor errors: (w_hat rad/s, f_hat m/s^2)."""
        if self.S == 0:
            return gyro, accel
        e = st.x @ self.CT  # (B, 6)
        return gyro - e[:, :3], accel - e[:, 3:]

    def transition(self, R: torch.Tensor, f: torch.Tensor, dRt: torch.Tensor):
        """Navigation rows of F: Fnn (B, 9, 9) and Fns (B, 9, S), at attitude R, corrected specific force f."""
        dt = self.dt
        B = R.shape[0]
        Fnn = self.Fnn_const.repeat(B, 1, 1)
        Fnn[:, 3:6, 6:9] = -dt * (R @ so3.hat(f))
        Fnn[:, 6:9, 6:9] = dRt
        Fns = None
        if self.S:
            Fns = self.Fns_const.repeat(B, 1, 1)
            Fns[:, 3:6] = torch.matmul(R, self.Ca_dt)
        return Fnn, Fns

    def propagate(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor) -> FilterState:
        """One IMU sample: measured gyro (B, 3) rad/s and accel (B, 3) m/s^2 take epoch k to k + 1."""
        from .imu import mechanize_step

        w, f = self.corrected(st, gyro, accel)
        p1, v1, R1 = mechanize_step(st.p, st.v, st.R, w, f, self.dt, self.g)
        R = st.R
        dRt = R1.mT @ R  # Exp(w dt)^T, exactly the increment the mechanisation applied
        Fnn, Fns = self.transition(R, f, dRt)
        Pnn, Pns, Pss = st.Pnn, st.Pns, st.Pss
        # F = [[Fnn, Fns], [0, Phi]]: with G = nav rows of F P, the blocks of F P F^T + Q are
        # Pnn' = G1 Fnn^T + G2 Fns^T + Qnn, Pns' = G2 Phi + Qns, Pss' = Phi Pss Phi + Qss
        Qvv = (R * self.wa) @ R.mT
        if self.S:
            G1 = torch.baddbmm(Fnn @ Pnn, Fns, Pns.mT)
            G2 = torch.baddbmm(Fnn @ Pns, Fns, Pss)
            Pnn1 = torch.baddbmm(G1 @ Fnn.mT, G2, Fns.mT)
        else:
            Pnn1 = Fnn @ Pnn @ Fnn.mT
        Pnn1 = 0.5 * (Pnn1 + Pnn1.mT) + self.Qnn_const
        Pnn1[:, 3:6, 3:6] += Qvv
        x = st.x
        if self.S:
            Pns1 = G2 * self.phi_row
            Pss1 = Pss * self.phi2 + self.Qss
            if self.Qns_g is not None:
                Pns1[:, 3:6] += R @ self.Qns_a
                Pns1[:, 6:9] += self.Qns_g
            x = x * self.ss.phi
            if self.ss.has_drift:
                x = x + self.ss.drift
        else:
            Pns1, Pss1 = Pns, Pss
        return FilterState(p1, v1, R1, x, Pnn1, Pns1, Pss1)

    # ---------------------------------------------------------------------------------------------------
    def measurement_matrix(self, rows: Sequence[str]) -> torch.Tensor:
        """H (m, n) of measured components `rows` (see `torchins.aiding.GNSS.rows`)."""
        H = torch.zeros(len(rows), self.n, dtype=self.q.dtype, device=self.q.device)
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
        """Measurement update with y (B, m), H (m, n), noise covariance Rm (m, m); feedback and reset."""
        P = st.covariance()
        HP = torch.matmul(H, P)  # (B, m, n)
        Sm = torch.matmul(HP, H.T) + Rm
        L, info = torch.linalg.cholesky_ex(Sm)
        # a failed factorisation poisons that replicate only; it is reported once per chunk
        L = torch.where((info > 0)[:, None, None], torch.full_like(L, math.nan), L)
        Kt = torch.cholesky_solve(HP, L)  # (B, m, n) = S^-1 H P = K^T
        K = Kt.mT
        eye = torch.eye(self.n, dtype=P.dtype, device=P.device)
        A = eye - K @ H
        P = A @ P @ A.mT + K @ Rm @ Kt
        P = 0.5 * (P + P.mT)
        innov = y - self.predict_measurement(st, rows)
        dx = (K @ innov[:, :, None])[:, :, 0]
        R = st.R @ so3.exp(dx[:, 6:9])
        return FilterState(st.p + dx[:, 0:3], st.v + dx[:, 3:6], R, st.x + dx[:, NAV:], *split_covariance(P))


def output_covariance(P: torch.Tensor) -> torch.Tensor:
    """(B, 6, 6) covariance of the reported errors [p_hat - p, Log(R_hat^T R)] = [-dp, dtheta] from P (B, >=9, >=9)."""
    idx = torch.tensor([0, 1, 2, 6, 7, 8], device=P.device)
    Pe = P[:, idx][:, :, idx]
    sign = torch.tensor([-1.0, -1, -1, 1, 1, 1], dtype=P.dtype, device=P.device)
    return Pe * sign[:, None] * sign[None, :]
