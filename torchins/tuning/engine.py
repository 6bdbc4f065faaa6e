"""Differentiable batched INS/GNSS filter runs and their losses (experimental).

`run_losses(problem, model, ids, seed, losses)` steps the error-state EKF of `torchins.ekf` over a flight for
replicates `ids`, with the same random streams as `torchins.monte_carlo` (so its errors and covariances equal
those of `monte_carlo` with the same seed, replicates and `p0`), and accumulates the losses:

    nll         Gaussian negative log-likelihood of the true [position_error, orientation_error] (6,) under the
                filter's covariance, 0.5 (e^T Sigma^-1 e + log det Sigma + 6 log 2 pi), nats per output epoch
                and run; ``where="outage"`` keeps the epochs inside GNSS outages only.
    mse         mean squared error per output epoch and run of the orientation error |Log(R_hat^T R)|^2 (rad^2)
                or the position error |p_hat - p|^2 (m^2), inside outages by default.
    innovation  negative log-likelihood of the GNSS innovations nu ~ N(0, H P H^T + R) at every fix, nats per
                fix and run: needs no ground truth.

The training objective is sum_k weight_k value_k / scale_k. Memory on long flights:

- `start` (s): the flight up to `start` runs without a graph (burn-in); losses count from `start` on;
- `window` (s): truncated back-propagation: the filter state is detached every `window` seconds and each
  window's share of the objective is back-propagated at once (the gradient ignores the dependence of a
  window's initial state on the parameters); None: one window, the exact gradient;
- `checkpoint` (samples): inside a window, every `checkpoint` samples form one `torch.utils.checkpoint`
  segment: only the filter state at segment boundaries is kept and each segment is recomputed during the
  backward pass (memory ~ (window / checkpoint) states + one segment's graph, for ~1.3x the compute).

Propagation uses `propagate_dense`, the filter's propagation of `torchins.ekf` written on the full covariance with
a dense transition matrix (a short autograd graph per sample); updates are `ErrorStateEKF.update`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

from .. import imu, so3
from ..aiding import as_gnss
from ..ekf import NAV, ErrorStateEKF, initial_covariance, make_state, output_covariance
from ..errors import TorchinsError, bad_input, from_fields
from ..montecarlo import as_noise_source, initial_errors, intra_op_threads, measurement_truth, perturbed_start
from ..rng import check_seed
from ..statespace import StateSpace, as_imu_model, build_state_space

LOSS_KINDS = ("nll", "mse", "innovation")
_LOG_2PI = math.log(2.0 * math.pi)
# Rodrigues coefficients sin(t)/t and (1 - cos t)/t^2 as series in t^2 (Horner), exact to < 1e-19 for t < 0.5 rad
_EXP_A = [(-1) ** k / math.factorial(2 * k + 1) for k in range(9)]
_EXP_B = [(-1) ** k / math.factorial(2 * k + 2) for k in range(9)]
THREADED_BATCH = 128
"""Below this many replicates `run_losses` uses one intra-op thread (tiny per-replicate matrices)."""
MAX_ROTATION_PER_SAMPLE = 0.5
"""rad: the series exponential of `propagate_dense` is exact below this rotation per IMU sample."""


# ---------------------------------------------------------------------------------------------- losses
@dataclass(frozen=True)
class Loss:
    """One term of the objective (see the module docstring).

    kind: "nll", "mse" or "innovation"; where: "all" or "outage" (output epochs counted; nll default "all",
    mse default "outage"; innovation uses every fix); quantity: "orientation" or "position" (mse only);
    weight: its factor in the objective; scale: its divisor (None: 1, except that `train` sets mse terms to
    their value for the starting model on the validation replicates, which makes terms comparable).
    """

    kind: str
    where: str | None = None
    quantity: str = "orientation"
    weight: float = 1.0
    scale: float | None = None

    def __post_init__(self):
        if self.kind not in LOSS_KINDS:
            raise bad_input("Loss", "kind", self.kind, f"one of {', '.join(LOSS_KINDS)}")
        where = self.where if self.where is not None else ("outage" if self.kind == "mse" else "all")
        if where not in ("all", "outage") or (self.kind == "innovation" and where != "all"):
            raise bad_input("Loss", "where", self.where, "'all' or 'outage' ('all' for innovation)")
        object.__setattr__(self, "where", where)
        if self.quantity not in ("orientation", "position"):
            raise bad_input("Loss", "quantity", self.quantity, "'orientation' or 'position'")
        for k in ("weight", "scale"):
            v = getattr(self, k)
            if v is None and k == "scale":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise bad_input("Loss", k, v, "a finite number > 0")

    @property
    def name(self) -> str:
        """"nll", "nll@outage", "mse:orientation@outage", "innovation"."""
        base = f"mse:{self.quantity}" if self.kind == "mse" else self.kind
        return base if self.where == "all" and self.kind != "mse" else f"{base}@{self.where}"

    @classmethod
    def parse(cls, spec) -> "Loss":
        """A `Loss`, a dict of its fields, or a name such as "nll", "nll@outage", "mse:position@all"."""
        if isinstance(spec, Loss):
            return spec
        if isinstance(spec, dict):
            return from_fields(cls, spec)
        if not isinstance(spec, str):
            raise bad_input("Loss", "spec", spec, "a loss name like 'nll', 'mse:orientation@outage', 'innovation'")
        head, _, where = spec.partition("@")
        kind, _, quantity = head.partition(":")
        return cls(kind=kind.strip(), where=where.strip() or None, quantity=quantity.strip() or "orientation")


def as_losses(losses) -> tuple[Loss, ...]:
    if isinstance(losses, (str, Loss, dict)):
        losses = [losses]
    out = tuple(Loss.parse(x) for x in losses)
    if not out:
        raise bad_input("losses", "losses", losses, "at least one loss")
    if len({x.name for x in out}) != len(out):
        raise bad_input("losses", "losses", [x.name for x in out], "distinct terms")
    return out


def objective_value(values: dict, losses: Sequence[Loss]) -> float:
    """sum_k weight_k value_k / scale_k from a {name: value} dict."""
    return float(sum(x.weight * values[x.name] / (x.scale or 1.0) for x in losses))


# --------------------------------------------------------------------------------------------- problem
class TuningProblem:
    """A flight, its GNSS receiver and the truth noise, prepared for filter runs (experimental).

    trajectory: the truth (`Trajectory`, its rate is the IMU rate); gnss: `GNSS` (rate, noise, outages);
    noise: a noise source (`torchins.noise`, e.g. `StaticNoise`, a recording pool) or an `ImuModel` to sample;
    p0: initial uncertainty (`InitialError`, dict or (9, 9)); output_rate: output epochs per s (the epochs of
    the nll and mse losses); gravity (m/s^2); dtype, device.
    """

    def __init__(self, trajectory, gnss, noise, p0=None, output_rate: float = 1.0, gravity: float | None = None,
                 dtype: torch.dtype = torch.float64, device="cpu"):
        if dtype not in (torch.float64, torch.float32):
            raise bad_input("TuningProblem", "dtype", dtype, "torch.float64 or torch.float32")
        self.trajectory, self.gnss, self.noise = trajectory, as_gnss(gnss), as_noise_source(noise)
        self.dtype, self.device = dtype, torch.device(device)
        self.g = float(imu.GRAVITY if gravity is None else gravity)
        self.freq, self.dt = float(trajectory.freq), float(trajectory.dt)
        src_freq = getattr(self.noise, "freq", None)
        if src_freq is not None and abs(float(src_freq) - self.freq) > 1e-9 * self.freq:
            raise bad_input("TuningProblem", "noise.freq", float(src_freq), f"the trajectory's rate {self.freq:g} Hz")
        gyro, accel = imu.imu_from_trajectory(trajectory, self.g)
        p_ref, v_ref, R_ref = imu.reference_states(trajectory)
        kw = dict(dtype=dtype, device=self.device)
        self.gyro, self.accel, self.p_ref, self.v_ref, self.R_ref = (torch.as_tensor(a).to(**kw) for a in
                                                                    (gyro, accel, p_ref, v_ref, R_ref))
        t_all = np.asarray(torch.as_tensor(trajectory.t).detach().cpu(), dtype=np.float64)
        self.K = int(self.p_ref.shape[0])  # epochs 0..K-1; sample k takes epoch k to k + 1
        self.t = t_all[: self.K]
        ratio = self.freq / output_rate if output_rate > 0 else math.inf
        m_out = int(round(ratio))
        if not math.isfinite(ratio) or m_out < 1 or abs(ratio - m_out) > 1e-9 * ratio:
            raise bad_input("TuningProblem", "output_rate", output_rate, f"a rate dividing the IMU rate {self.freq:g} Hz")
        self.output_rate = float(output_rate)
        self.m_out = m_out
        self.out_epochs = np.arange(0, self.K, m_out)
        self.plan = self.gnss.plan_times(self.t, self.freq, span=(t_all[0], t_all[-1]))
        self.P0 = initial_covariance(p0)
        self.P0_t = torch.as_tensor(self.P0, **kw)
        sig = torch.tensor(self.gnss.sigmas(), **kw)
        self.Rm = torch.diag(sig * sig)
        ep = torch.as_tensor(self.plan.epochs, device=self.device)
        self.y_true = measurement_truth(self.plan.rows, self.p_ref[ep], self.v_ref[ep])  # (J, m)
        self.fix_at = {int(k): j for j, k in enumerate(self.plan.epochs)}
        in_outage = np.zeros(self.K, dtype=bool)
        for o in self.gnss.outages:
            in_outage |= (self.t >= o.start) & (self.t < o.end)
        self.in_outage = in_outage  # (K,) epoch inside an outage window

    @property
    def n_samples(self) -> int:
        return self.K - 1

    def epoch_of(self, t: float, where: str, field: str) -> int:
        """First epoch at or after time t (s)."""
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise bad_input(where, field, t, "a time in s")
        k = int(np.searchsorted(self.t, float(t) - 1e-9 * self.dt))
        if k >= self.K - 1:
            raise bad_input(where, field, t, f"a time before the flight's last epoch t = {self.t[-1]:g} s")
        return k

    def counts(self, losses: Sequence[Loss], k_start: int) -> dict:
        """Number of terms per run of each loss from epoch `k_start` on (output epochs, fixes)."""
        outs = self.out_epochs[self.out_epochs >= k_start]
        fixes = self.plan.epochs[self.plan.epochs >= k_start]
        n = {}
        for x in losses:
            if x.kind == "innovation":
                n[x.name] = len(fixes)
            else:
                n[x.name] = int(self.in_outage[outs].sum()) if x.where == "outage" else len(outs)
            if n[x.name] == 0:
                raise bad_input("run_losses", f"losses[{x.name}]", 0,
                                "at least one epoch for each loss after `start` (an outage for '@outage' terms)")
        return n


# ------------------------------------------------------------------------------------------- the step
_HAT = torch.zeros(3, 9, dtype=torch.float64)  # hat(u) = (u @ _HAT).view(3, 3), row-major
for (_i, _j), _s in {(2, 1): -1.0, (1, 2): 1.0, (2, 3): 1.0, (0, 5): -1.0, (1, 6): -1.0, (0, 7): 1.0}.items():
    _HAT[_i, _j] = _s


def _hat(u: torch.Tensor) -> torch.Tensor:
    return (u @ _HAT.to(u)).view(*u.shape[:-1], 3, 3)


def exp_series(u: torch.Tensor) -> torch.Tensor:
    """Exp(u) (..., 3, 3) for small rotation vectors u (..., 3) (|u| < `MAX_ROTATION_PER_SAMPLE`): Rodrigues with
    its coefficients as power series in |u|^2, a short graph that differentiates everywhere, u = 0 included."""
    K = _hat(u)
    t2 = (u * u).sum(-1)
    ab = t2[..., None].pow(_POWERS.to(u)) @ _EXP_COEF.to(u)  # (..., 2): sin(t)/t, (1 - cos t)/t^2
    return _EYE3.to(u) + ab[..., 0, None, None] * K + ab[..., 1, None, None] * (K @ K)


_POWERS = torch.arange(len(_EXP_A), dtype=torch.float64)
_EXP_COEF = torch.tensor([_EXP_A, _EXP_B], dtype=torch.float64).T  # (terms, 2)
_EYE3 = torch.eye(3, dtype=torch.float64)


class DenseState(NamedTuple):
    """Nominal state and full error covariance of B replicates: p (B, 3) m, v (B, 3) m/s, R (B, 3, 3),
    x (B, S) sensor-error estimates, P (B, 9 + S, 9 + S) covariance of [dp, dv, dtheta, dx]."""

    p: torch.Tensor
    v: torch.Tensor
    R: torch.Tensor
    x: torch.Tensor
    P: torch.Tensor

    def filter_state(self):
        return make_state(self.p, self.v, self.R, self.x, self.P)


class StepModel:
    """Constants of `propagate_dense` for one state space (rebuilt from the parameters for every graph)."""

    def __init__(self, ss: StateSpace, dt: float, g: float):
        self.ss, self.dt, self.g = ss, float(dt), float(g)
        self.ekf = ErrorStateEKF(ss, dt, g)
        S = self.S = ss.n
        n = self.n = NAV + S
        dtype, device = ss.phi.dtype, ss.phi.device
        C = ss.selection()  # (6, S)
        self.CT = C.T  # (S, 6)
        self.Ca = C[3:]  # (3, S)
        eye = torch.eye(n, dtype=dtype, device=device)
        self.top = torch.cat([eye[0:3, 0:3], dt * eye[0:3, 0:3], torch.zeros(3, n - 6, dtype=dtype, device=device)], 1)
        self.v_left = eye[3:6, 0:6]  # (3, 6): dv' = dv + ...
        self.th_sens = -dt * C[:3]  # (3, S): dtheta' = ... - dt de_g
        self.sens_rows = torch.cat([torch.zeros(S, NAV, dtype=dtype, device=device), torch.diag(ss.phi)], 1)
        zeros3 = torch.zeros(3, dtype=dtype, device=device)
        wa = dt * dt * ss.white[3:]
        self.wa = wa
        # R diag(wa) R^T = wa I needs no rotation when the accelerometer white noise is isotropic and fixed
        self.rotate_accel = not (bool((ss.white[3:] == ss.white[3]).all()) and not wa.requires_grad)
        q_nav = torch.cat([zeros3, zeros3 if self.rotate_accel else wa, dt * dt * ss.white[:3]])
        self.Q = torch.diag(torch.cat([q_nav, ss.q]))  # (n, n) constant part
        if ss.has_cross:  # QN: Cov(nav process noise, sensor noise), Pns += [0; R Qns_a; Qns_g] as in the ekf
            Xc = C.abs() * ss.cross
            self.Q = self.Q + _symmetric_block(-dt * Xc[:3], 6, n)
            self.Qns_a = -dt * Xc[3:]
        else:
            self.Qns_a = None
        self.g_vec = torch.tensor([0.0, 0.0, self.g], dtype=dtype, device=device)

    def initial(self, p, v, R, P0nav: torch.Tensor) -> DenseState:
        B = p.shape[0]
        ss = self.ss
        P = torch.block_diag(P0nav, torch.diag(ss.p0)).expand(B, self.n, self.n)
        return DenseState(p, v, R, ss.x0.expand(B, self.S), P)

    def process_noise(self, R: torch.Tensor) -> torch.Tensor:
        """Q (n, n) or (B, n, n) at attitude R (B, 3, 3)."""
        if not self.rotate_accel and self.Qns_a is None:
            return self.Q
        B = R.shape[0]
        blocks = [torch.zeros(B, 3, 3, dtype=R.dtype, device=R.device)]
        blocks.append(0.5 * (R * self.wa) @ R.mT if self.rotate_accel else torch.zeros_like(blocks[0]))
        blocks.append(torch.zeros(B, 3, 3, dtype=R.dtype, device=R.device))
        blocks.append(R @ self.Qns_a if self.Qns_a is not None else torch.zeros(B, 3, self.S, dtype=R.dtype,
                                                                              device=R.device))
        Y = torch.cat(blocks, -1)  # (B, 3, n): rows 3:6 of the R-dependent part
        Z = torch.cat([torch.zeros(B, 3, self.n, dtype=R.dtype, device=R.device), Y,
                       torch.zeros(B, self.n - 6, self.n, dtype=R.dtype, device=R.device)], 1)
        return self.Q + Z + Z.mT


def _symmetric_block(A: torch.Tensor, row: int, n: int) -> torch.Tensor:
    """(n, n) matrix with A (3, S) at rows row:row+3, columns 9:, and A^T at the mirrored place."""
    M = torch.zeros(n, n, dtype=A.dtype, device=A.device)
    M = M.index_put((torch.arange(row, row + 3)[:, None], torch.arange(NAV, n)[None, :]), A)
    return M + M.T


def propagate_dense(sm: StepModel, st: DenseState, gyro: torch.Tensor, accel: torch.Tensor) -> DenseState:
    """One IMU sample (gyro (B, 3) rad/s, accel (B, 3) m/s^2): the propagation of `ErrorStateEKF.propagate`
    (see `torchins.ekf`), P' = F P F^T + Q with F formed densely."""
    p, v, R, x, P = st
    B, dt, S = p.shape[0], sm.dt, sm.S
    if S:
        e = x @ sm.CT
        w, f = gyro - e[:, :3], accel - e[:, 3:]
    else:
        w, f = gyro, accel
    dR = exp_series(w * dt)
    p1 = p + v * dt
    v1 = v + ((R @ f[:, :, None])[:, :, 0] + sm.g_vec) * dt
    R1 = R @ dR
    M = (R @ torch.cat([_hat(f), sm.Ca.expand(B, 3, S)], -1)) * (-dt)  # (B, 3, 3 + S): -dt R [[f]x | C_a]
    F = torch.cat([sm.top.expand(B, 3, sm.n),
                   torch.cat([sm.v_left.expand(B, 3, 6), M], -1),
                   torch.cat([torch.zeros(B, 3, 6, dtype=p.dtype, device=p.device), dR.mT,
                              sm.th_sens.expand(B, 3, S)], -1),
                   sm.sens_rows.expand(B, S, sm.n)], 1)
    Q = sm.process_noise(R)
    P1 = torch.baddbmm(Q.expand(B, sm.n, sm.n) if Q.dim() == 2 else Q, F @ P, F.mT)
    x1 = x * sm.ss.phi
    if sm.ss.has_drift:
        x1 = x1 + sm.ss.drift
    return DenseState(p1, v1, R1, x1, P1)


def update_dense(sm: StepModel, st: DenseState, y: torch.Tensor, H: torch.Tensor, Rm: torch.Tensor, rows):
    """GNSS update by `ErrorStateEKF.update`; returns (new state, innovation NLL (B,) in nats)."""
    P = st.P
    nav = H[:, :NAV]
    Sm = nav @ P[:, :NAV, :NAV] @ nav.T + Rm
    fs = st.filter_state()
    nu = y - sm.ekf.predict_measurement(fs, rows)
    L, info = torch.linalg.cholesky_ex(Sm)
    L = torch.where((info > 0)[:, None, None], torch.full_like(L, math.nan), L)
    z = torch.linalg.solve_triangular(L, nu[:, :, None], upper=False)[:, :, 0]
    m = nu.shape[-1]
    nll = 0.5 * ((z * z).sum(-1) + 2.0 * torch.log(torch.diagonal(L, dim1=1, dim2=2)).sum(-1) + m * _LOG_2PI)
    new = sm.ekf.update(fs, y, H, Rm, rows)
    return DenseState(new.p, new.v, new.R, new.x, new.covariance()), nll


def epoch_errors(problem: TuningProblem, st: DenseState, k: int):
    """(position error (B, 3) m, orientation error (B, 3) rad, covariance (B, 6, 6)) at epoch k."""
    return st.p - problem.p_ref[k], so3.log(st.R.mT @ problem.R_ref[k]), output_covariance(st.P)


def gaussian_nll(e: torch.Tensor, Sigma: torch.Tensor) -> torch.Tensor:
    """0.5 (e^T Sigma^-1 e + log det Sigma + d log 2 pi) (B,) for e (B, d), Sigma (B, d, d) (Cholesky; nan when
    Sigma is not positive definite)."""
    L, info = torch.linalg.cholesky_ex(Sigma)
    L = torch.where((info > 0)[:, None, None], torch.full_like(L, math.nan), L)
    z = torch.linalg.solve_triangular(L, e[:, :, None], upper=False)[:, :, 0]
    d = e.shape[-1]
    return 0.5 * ((z * z).sum(-1) + 2.0 * torch.log(torch.diagonal(L, dim1=1, dim2=2)).sum(-1) + d * _LOG_2PI)


# -------------------------------------------------------------------------------------------- the run
@dataclass
class RunOutput:
    """Result of `run_losses`.

    values: {loss name: mean value} (nats per term, or rad^2 / m^2 for mse); objective: sum weight value /
    scale; n_runs; records (only with collect=True): times (E,) s, position_error (B, E, 3) m,
    orientation_error (B, E, 3) rad, covariance (B, E, 6, 6) of the output epochs from `start` on (detached).
    """

    values: dict
    objective: float
    n_runs: int
    records: dict | None = None


def _model_state_space(model, problem: TuningProblem) -> StateSpace:
    if isinstance(model, StateSpace):
        return model
    if hasattr(model, "imu_model"):
        model = model.imu_model()
    return build_state_space(as_imu_model(model, "run_losses", "model"), problem.dtype, problem.device)


def run_losses(problem: TuningProblem, model, ids, seed: int, losses=("nll",), backward: bool = False,
               start: float = 0.0, window: float | None = None, checkpoint: int | None = 100,
               collect: bool = False, threads: int | None = None) -> RunOutput:
    """Run the filter with `model` for replicates `ids` and accumulate `losses` from time `start` (s) on.

    model: a `LearnableModel` (its graph is rebuilt for every window), an `ImuModel`, or a `StateSpace`.
    backward: back-propagate the objective into the model's parameters (window by window, see the module
    docstring); otherwise nothing is recorded for autograd. window (s), checkpoint (samples): memory controls.
    collect: also return the per-epoch errors and covariances (for evaluation). threads: intra-op CPU threads,
    as in `torchins.monte_carlo` (None: 1 below `THREADED_BATCH` replicates: the matrices are tiny).
    """
    n = len(ids) if hasattr(ids, "__len__") else None
    if threads is None:
        threads = torch.get_num_threads() if (n or 0) >= THREADED_BATCH or problem.device.type != "cpu" else 1
    with intra_op_threads(threads):
        return _run_losses(problem, model, ids, seed, losses, backward, start, window, checkpoint, collect)


def _run_losses(problem, model, ids, seed, losses, backward, start, window, checkpoint, collect) -> RunOutput:
    losses = as_losses(losses)
    seed = check_seed(seed)
    ids = [int(i) for i in ids]
    if not ids:
        raise bad_input("run_losses", "ids", ids, "at least one replicate id")
    k_start = problem.epoch_of(start, "run_losses", "start")
    if window is not None and (isinstance(window, bool) or not isinstance(window, (int, float)) or window <= 0):
        raise bad_input("run_losses", "window", window, "None or a window length > 0 in s")
    if checkpoint is not None and (isinstance(checkpoint, bool) or not isinstance(checkpoint, int) or checkpoint < 0):
        raise bad_input("run_losses", "checkpoint", checkpoint, "None, 0 (off) or a number of samples per segment")
    W = problem.n_samples if window is None else max(1, int(round(window * problem.freq)))
    seg = checkpoint or 0
    B = len(ids)
    counts = problem.counts(losses, k_start)
    denom = torch.tensor([B * counts[x.name] for x in losses], dtype=problem.dtype, device=problem.device)
    wts = torch.tensor([x.weight / (x.scale or 1.0) for x in losses], dtype=problem.dtype, device=problem.device)
    grad = bool(backward) and hasattr(model, "imu_model")

    # the replicates' random inputs, exactly as in torchins.monte_carlo
    stream = problem.noise.open(ids, seed, problem.n_samples, problem.dtype, problem.device)
    err0 = initial_errors(seed, ids, problem.P0, problem.dtype, problem.device)
    p, v, R = perturbed_start(problem.p_ref[0], problem.v_ref[0], problem.R_ref[0], err0)
    plan, gnss = problem.plan, problem.gnss
    with torch.no_grad():
        H = StepModel(_model_state_space(model, problem), problem.dt, problem.g).ekf.measurement_matrix(plan.rows)
    records = {"k": [], "position_error": [], "orientation_error": [], "covariance": []} if collect else None
    recording = [True]  # False while backward() recomputes checkpointed segments (no second copy of records)
    zero = torch.zeros(len(losses), dtype=problem.dtype, device=problem.device)

    def epoch_terms(s: DenseState, k: int, innov_nll, acc: torch.Tensor) -> torch.Tensor:
        """acc (n_losses,) plus epoch k's loss terms (sums over replicates)."""
        if k < k_start:
            return acc
        is_out = k % problem.m_out == 0
        if not (is_out or innov_nll is not None):
            return acc
        ep = eo = Sig = nll = None
        if is_out:
            ep, eo, Sig = epoch_errors(problem, s, k)
            if records is not None and recording[0]:
                records["k"].append(k)
                records["position_error"].append(ep.detach())
                records["orientation_error"].append(eo.detach())
                records["covariance"].append(Sig.detach())
        terms = []
        for x in losses:
            if x.kind == "innovation":
                terms.append(innov_nll.sum() if innov_nll is not None else acc.new_zeros(()))
            elif not is_out or (x.where == "outage" and not problem.in_outage[k]):
                terms.append(acc.new_zeros(()))
            elif x.kind == "nll":
                if nll is None:
                    nll = gaussian_nll(torch.cat([ep, eo], -1), Sig).sum()
                terms.append(nll)
            else:
                e = eo if x.quantity == "orientation" else ep
                terms.append((e * e).sum())
        return acc + torch.stack(terms)

    def fix(sm_: StepModel, s: DenseState, e: int, noise: torch.Tensor, fix_lo: int):
        j = problem.fix_at[e]
        s, innov = update_dense(sm_, s, problem.y_true[j] + noise[:, j - fix_lo], H, problem.Rm, plan.rows)
        return s, (innov if e >= k_start else None)

    def run_span(sm_: StepModel | None, k0: int, k1: int, gyro_n, accel_n, gnss_n, fix_lo: int, _theta, *state):
        """Samples k0..k1-1 (epochs k0+1..k1) from `state`: the new state tensors and the loss sums (n_losses,).

        sm_ None (checkpointed segments): the constants are rebuilt from the model inside the segment, so that its
        recomputation during the backward pass has its own graph back to the parameters (`_theta`, the
        parameter vector, is an input only so that the segment's outputs require grad).
        """
        if sm_ is None:
            sm_ = StepModel(_model_state_space(model, problem), problem.dt, problem.g)
        s = DenseState(*state)
        acc = torch.zeros_like(zero)  # a fresh tensor: an autograd Function must not return a captured one
        for k in range(k0, k1):
            s = propagate_dense(sm_, s, problem.gyro[k] + gyro_n[:, k - k0], problem.accel[k] + accel_n[:, k - k0])
            innov = None
            if k + 1 in problem.fix_at:
                s, innov = fix(sm_, s, k + 1, gnss_n, fix_lo)
            acc = epoch_terms(s, k + 1, innov, acc)
        return (*s, acc)

    # windows: [0, k_start) burn-in without a graph, then windows of W samples (one graph each)
    windows = [(0, k_start, False)] if k_start > 0 else []
    a = k_start
    while a < problem.n_samples:
        windows.append((a, min(a + W, problem.n_samples), grad))
        a = windows[-1][1]
    epochs = plan.epochs
    totals = zero
    st = None
    for a, b, with_graph in windows:
        with torch.enable_grad() if with_graph else torch.no_grad():
            sm = StepModel(_model_state_space(model, problem), problem.dt, problem.g)  # a fresh graph per window
            if a == 0:
                st = sm.initial(p, v, R, problem.P0_t)
                if 0 in problem.fix_at:  # a fix at epoch 0 updates the prior before the first output
                    st, innov0 = fix(sm, st, 0, gnss.noise(seed, ids, plan.index[:1], problem.dtype,
                                                            problem.device), 0)
                    pending = epoch_terms(st, 0, innov0, zero)
                else:
                    pending = epoch_terms(st, 0, None, zero)
            else:
                st = DenseState(*(t.detach() for t in st))
                pending = zero
            step = seg if (with_graph and seg) else (b - a)
            for k0 in range(a, b, step):
                k1 = min(k0 + step, b)
                gn, an = stream.next(k1 - k0)
                lo, hi = np.searchsorted(epochs, [k0 + 1, k1 + 1])
                gnss_n = gnss.noise(seed, ids, plan.index[lo:hi], problem.dtype, problem.device)
                _check_rotation(problem, k0, k1, gn)
                if with_graph and seg:
                    out = _checkpoint(run_span, None, k0, k1, gn, an, gnss_n, int(lo), model.theta, *st,
                                      use_reentrant=True)
                else:
                    out = run_span(sm, k0, k1, gn, an, gnss_n, int(lo), None, *st)
                st = DenseState(*out[:5])
                pending = pending + out[5]
        if with_graph:
            obj = (wts * pending / denom).sum()
            if obj.requires_grad:
                recording[0] = False
                obj.backward()
                recording[0] = True
        totals = totals + pending.detach()
    vals = (totals / denom).tolist()
    values = {x.name: v for x, v in zip(losses, vals)}
    rec = None
    if records is not None:
        ks = np.asarray(records.pop("k"), dtype=np.int64)
        rec = {key: torch.stack(val, 1) if val else None for key, val in records.items()}
        rec["times"] = torch.as_tensor(problem.t[ks])
        rec["in_outage"] = torch.as_tensor(problem.in_outage[ks])
    return RunOutput(values=values, objective=objective_value(values, losses), n_runs=B, records=rec)


def _check_rotation(problem: TuningProblem, k0: int, k1: int, gn: torch.Tensor):
    """Refuse IMU samples whose rotation exceeds the range of the series exponential (one check per segment)."""
    w = (problem.gyro[k0:k1] + gn).abs().amax()
    if float(w) * problem.dt > MAX_ROTATION_PER_SAMPLE / 2:
        raise TorchinsError(f"run_losses: angular rate {float(w):.3g} rad/s between t = {problem.t[k0]:g} s and "
                            f"{problem.t[k1]:g} s: expected at most {MAX_ROTATION_PER_SAMPLE / 2 / problem.dt:.3g} "
                            "rad/s at this IMU rate")
