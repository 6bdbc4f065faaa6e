"""Differentiable batched INS/GNSS filter runs and their losses (experimental).

`run_losses(problem, model, ids, seed, losses)` steps the error-state EKF of `torchins.ekf` (the filter of
`torchins.monte_carlo`) over a flight for replicates `ids`, with the same random streams as `torchins.monte_carlo`
(so its errors and covariances equal those of `monte_carlo` with the same seed, replicates and `p0`), and a
`torchins.tuning.losses.LossObserver` accumulates the losses (nll, mse, innovation: see that module).

Memory on long flights:

- `start` (s): the flight up to `start` runs without a graph (burn-in); losses count from `start` on;
- `window` (s): truncated back-propagation: the filter state is detached every `window` seconds and each
  window's share of the objective is back-propagated at once (the gradient ignores the dependence of a
  window's initial state on the parameters); None: one window, the exact gradient;
- `checkpoint` (samples): inside a window, every `checkpoint` samples form one `torch.utils.checkpoint`
  segment: only the filter state at segment boundaries is kept and each segment is recomputed during the
  backward pass (memory ~ (window / checkpoint) states + one segment's graph, for ~1.3x the compute).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

from .. import imu
from ..aiding import as_gnss
from ..ekf import ErrorStateEKF, FilterState, initial_covariance
from ..errors import bad_input
from ..montecarlo import as_noise_source, initial_errors, intra_op_threads, measurement_truth, perturbed_start
from ..rng import check_seed
from ..statespace import StateSpace, as_imu_model, build_state_space
from .losses import LossObserver, as_losses, objective_value

THREADED_BATCH = 128
"""Below this many replicates `run_losses` uses one intra-op thread (tiny per-replicate matrices)."""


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
            raise bad_input("TuningProblem", "output_rate", output_rate,
                            f"a rate dividing the IMU rate {self.freq:g} Hz")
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


def _filter(model, problem: TuningProblem) -> ErrorStateEKF:
    """The filter of `model` (a `LearnableModel`: its graph back to the parameters is built anew each call)."""
    if isinstance(model, StateSpace):
        ss = model
    else:
        if hasattr(model, "imu_model"):
            model = model.imu_model()
        ss = build_state_space(as_imu_model(model, "run_losses", "model"), problem.dtype, problem.device)
    return ErrorStateEKF(ss, problem.dt, problem.g)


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
    plan, gnss = problem.plan, problem.gnss
    observer = LossObserver(losses, problem.p_ref, problem.R_ref, problem.out_epochs, problem.in_outage, k_start,
                            collect)
    counts = observer.counts([plan.epochs])
    denom = torch.tensor([B * counts[x.name] for x in losses], dtype=problem.dtype, device=problem.device)
    wts = torch.tensor([x.weight / (x.scale or 1.0) for x in losses], dtype=problem.dtype, device=problem.device)
    grad = bool(backward) and hasattr(model, "imu_model")

    # the replicates' random inputs, exactly as in torchins.monte_carlo
    stream = problem.noise.open(ids, seed, problem.n_samples, problem.dtype, problem.device)
    err0 = initial_errors(seed, ids, problem.P0, problem.dtype, problem.device)
    p, v, R = perturbed_start(problem.p_ref[0], problem.v_ref[0], problem.R_ref[0], err0)
    with torch.no_grad():
        H = _filter(model, problem).measurement_matrix(plan.rows)

    def fix(ekf: ErrorStateEKF, st: FilterState, k: int, noise: torch.Tensor, fix_lo: int) -> FilterState:
        j = problem.fix_at[k]
        y = problem.y_true[j] + noise[:, j - fix_lo]
        if k >= k_start:
            Pp = H[:, :9] @ st.nav_covariance()
            observer.fix(ekf, 0, k, y - ekf.predict_measurement(st, plan.rows), Pp @ H[:, :9].T + problem.Rm)
        return ekf.update(st, y, H, problem.Rm, plan.rows)

    def run_span(ekf: ErrorStateEKF | None, k0: int, k1: int, gyro_n, accel_n, gnss_n, fix_lo: int, _theta, *state):
        """Samples k0..k1-1 (epochs k0+1..k1) from `state`: the new state tensors and the loss sums (n_losses,).

        ekf None (checkpointed segments): the filter is rebuilt from the model inside the segment, so that its
        recomputation during the backward pass has its own graph back to the parameters (`_theta`, the
        parameter vector, is an input only so that the segment's outputs require grad).
        """
        if ekf is None:
            ekf = _filter(model, problem)
        st = FilterState(*state)
        observer.reset()  # a fresh tensor: an autograd Function must not return a captured one
        # measured IMU samples (k1 - k0, B, 3), time first
        gyro = problem.gyro[k0:k1, None] + gyro_n.transpose(0, 1)
        accel = problem.accel[k0:k1, None] + accel_n.transpose(0, 1)
        for k in range(k0, k1):
            st = ekf.propagate(st, gyro[k - k0], accel[k - k0])
            if k + 1 in problem.fix_at:
                st = fix(ekf, st, k + 1, gnss_n, fix_lo)
            observer.output(ekf, st, k + 1)
        return (*st, observer.acc)

    # windows: [0, k_start) burn-in without a graph, then windows of W samples (one graph each)
    windows = [(0, k_start, False)] if k_start > 0 else []
    a = k_start
    while a < problem.n_samples:
        windows.append((a, min(a + W, problem.n_samples), grad))
        a = windows[-1][1]
    epochs = plan.epochs
    totals = observer.reset()
    st = None
    for a, b, with_graph in windows:
        with torch.enable_grad() if with_graph else torch.no_grad():
            ekf = _filter(model, problem)  # a fresh graph per window
            pending = observer.reset()
            if a == 0:
                st = ekf.initial(p, v, R, problem.P0_t)
                if 0 in problem.fix_at:  # a fix at epoch 0 updates the prior before the first output
                    st = fix(ekf, st, 0, gnss.noise(seed, ids, plan.index[:1], problem.dtype, problem.device), 0)
                observer.output(ekf, st, 0)
                pending = observer.acc
            else:
                st = FilterState(*(t.detach() for t in st))
            step = seg if (with_graph and seg) else (b - a)
            for k0 in range(a, b, step):
                k1 = min(k0 + step, b)
                gn, an = stream.next(k1 - k0)
                lo, hi = np.searchsorted(epochs, [k0 + 1, k1 + 1])
                gnss_n = gnss.noise(seed, ids, plan.index[lo:hi], problem.dtype, problem.device)
                if with_graph and seg:
                    out = _checkpoint(run_span, None, k0, k1, gn, an, gnss_n, int(lo), model.theta, *st,
                                      use_reentrant=True)
                else:
                    out = run_span(ekf, k0, k1, gn, an, gnss_n, int(lo), None, *st)
                st = FilterState(*out[:-1])
                pending = pending + out[-1]
        if with_graph:
            obj = (wts * pending / denom).sum()
            if obj.requires_grad:
                observer.recording = False  # backward() recomputes the checkpointed segments
                obj.backward()
                observer.recording = True
        totals = totals + pending.detach()
    vals = (totals / denom).tolist()
    values = {x.name: v for x, v in zip(losses, vals)}
    return RunOutput(values=values, objective=objective_value(values, losses), n_runs=B,
                     records=observer.stacked_records(problem.t))
