"""Error budget: the contribution of each error source to the navigation error covariance, without replicates.

Linear covariance analysis along the reference trajectory, the linearisation of the shared-gain Monte Carlo
(`monte_carlo(..., options=RunOptions(shared_gain=True))`): the filter's covariance and gains come from its own model, run on the
noise-free reference; the actual error then evolves linearly, driven by independent sources, so its
covariance is exactly the sum of one covariance per source.

Augmented system. With the filter's error convention (p = p_hat + dp, v = v_hat + dv, R = R_hat Exp(dtheta)),
IMU sample k (epoch k -> k + 1) gives, to first order, for the navigation error d = [dp, dv, dtheta]

    d_{k+1} = Fnn_k d_k + B_k r_k,      r_k = e_k - C_f xh_k      (the error left after compensation)
    Fnn_k: dp += dt dv, dv += -dt R_k [f_k]x dtheta, dtheta <- Exp(w_k dt)^T dtheta (the filter's own F)
    B_k: gyro channel c -> -dt on dtheta_c; accel channel c -> -dt R_k[:, c] on dv

with e_k = C_t x_k + w_k the truth's channel errors (`torchins.statespace`: truth states x_{k+1} = Phi_t x_k +
eta_k, Cov(eta_j, w_c) = cross_j for QN) and xh_k the filter's sensor-state estimate, xh_{k+1} = Phi_f xh_k
between fixes. A fix y = h(true) + n gives the innovation H d + n and, with the filter's gain K = [Kn; Ks],
d <- (I - Kn H) d - Kn n and xh <- xh + Ks (H d + n) (feedback, reset Jacobian I). So z = [d, xh, x] is linear
in the sources: each truth process (its innovations and its initial state; a WN its white noise; a QN its one
sequence u, which is both the white noise of sample k and the state of sample k + 1), the GNSS noise (position,
velocity, barometer rows) and the initial navigation error. A source that drives one truth state needs only
[d, xh, its state]: every covariance is (10 + S_f) square, batched over the sources.

Segments. Between two events (fixes or outputs, all on a grid of m = gcd(IMU/GNSS, IMU/output) samples) the
map is linear and known in advance: with Psi_i = Fnn_{m-1} ... Fnn_{i+1} and U_i = Psi_i B_i (9, 6),

    d_m = Phi_nn d_0 + sum_j Phi_nj s_j0 + sum_i U_i w_i + sum_j sum_l A_jl eta_jl,
    Phi_nj = c_j sum_i phi_j^i U_i[:, ch_j],   A_jl = c_j sum_{i>l} phi_j^(i-l-1) U_i[:, ch_j],

for any sensor state s_j (channel ch_j, coefficient c_j; the filter's estimate enters with -c_j), while the
state itself decays by phi_j^m. These maps are computed for many segments at once (a backward pass of m steps
batched over segments); the covariances then step once per segment. The filter's own covariance, in its error
coordinates [d, x_f - xh], is stepped by the same maps, so the gains are those of `ErrorStateEKF` on the
reference (the tests check both against IMU-rate recursions).

Deterministic drifts (DR) shift the mean error, which a covariance does not describe: they are no source.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from . import so3
from .aiding import as_gnss, integer_ratio
from .conventions import initial_sensor_covariance
from .ekf import initial_covariance
from .errors import TorchinsError, bad_input
from .statespace import CHANNELS, StateSpace, as_imu_model, build_state_space
from .threads import intra_op

__all__ = ["QUANTITIES", "Budget", "Shares", "error_budget", "outage_windows"]

NAV = 9
#: reported errors [p_hat - p, v_hat - v, Log(R_hat^T R)] = [-dp, -dv, dtheta]
_SIGN = torch.tensor([-1.0] * 6 + [1.0] * 3, dtype=torch.float64)
#: quantities of `Budget.shares`: name -> components of the reported error whose variances are summed (m^2,
#: m^2/s^2, rad^2); position and velocity in NED, attitude in the body frame (x, y: roll/pitch; z: yaw)
QUANTITIES = {"position horizontal": (0, 1), "position vertical": (2,), "velocity horizontal": (3, 4),
              "velocity vertical": (5,), "attitude roll/pitch": (6, 7), "attitude yaw": (8,)}
_GNSS_GROUPS = {"pn": "gnss.position", "pe": "gnss.position", "pd": "gnss.position", "vn": "gnss.velocity",
                "ve": "gnss.velocity", "vd": "gnss.velocity", "alt": "gnss.baro"}


class Shares(NamedTuple):
    """Each source's share of the mean variance: `share` (n_sources, n_windows, n_quantities), fractions summing
    to 1 over the sources; `rms` (n_windows, n_quantities) the total RMS error in each (m, m/s, rad)."""

    sources: tuple
    windows: tuple
    quantities: tuple
    share: np.ndarray
    rms: np.ndarray


@dataclass(frozen=True)
class Budget:
    """The error budget along one trajectory.

    times (E,) s, the output epochs; sources: n_sources names; covariance (n_sources, E, 9, 9): each source's
    covariance of the reported errors [p_hat - p (m, NED), v_hat - v (m/s), Log(R_hat^T R) (rad, body)];
    filter_covariance (E, 9, 9): what the filter claims for the same errors; outages: GNSS outage windows (s).
    """

    times: torch.Tensor
    sources: tuple
    covariance: torch.Tensor
    filter_covariance: torch.Tensor
    outages: tuple = ()

    @property
    def total(self) -> torch.Tensor:
        """Covariance of the actual errors (E, 9, 9), the sum over the sources."""
        return self.covariance.sum(0)

    @property
    def variances(self) -> torch.Tensor:
        """Per-source variances (n_sources, E, 9) of the nine reported error components."""
        return self.covariance.diagonal(dim1=-2, dim2=-1)

    def quantity_variances(self) -> torch.Tensor:
        """Per-source variances (n_sources, E, len(QUANTITIES)) of the `QUANTITIES` (sums of components)."""
        v = self.variances
        return torch.stack([v[..., list(ix)].sum(-1) for ix in QUANTITIES.values()], -1)

    def shares(self, windows=None) -> Shares:
        """Shares of the mean variance per source, window and quantity; `windows`: {name: (t_start, t_end)} (s,
        epochs t_start <= t < t_end), default `outage_windows(self)` (before, in and after the first outage)."""
        windows = outage_windows(self) if windows is None else dict(windows)
        t = self.times.numpy()
        qv = self.quantity_variances().numpy()  # (n_src, E, n_q)
        share = np.zeros((len(self.sources), len(windows), len(QUANTITIES)))
        rms = np.zeros((len(windows), len(QUANTITIES)))
        for w, (name, (t0, t1)) in enumerate(windows.items()):
            sel = (t >= t0) & (t < t1)
            if not sel.any():
                raise bad_input("Budget.shares", f"windows[{name!r}]", (t0, t1),
                                f"a window holding at least one output epoch (outputs span {t[0]:g}..{t[-1]:g} s)")
            mean = qv[:, sel].mean(1)  # (n_src, n_q)
            tot = mean.sum(0)
            share[:, w] = mean / np.where(tot > 0, tot, 1.0)
            rms[w] = np.sqrt(tot)
        return Shares(self.sources, tuple(windows), tuple(QUANTITIES), share, rms)


def outage_windows(budget: Budget) -> dict:
    """{"before": ..., "in": ..., "after": ...} (t_start, t_end) s around the first GNSS outage of `budget`."""
    if not budget.outages:
        raise TorchinsError("error budget: no GNSS outage: expected windows {name: (t_start, t_end)} to be given")
    t0, t1 = float(budget.times[0]), float(budget.times[-1])
    start, end = budget.outages[0]
    return {"before": (t0, start), "in": (start, end), "after": (end, math.nextafter(t1, math.inf))}


class _Sources(NamedTuple):
    """Scalar noises of an IMU model, one per source: noise nu_k (variance `var` per sample) enters channel `ch`
    with weight `alpha` and the source's own state `state` (index into the state space, or S for none) as its
    innovation; the state starts with variance `p0`. Tensors (n,)."""

    names: tuple
    ch: torch.Tensor
    alpha: torch.Tensor
    state: torch.Tensor
    var: torch.Tensor
    p0: torch.Tensor


def _imu_sources(ss: StateSpace) -> _Sources:
    """One source per state (its innovations, with a QN's share of the white noise, and its initial value) and
    one per channel for the rest of the white noise (the WN terms). DR states (no variance) are left out."""
    rows = []
    white = ss.white.clone()
    for j, label in enumerate(ss.labels):
        q, cr = float(ss.q[j]), float(ss.cross[j])
        if q == 0 and float(ss.p0[j]) == 0:
            continue  # a deterministic drift
        if cr != 0 and q <= 0:
            raise bad_input("error_budget", f"state {label}", cr, "a cross covariance only with process noise")
        alpha = cr / q if q > 0 else 0.0
        white[ss.channel[j]] -= alpha * alpha * q
        rows.append((label, int(ss.channel[j]), alpha, j, q, float(ss.p0[j])))
    for c in range(6):
        if float(white[c]) > 1e-12 * max(float(ss.white[c]), 1e-300):
            rows.append((f"{CHANNELS[c]}.WN", c, 1.0, ss.n, float(white[c]), 0.0))
    rows.sort(key=lambda r: (r[1], r[3] != ss.n, r[3]))  # channel by channel, WN first
    kw = dict(dtype=ss.phi.dtype)
    col = list(zip(*rows)) if rows else [()] * 6
    return _Sources(tuple(col[0]), torch.tensor(col[1], dtype=torch.long), torch.tensor(col[2], **kw),
                    torch.tensor(col[3], dtype=torch.long), torch.tensor(col[4], **kw), torch.tensor(col[5], **kw))


def _nav_maps(R: torch.Tensor, f: torch.Tensor, w: torch.Tensor, dt: float) -> tuple:
    """Segment maps of the navigation error from the reference attitudes R (m, J, 3, 3), specific forces f and
    rates w (m, J, 3) of the samples of J segments (time first): Phi_nn (J, 9, 9) and U (m, J, 9, 6),
    U_i = Psi_i B_i (module docstring)."""
    m, J = f.shape[:2]
    F = torch.eye(NAV, dtype=f.dtype).repeat(m, J, 1, 1)
    F[..., 0:3, 3:6] = dt * torch.eye(3, dtype=f.dtype)
    F[..., 3:6, 6:9] = -dt * (R @ so3.hat(f))
    F[..., 6:9, 6:9] = so3.exp(w * dt).mT
    Psi = torch.empty_like(F)
    Psi[m - 1] = torch.eye(NAV, dtype=f.dtype)
    for i in range(m - 2, -1, -1):
        torch.matmul(Psi[i + 1], F[i + 1], out=Psi[i])
    U = torch.cat([-dt * Psi[..., 6:9], -dt * (Psi[..., 3:6] @ R)], -1)
    return Psi[0] @ F[0], U


def _responses(U: torch.Tensor, ss: StateSpace) -> tuple:
    """For the states of `ss` (entering their channels with coefficients c): Phi_ns (J, 9, S), the segment-end
    navigation error per unit initial state, and A (J, S + 1, 9, m), per unit innovation after sample l (last
    row 0)."""
    m, J = U.shape[:2]
    Uc = U[..., ss.channel] * ss.c  # (m, J, 9, S)
    A = torch.zeros(m, J, NAV, ss.n + 1, dtype=U.dtype)
    for l in range(m - 2, -1, -1):
        torch.addcmul(Uc[l + 1], ss.phi, A[l + 1, ..., : ss.n], out=A[l, ..., : ss.n])
    return Uc[0] + ss.phi * A[0, ..., : ss.n], A.permute(1, 3, 2, 0).contiguous()


def _gramians(U: torch.Tensor, A: torch.Tensor, src: _Sources, phi: torch.Tensor) -> tuple:
    """Each source's covariance at the segment end from its noise within: over [d, own state], (J, n, 9, 9),
    (J, n, 9) and (n,); U (m, J, 9, 6) and A (J, S + 1, 9, m) from `_nav_maps` and `_responses`, `phi` (S,)
    the state space's transitions."""
    m = U.shape[0]
    Ut = U.permute(1, 3, 2, 0).contiguous()  # (J, 6, 9, m)
    G = torch.addcmul(A[:, src.state], Ut[:, src.ch], src.alpha[:, None, None])  # (J, n, 9, m)
    has = src.state < phi.shape[0]
    ph = torch.where(has, torch.cat([phi, phi.new_zeros(1)])[src.state], phi.new_zeros(()))
    pw = ph[:, None] ** torch.arange(m - 1, -1, -1, dtype=phi.dtype) * has[:, None]  # (n, m): phi^(m-1-l)
    Gv = G * src.var[:, None, None]
    return Gv @ G.mT, Gv @ pw[:, :, None], (pw * pw).sum(1) * src.var


def _segments(x: torch.Tensor, c0: int, c1: int, m: int) -> torch.Tensor:
    """Samples of segments c0..c1-1 (m samples each) of a per-sample tensor x (K, ...), time first (m, J, ...)."""
    return x[c0 * m : c1 * m].reshape(c1 - c0, m, *x.shape[1:]).transpose(0, 1)


def _joseph(P: torch.Tensor, H: torch.Tensor, Rm: torch.Tensor) -> tuple:
    """Gain K (n, m) and Joseph-form updated covariance of P (n, n) for H (m, n), noise Rm (m, m)."""
    PH = P @ H.T
    L = torch.linalg.cholesky(H @ PH + Rm)
    K = torch.cholesky_solve(PH.T, L).T
    A = torch.eye(P.shape[0], dtype=P.dtype) - K @ H
    P = A @ P @ A.T + K @ Rm @ K.T
    return K, 0.5 * (P + P.T)


def _truth_state_space(truth, start: str) -> StateSpace:
    ss = build_state_space(as_imu_model(truth, "error_budget", "truth"))
    if start == "zero":  # x_{-1} = 0: the first AR1 value is one innovation
        ar1 = torch.tensor([".AR1[" in label for label in ss.labels], dtype=torch.bool)
        ss = dataclasses.replace(ss, p0=torch.where(ar1, ss.q, ss.p0))
    elif start != "stationary":
        raise bad_input("error_budget", "truth_start", start, "'stationary' or 'zero'")
    return ss


def error_budget(trajectory: Any, *, truth: Any, filter_model: Any, gnss: Any, p0: Any = None,
                 gravity: float | None = None, output_rate: float = 1.0, sensor_p0: Any = "stationary",
                 truth_start: str = "stationary", segments_per_chunk: int = 64) -> Budget:
    """Error budget of the filter `filter_model` when the IMU errors follow `truth`, along `trajectory`.

    Exact covariance propagation (no sampling) of each truth noise source's share of the filter's errors. Runs on
    one intra-op thread: its operations are small, and several threads only synchronise.

    Args:
        trajectory: a `torchins.Trajectory` (its rate is the IMU rate, Hz).
        truth, filter_model: `ImuModel`s (or (gyro, accel) pairs), per-sample parameters at the trajectory's rate.
        gnss: the `GNSS` receiver model.
        p0: initial navigation uncertainty (`InitialError`, dict or (9, 9) matrix, as `monte_carlo`).
        gravity: gravity magnitude (m/s^2), default `torchins.imu.GRAVITY`.
        output_rate: output epochs per s (Hz), dividing the IMU rate.
        sensor_p0: the filter's initial sensor variances rule (`torchins.conventions`).
        truth_start: "stationary" or "zero" (AR1 truth states from x_{-1} = 0, as `ModelNoise(start=...)`).
        segments_per_chunk: bounds memory only.

    Returns:
        `Budget` (float64, CPU): times (E,) s; covariance (n_sources, E, 9, 9) of [p_hat - p (m), v_hat - v (m/s),
        Log(R_hat^T R) (rad)] per source; filter_covariance (E, 9, 9).

    Raises:
        TorchinsError: inconsistent inputs (the message names the argument).

    Example:
        >>> from torchins import GNSS, ImuModel, WN
        >>> from torchins.generators import figure_eight
        >>> model = ImuModel(gyro=WN(1e-6), accel=WN(1e-4))
        >>> b = error_budget(figure_eight(duration=3.0, freq=100.0), truth=model, filter_model=model,
        ...                  gnss=GNSS(rate=1.0))
        >>> tuple(b.covariance.shape[1:])
        (3, 9, 9)
    """
    with intra_op():
        return _error_budget(trajectory, truth, filter_model, gnss, p0, gravity, output_rate, sensor_p0, truth_start,
                             segments_per_chunk)


def _error_budget(trajectory, truth, filter_model, gnss, p0, gravity, output_rate, sensor_p0, truth_start,
                  segments_per_chunk) -> Budget:
    from . import imu

    dtype = torch.float64
    if isinstance(segments_per_chunk, bool) or not isinstance(segments_per_chunk, int) or segments_per_chunk < 1:
        raise bad_input("error_budget", "segments_per_chunk", segments_per_chunk, "an integer >= 1")
    gnss = as_gnss(gnss)
    g = float(imu.GRAVITY if gravity is None else gravity)
    freq, dt = float(trajectory.freq), float(trajectory.dt)
    ss_t = _truth_state_space(truth, truth_start)
    ss_f = initial_sensor_covariance(build_state_space(as_imu_model(filter_model, "error_budget", "filter_model")),
                                     sensor_p0)
    gyro, accel = (a.to(dtype) for a in imu.imu_from_trajectory(trajectory, g))  # (K - 1, 3) rad/s, m/s^2
    R_ref = imu.reference_states(trajectory)[2].to(dtype)  # (K, 3, 3)
    K = R_ref.shape[0]
    t_all = np.asarray(torch.as_tensor(trajectory.t).detach().cpu(), dtype=np.float64)
    m_out = integer_ratio("error_budget", "output_rate", output_rate, freq)
    m_fix = integer_ratio("GNSS", "rate", gnss.rate, freq)
    plan = gnss.plan_times(t_all[:K], freq, span=(t_all[0], t_all[-1]))
    fixes, m = set(int(k) for k in plan.epochs), math.gcd(m_out, m_fix)
    P0 = torch.as_tensor(initial_covariance(p0), dtype=dtype)

    src = _imu_sources(ss_t)
    gnss_names = tuple(dict.fromkeys(_GNSS_GROUPS[r] for r in plan.rows))
    names = src.names + gnss_names + ("initial",)
    n_imu, n_src, S = len(src.names), len(names), ss_f.n
    n = NAV + S + 1  # [d, xh, own truth state]
    H = gnss.jacobian(dtype)  # (m_r, 9)
    Rm = gnss.noise_covariance(dtype)
    Rg = torch.stack([Rm * torch.tensor([_GNSS_GROUPS[r] == gname for r in plan.rows], dtype=dtype)
                      for gname in gnss_names])  # (n_gnss, m_r, m_r): each group's rows of Rm
    Hf = torch.cat([H, H.new_zeros(H.shape[0], S)], 1)

    Sig = torch.zeros(n_src, n, n, dtype=dtype)  # per-source covariance of [d, xh, own state]
    Sig[-1, :NAV, :NAV] = P0
    Sig[torch.arange(n_imu), -1, -1] = src.p0
    P = torch.block_diag(P0, torch.diag(ss_f.p0))  # the filter's covariance of [d, x_f - xh]
    own_phi = torch.cat([ss_t.phi, ss_t.phi.new_zeros(1)])[src.state]  # (n_imu,), 0 without a state
    sf_src = _imu_sources(ss_f)
    sign = _SIGN.to(dtype)
    outs, fcovs = [], []

    def event(k: int):
        nonlocal Sig, P
        if k in fixes:
            Kg, P = _joseph(P, Hf, Rm)
            T = torch.eye(n, dtype=dtype)
            T[:NAV, :NAV] -= Kg[:NAV] @ H
            T[NAV : NAV + S, :NAV] = Kg[NAV:] @ H
            L = torch.cat([-Kg[:NAV], Kg[NAV:], Kg.new_zeros(1, Kg.shape[1])])  # (n, m_r)
            Sig = T @ Sig @ T.T
            Sig[n_imu : n_imu + len(gnss_names)] += L @ Rg @ L.T
        if k % m_out == 0:
            outs.append(Sig[:, :NAV, :NAV] * sign[:, None] * sign)
            fcovs.append(P[:NAV, :NAV] * sign[:, None] * sign)

    event(0)
    n_seg = (K - 1) // m
    phi_f_m, own_phi_m = ss_f.phi**m, own_phi**m
    for c0 in range(0, n_seg, segments_per_chunk):
        c1 = min(n_seg, c0 + segments_per_chunk)
        Phi_nn, U = _nav_maps(*(_segments(x, c0, c1, m) for x in (R_ref, accel, gyro)), dt)
        Phi_f, A_f = _responses(U, ss_f)  # filter states, as the filter's errors x_f - xh
        Phi_t, A_t = _responses(U, ss_t)
        Gdd, Gdx, Gxx = _gramians(U, A_t, src, ss_t.phi)
        Fdd, Fdx, Fxx = _gramians(U, A_f, sf_src, ss_f.phi)
        # the filter's own noise, summed into its error coordinates
        Qf = torch.zeros(c1 - c0, NAV + S + 1, NAV + S + 1, dtype=dtype)
        Qf[:, :NAV, :NAV] = Fdd.sum(1)
        Qf[:, :NAV].index_add_(2, NAV + sf_src.state, Fdx[..., 0].mT)
        Qf[:, NAV:, NAV:] += torch.diag(Fxx.new_zeros(S + 1).index_add_(0, sf_src.state, Fxx))
        Qf[:, NAV:, :NAV] = Qf[:, :NAV, NAV:].mT
        Qf = Qf[:, : NAV + S, : NAV + S]  # the last row and column collect the white noises' (zero) state terms
        for e in range(c1 - c0):
            Pf = torch.zeros(NAV + S, NAV + S, dtype=dtype)
            Pf[:NAV, :NAV], Pf[:NAV, NAV:] = Phi_nn[e], Phi_f[e]
            Pf[NAV:, NAV:] = torch.diag(phi_f_m)
            P = Pf @ P @ Pf.T + Qf[e]
            Ph = torch.zeros(n_src, n, n, dtype=dtype)
            Ph[:, :NAV + S, :NAV + S] = Pf
            Ph[:, :NAV, NAV : NAV + S] = -Phi_f[e]  # the estimate enters with -C_f
            Ph[:n_imu, :NAV, -1] = torch.cat([Phi_t[e], Phi_t.new_zeros(NAV, 1)], 1)[:, src.state].T
            Ph[:n_imu, -1, -1] = own_phi_m
            Sig = Ph @ Sig @ Ph.mT
            Sig[:n_imu, :NAV, :NAV] += Gdd[e]
            Sig[:n_imu, :NAV, -1:] += Gdx[e]
            Sig[:n_imu, -1:, :NAV] += Gdx[e].mT
            Sig[:n_imu, -1, -1] += Gxx
            event((c0 + e + 1) * m)
    times = torch.as_tensor(t_all[np.arange(0, K, m_out)[: len(outs)]])
    return Budget(times=times, sources=names, covariance=torch.stack(outs, 1), filter_covariance=torch.stack(fcovs),
                  outages=tuple((o.start, o.end) for o in gnss.outages))
