"""Differentiable batched INS/GNSS filter runs and their losses (experimental).

`run_losses(problem, model, ids, seed, losses)` runs replicates `ids` of a `torchins.problem.Problem` through the
time loop of `torchins.monte_carlo` (`torchins.loop` chunks, the torch filter of `torchins.filters`), so its errors
and covariances equal those of `monte_carlo` with the same seed, replicates and `p0`; a
`torchins.tuning.losses.LossObserver` watching the filter accumulates the losses (nll, mse, innovation: see that
module), and the objective is back-propagated into the filter model's parameters.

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

__all__ = ["RunOutput", "THREADED_BATCH", "TIME_CHUNK", "TuningProblem", "run_losses"]

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

from ..ekf import ErrorStateEKF, FilterState
from ..errors import bad_input
from ..filters import TorchFilter
from ..loop import initial_errors, make_chunk, perturbed_start
from ..montecarlo import as_noise_source
from ..problem import Problem, build_problem
from ..rng import check_seed
from ..statespace import StateSpace, as_imu_model, build_state_space
from ..threads import current, intra_op
from .losses import LossObserver, as_losses, objective_value

THREADED_BATCH = 128
"""Below this many replicates `run_losses` uses one intra-op thread (tiny per-replicate matrices)."""
TIME_CHUNK = 1000
"""IMU samples per chunk of the time loop outside checkpointed segments (memory only: results do not change)."""


class TuningProblem:
    """A flight with its aiding (a `torchins.problem.Problem`) and the truth noise of its replicates (experimental).

    trajectory: the truth (`Trajectory`, its rate is the IMU rate); gnss: the aiding, a `GNSS` (rate, noise,
    outages) or a list of `torchins.aiding.Measurement`s; noise: a noise source (`torchins.noise`, e.g.
    `StaticNoise`, a recording pool) or an `ImuModel` to sample; p0: initial uncertainty (`InitialError`, dict or
    (9, 9)); output_rate: output epochs per s (the epochs of the nll and mse losses); gravity (m/s^2); dtype,
    device. `problem` is the `Problem`, `noise` the noise source.
    """

    def __init__(self, trajectory, gnss, noise, p0=None, output_rate: float = 1.0, gravity: float | None = None,
                 dtype: torch.dtype = torch.float64, device="cpu"):
        self.problem: Problem = build_problem(trajectory, aiding=gnss, p0=p0, gravity=gravity,
                                              output_rate=output_rate, dtype=dtype, device=device,
                                              where="TuningProblem")
        self.noise = as_noise_source(noise)
        freq = self.problem.freq
        src_freq = getattr(self.noise, "freq", None)
        if src_freq is not None and abs(float(src_freq) - freq) > 1e-9 * freq:
            raise bad_input("TuningProblem", "noise.freq", float(src_freq), f"the trajectory's rate {freq:g} Hz")

    @property
    def n_samples(self) -> int:
        """Number of IMU samples (propagation steps) of the flight."""
        return self.problem.n_steps

    def epoch_of(self, t: float, where: str, field: str) -> int:
        """First epoch at or after time t (s)."""
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise bad_input(where, field, t, "a time in s")
        pb = self.problem
        k = int(np.searchsorted(pb.t, float(t) - 1e-9 * pb.dt))
        if k >= pb.K - 1:
            raise bad_input(where, field, t, f"a time before the flight's last epoch t = {pb.t[-1]:g} s")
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


def _filter(model, problem: Problem) -> TorchFilter:
    """The torch filter of `model` on `problem` (a `LearnableModel`: its graph back to the parameters is built
    anew each call)."""
    if isinstance(model, StateSpace):
        ss = model
    else:
        if hasattr(model, "imu_model"):
            model = model.imu_model()
        ss = build_state_space(as_imu_model(model, "run_losses", "model"), problem.dtype, problem.device)
    return TorchFilter(problem, ErrorStateEKF(ss, problem.dt, problem.gravity))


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
        threads = current() if (n or 0) >= THREADED_BATCH or problem.problem.device.type != "cpu" else None
    with intra_op(threads, "run_losses"):
        return _run_losses(problem, model, ids, seed, losses, backward, start, window, checkpoint, collect)


def _run_losses(tp, model, ids, seed, losses, backward, start, window, checkpoint, collect) -> RunOutput:
    losses = as_losses(losses)
    seed = check_seed(seed)
    ids = [int(i) for i in ids]
    if not ids:
        raise bad_input("run_losses", "ids", ids, "at least one replicate id")
    k_start = tp.epoch_of(start, "run_losses", "start")
    if window is not None and (isinstance(window, bool) or not isinstance(window, (int, float)) or window <= 0):
        raise bad_input("run_losses", "window", window, "None or a window length > 0 in s")
    if checkpoint is not None and (isinstance(checkpoint, bool) or not isinstance(checkpoint, int) or checkpoint < 0):
        raise bad_input("run_losses", "checkpoint", checkpoint, "None, 0 (off) or a number of samples per segment")
    pb = tp.problem
    n = pb.n_steps
    W = n if window is None else max(1, int(round(window * pb.freq)))
    seg = checkpoint or 0
    B = len(ids)
    ref = pb.reference
    observer = LossObserver(losses, ref.p, ref.R, pb.output_epochs, pb.in_outage, k_start, collect)
    counts = observer.counts([plan.epochs for plan in pb.plans])
    denom = torch.tensor([B * counts[x.name] for x in losses], dtype=pb.dtype, device=pb.device)
    wts = torch.tensor([x.weight / (x.scale or 1.0) for x in losses], dtype=pb.dtype, device=pb.device)
    grad = bool(backward) and hasattr(model, "imu_model")
    observers = (observer,)

    def run_span(filt: TorchFilter | None, chunk, _theta, *state):
        """One chunk of the time loop from `state`: the new state tensors and the loss sums (n_losses,).

        filt None (checkpointed segments): the filter is rebuilt from the model inside the segment, so that its
        recomputation during the backward pass has its own graph back to the parameters (`_theta`, the
        parameter vector, is an input only so that the segment's outputs require grad).
        """
        if filt is None:
            filt = _filter(model, pb)
        observer.reset()  # a fresh tensor: an autograd Function must not return a captured one
        return (*filt.advance(FilterState(*state), chunk, observers), observer.acc)

    # the replicates' random inputs are those of torchins.monte_carlo: the same streams, the same time loop
    stream = tp.noise.open(ids, seed, n, pb.dtype, pb.device)
    start_state = perturbed_start(ref.p[0], ref.v[0], ref.R[0], initial_errors(seed, ids, pb.P0, pb.dtype, pb.device))
    # windows: [0, k_start) burn-in without a graph, then windows of W samples (one graph each)
    windows = [(0, k_start, False)] if k_start > 0 else []
    a = k_start
    while a < n:
        windows.append((a, min(a + W, n), grad))
        a = windows[-1][1]
    totals = observer.reset()
    st = None
    for a, b, with_graph in windows:
        with torch.enable_grad() if with_graph else torch.no_grad():
            filt = _filter(model, pb)  # a fresh graph per window
            if a == 0:  # epoch 0 alone: a fix there updates the prior before the first output
                st = filt.start(*start_state, ids)
                observer.reset()
                st = filt.advance(st, make_chunk(pb, ids, seed, 0, 0, None, k_lo=0), observers)
                pending = observer.acc
            else:
                st = FilterState(*(t.detach() for t in st))
                pending = observer.reset()
            step = seg if (with_graph and seg) else TIME_CHUNK
            for t0 in range(a, b, step):
                T = min(step, b - t0)
                chunk = make_chunk(pb, ids, seed, t0, T, stream.next(T))
                if with_graph and seg:
                    out = _checkpoint(run_span, None, chunk, model.theta, *st, use_reentrant=True)
                else:
                    out = run_span(filt, chunk, None, *st)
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
                     records=observer.stacked_records(pb.t))
