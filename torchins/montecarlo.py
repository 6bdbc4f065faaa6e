"""Monte-Carlo engine: noisy IMU + aiding through the filter, replicate by replicate batch, time by chunk.

`monte_carlo` builds the `torchins.problem.Problem` once, picks the filter (`torchins.filters`) and runs the
batches of replicates through the time loop of `torchins.loop`, on worker threads. Replicate i (ids first_run,
first_run + 1, ...) draws everything random from streams keyed by (seed, i): the truth IMU noise (from the noise
source), its initial estimation error and its measurement noise. Its outputs are therefore identical whatever
`chunk_size` (replicates per batch) and `time_chunk` (IMU samples per noise chunk) are; only B x time_chunk x 6
noise values are ever in memory.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import os
import platform
import sys
import threading
import time
from typing import Callable

import numpy as np
import torch

from . import so3
from .aiding import GNSS
from .conventions import initial_sensor_covariance
from .ekf import ErrorStateEKF
from .errors import TorchinsError, bad_input
from .filters import NativeChunkFilter, SharedGainFilter, TorchFilter
from .loop import INITIAL_ERROR_TAG, Recorder, initial_errors, perturbed_start, run_replicates
from .problem import build_problem
from .results import MonteCarloResult
from .rng import check_seed
from .statespace import StateSpace, as_imu_model, build_state_space

__all__ = ["BACKENDS", "INITIAL_ERROR_TAG", "Progress", "as_noise_source", "initial_errors", "intra_op_threads",
           "monte_carlo", "perturbed_start"]


def as_noise_source(truth):
    """A noise source (anything with `open(ids, seed, n_samples, dtype, device)`), or a model to sample."""
    if hasattr(truth, "open"):
        return truth
    model = as_imu_model(truth, "monte_carlo", "truth")
    from .noise import ModelNoise

    return ModelNoise(gyro=model.gyro, accel=model.accel)


def measurement_truth(rows, p_ref: torch.Tensor, v_ref: torch.Tensor) -> torch.Tensor:
    """Noise-free values (J, m) of measured components `rows` from true positions/velocities (J, 3)."""
    cols = {"pn": p_ref[:, 0], "pe": p_ref[:, 1], "pd": p_ref[:, 2], "vn": v_ref[:, 0], "ve": v_ref[:, 1],
            "vd": v_ref[:, 2], "alt": -p_ref[:, 2]}
    return torch.stack([cols[r] for r in rows], -1)


class Progress:
    """Minimal progress line on stderr: runs done, elapsed and remaining time."""

    def __init__(self, total_runs: int, enabled: bool | Callable | None, work: float):
        if enabled is None:
            enabled = work > 5e7 and sys.stderr.isatty()
        self.callback = enabled if callable(enabled) else None
        self.enabled = bool(enabled)
        self.total, self.t0 = total_runs, time.perf_counter()

    def __call__(self, done: float):
        if not self.enabled:
            return
        if self.callback is not None:
            self.callback(done, self.total)
            return
        el = time.perf_counter() - self.t0
        left = el * (self.total - done) / done if done > 0 else float("nan")
        sys.stderr.write(f"\rmonte_carlo: {100 * done / self.total:5.1f}% ({done:.0f}/{self.total} runs, "
                         f"{el:.0f} s elapsed, ~{left:.0f} s left)  ")
        if done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def monte_carlo(
    trajectory,
    truth,
    filter_model,
    gnss: GNSS,
    n_runs: int,
    seed: int,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float64,
    output_rate: float = 1.0,
    chunk_size: int = 256,
    p0=None,
    sensor_p0="stationary",
    gravity: float | None = None,
    time_chunk: int = 1000,
    first_run: int = 0,
    progress: bool | Callable | None = None,
    workers: int | None = None,
    threads: int | None = None,
    backend: str = "auto",
    shared_gain: bool = False,
    compile: bool = False,
    divergence: str = "raise",
) -> MonteCarloResult:
    """Run `n_runs` replicates of the INS/GNSS filter along `trajectory` and collect errors and covariances.

    trajectory: `torchins.Trajectory` (the truth; its rate is the IMU rate).
    truth: the IMU noise: a noise source (`torchins.noise`), or an `ImuModel` / (gyro, accel) pair to sample.
    filter_model: the filter's `ImuModel` (or (gyro, accel) pair, or a prebuilt `StateSpace`).
    gnss: `GNSS` receiver model (rate, noise, outages). seed: non-negative int naming all random streams.
    output_rate: output epochs per s (must divide the IMU rate; epoch 0 is an output).
    chunk_size: replicates per batch; time_chunk: IMU samples per noise chunk (memory, not results).
    p0: initial uncertainty: `InitialError` (sigmas of position m, velocity m/s, attitude rad), a dict of
        those, or a (9, 9) covariance of [dp, dv, dtheta]; defaults to `InitialError()`. Zero is allowed:
        every replicate then starts at the true navigation state and the filter knows it (P0 = 0).
    sensor_p0: initial variances of the filter's sensor-error states: "stationary" (the state space's own: AR1
        stationary variance, RW one step), "zero" (AR1, RW states known to start at 0) or per-sensor values;
        see `torchins.conventions.check_sensor_rule`.
    gravity: g (m/s^2), default `torchins.imu.GRAVITY`. first_run: id of the first replicate.
    progress: None (a stderr line on long interactive runs), True, False, or a callable(done_runs, total_runs).
    workers: batches stepped concurrently (threads) on the CPU; None: one per CPU core. Runs are split into at
        least that many batches (at most chunk_size each). Workers never wait for each other, unlike intra-op
        threads, whose per-operation synchronisation is costly on these tiny per-replicate matrices (and
        collapses when other processes share the cores).
    threads: intra-op threads per worker; None: 1 on the CPU (torch's setting on other devices). The global
        torch setting is restored on return.
    backend: "torch" (batched torch filter: any device and dtype, differentiable), "native" (the compiled CPU
        filter of `torchins.native`, float64; an error where it cannot run) or "auto" (native where it can run,
        else torch). Both give the same results up to rounding (about 1e-12 relative).
    shared_gain: covariance-analysis mode (either backend): the covariance and the gains are those of one
        noise-free replicate linearised along the true trajectory, computed once per step and shared by every
        replicate, which then only propagates and corrects its own nominal state. Valid while the estimation
        errors stay small enough that the filter's Jacobians at the estimate equal those at the truth (the
        attitude error enters F through R [f]x): then NEES, coverage and errors match the full EKF within
        Monte-Carlo error (see the tests), at a fraction of the cost. All replicates report the same covariance.
    compile: torch backend: step with `torch.compile`d propagation (fused kernels; on CUDA also captured as CUDA
        graphs, mode "reduce-overhead", so that launch overhead does not dominate). The first batch pays the
        compilation (about 10 s on a CPU); results equal the eager filter's to rounding. Batches then run one
        at a time unless `workers` says otherwise.

    divergence: "raise" (a TorchinsError naming the first replicate whose state or covariance turns
        non-finite, and when) or "record" (such replicates run on, their outputs non-finite from then on, for
        `torchins.divergence.detect` to find).

    Raises TorchinsError for inconsistent inputs and, with divergence="raise", when a replicate diverges.
    """
    n_runs = _count("n_runs", n_runs, 1)
    chunk_size = _count("chunk_size", chunk_size, 1)
    time_chunk = _count("time_chunk", time_chunk, 1)
    first_run = _count("first_run", first_run, 0)
    seed = check_seed(seed)
    device = torch.device(device)
    if dtype not in (torch.float64, torch.float32):
        raise bad_input("monte_carlo", "dtype", dtype, "torch.float64 or torch.float32")
    source = as_noise_source(truth)
    problem = build_problem(trajectory, aiding=gnss, p0=p0, gravity=gravity, output_rate=output_rate, dtype=dtype,
                            device=device)
    freq = problem.freq
    src_freq = getattr(source, "freq", None)
    if src_freq is not None and abs(float(src_freq) - freq) > 1e-9 * freq:
        raise bad_input("monte_carlo", "truth.freq", float(src_freq),
                        f"the trajectory's IMU rate {freq:g} Hz (noise recorded at another rate)")
    ss = filter_model if isinstance(filter_model, StateSpace) else build_state_space(
        as_imu_model(filter_model, "monte_carlo", "filter_model"), dtype, device)
    ss = initial_sensor_covariance(ss, sensor_p0)
    model_repr = repr(filter_model)
    ekf = ErrorStateEKF(ss, problem.dt, problem.gravity)
    if divergence not in ("raise", "record"):
        raise bad_input("monte_carlo", "divergence", divergence, "'raise' or 'record'")
    if backend not in BACKENDS:
        raise bad_input("monte_carlo", "backend", backend, " or ".join(repr(b) for b in BACKENDS))
    if compile and (backend == "native" or shared_gain):
        raise bad_input("monte_carlo", "compile", True, "backend 'torch' or 'auto' without shared_gain (the native "
                        "filter is compiled already)")
    if compile and workers is None:
        workers = 1  # one thread: compilation is per process, and one batch at a time keeps the shapes static

    ids_all = list(range(first_run, first_run + n_runs))
    E = len(problem.output_epochs)
    if not compile and _use_native(backend, ss, problem):
        outs = _native_outputs(n_runs, E, ss.n)  # every batch writes its rows in place: nothing to join
        filt = NativeChunkFilter(problem, ekf, shared_gain, outs, first_run)
    else:
        cls = SharedGainFilter if shared_gain else TorchFilter
        filt = cls(problem, ekf, _compiled_step(ekf, device) if compile else None)
    bar = Progress(n_runs, progress, float(n_runs) * problem.K * ekf.n ** 2)
    parts = _run_all(problem, filt, source, seed, ids_all, chunk_size, time_chunk, divergence, workers, threads,
                     bar)
    if filt.backend == "native":
        out = _native_results(problem, outs)
    else:
        out = {}
        for k in list(parts[0]):  # key by key, releasing the batches' arrays as they are joined (peak memory)
            out[k] = torch.cat([p.pop(k) for p in parts], 0) if len(parts) > 1 else parts[0].pop(k)

    t_all = (problem.reference.span, problem.n_samples)
    gnss_cfg = problem.aiding[0].config() if len(problem.aiding) == 1 and isinstance(problem.aiding[0], GNSS) \
        else [_aiding_config(m) for m in problem.aiding]
    meta = dict(
        config=dict(
            trajectory=dict(name=str(getattr(trajectory, "name", "") or ""), n_samples=t_all[1], freq=freq,
                            t0=float(t_all[0][0]), t1=float(t_all[0][1])),
            truth=repr(truth), filter_model=model_repr, state_labels=list(ss.labels), gnss=gnss_cfg,
            p0=problem.P0.tolist(), sensor_p0=ss.p0.tolist(), n_runs=n_runs, first_run=first_run,
            output_rate=float(output_rate), gravity=problem.gravity,
            dtype=str(dtype).replace("torch.", ""), device=str(device),
            backend=filt.backend, shared_gain=bool(shared_gain), compile=bool(compile),
        ),
        seed=seed,
        versions=_versions(),
    )
    return MonteCarloResult(
        times=torch.as_tensor(problem.output_times),
        run_ids=torch.tensor(ids_all, dtype=torch.int64),
        state_labels=tuple(ss.labels),
        metadata=meta,
        **out,
    )


def _aiding_config(m) -> dict:
    """What the metadata says about measurement `m`."""
    cfg = m.config() if hasattr(m, "config") else {}
    return dict(name=m.name, kind=type(m).__name__, rows=list(m.rows()), sigmas=list(m.sigmas()), **cfg)


BACKENDS = ("auto", "torch", "native")


def _compiled_step(ekf: ErrorStateEKF, device: torch.device) -> Callable:
    """`ekf.propagate` through `torch.compile`; on CUDA as CUDA graphs (each call starts a new graph step, as
    the state it returns is the next call's input)."""
    if device.type == "cuda":
        fn = torch.compile(ekf.propagate, mode="reduce-overhead", dynamic=False)

        def step(st, gyro, accel):
            torch.compiler.cudagraph_mark_step_begin()
            return fn(st, gyro, accel)

        return step
    return torch.compile(ekf.propagate, dynamic=False)


def _use_native(backend: str, ss: StateSpace, problem) -> bool:
    """Whether the compiled filter runs this request: `backend` "native" (an error says why where it cannot) or
    "auto" where it can (saying once on stderr when only the missing kernels prevent it)."""
    if backend == "torch":
        return False
    from .native.filter import why_not

    why = why_not(ss, problem.dtype, problem.device, problem.aiding)
    if why is None:
        return True
    if backend == "native":
        raise TorchinsError(f"monte_carlo: backend 'native' is unavailable: {why}")
    from . import native

    if why == native.unavailable():  # the request suits the kernels, but they are missing here
        native.note_fallback()
    return False


@contextlib.contextmanager
def intra_op_threads(n: int):
    """Run the block with `n` intra-op CPU threads (torch.set_num_threads), restoring the setting after."""
    before = torch.get_num_threads()
    torch.set_num_threads(_count("threads", n, 1))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run_all(problem, filt, source, seed: int, ids_all: list, chunk_size: int, time_chunk: int, divergence: str,
             workers, threads, bar: "Progress") -> list:
    """Outputs of every batch (torch filters; None for the native one, which writes them in place), in
    replicate order; batches run on `workers` threads."""
    cpu = problem.device.type == "cpu"
    if workers is None:
        workers = (os.cpu_count() or 1) if cpu else 1
    workers = _count("workers", workers, 1)
    threads = (1 if cpu else torch.get_num_threads()) if threads is None else _count("threads", threads, 1)
    n = len(ids_all)
    size = min(chunk_size, -(-n // workers))
    batches = [ids_all[i : i + size] for i in range(0, n, size)]
    done = [0.0] * len(batches)
    lock = threading.Lock()

    def one(j):
        ids = batches[j]

        def report(frac):
            with lock:
                done[j] = frac * len(ids)
                bar(sum(done))

        native = filt.backend == "native"
        rec = None if native else Recorder()

        def check(state, chunk):
            ok = filt.finite(state)
            if bool(ok.all()) or divergence == "record":
                return
            b = int((~ok).nonzero()[0][0])
            if native:
                o = state.outs
                finite_at = lambda e: bool(np.isfinite(o["p"][b, e]).all() and np.isfinite(o["cov"][b, e]).all())  # noqa: E731
            else:
                finite_at = lambda e: rec.finite_at(b, e)  # noqa: E731
            _diverged(problem, ids[b], chunk.out_lo, chunk.out_hi, chunk.k_hi - 1, finite_at)

        run_replicates(problem, filt, ids, source, seed, time_chunk=time_chunk, observers=() if native else (rec,),
                       check=check, report=report)
        return None if native else rec.result()

    with intra_op_threads(threads):
        if workers == 1 or len(batches) == 1:
            return [one(j) for j in range(len(batches))]
        with concurrent.futures.ThreadPoolExecutor(max_workers=min(workers, len(batches))) as pool:
            return list(pool.map(one, range(len(batches))))


def _count(name, v, lo):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise bad_input("monte_carlo", name, v, f"an integer >= {lo}")
    return int(v)


def _versions() -> dict:
    from . import __version__

    return dict(torchins=__version__, torch=torch.__version__, numpy=np.__version__, python=platform.python_version())


def _native_outputs(N: int, E: int, S: int) -> dict:
    """Kernel outputs (N, E, ...) float64: p, v (m, m/s NED), R (3, 3), x (S), cov (6, 6), var (S)."""
    return dict(p=np.empty((N, E, 3)), v=np.empty((N, E, 3)), R=np.empty((N, E, 3, 3)), x=np.empty((N, E, S)),
                cov=np.empty((N, E, 6, 6)), var=np.empty((N, E, S)))


def _native_results(problem, outs: dict) -> dict:
    """The result arrays of the recorder (each (N, E, ...)) from the kernel outputs, errors computed in place."""
    ep = torch.as_tensor(problem.output_epochs)
    ref = problem.reference
    t = {k: torch.from_numpy(a) for k, a in outs.items()}
    return dict(
        position_error=t["p"].sub_(ref.p[ep].cpu()),
        velocity_error=t["v"].sub_(ref.v[ep].cpu()),
        orientation_error=so3.log(t.pop("R").mT @ ref.R[ep].cpu()),
        covariance=t["cov"],
        sensor_states=t["x"],
        sensor_variances=t["var"],
    )


def _diverged(problem, run_id: int, n_done: int, n_recorded: int, k_end: int, finite_at: Callable) -> None:
    """Raise naming replicate `run_id`, found non-finite after epoch k_end, and the last output epoch where it was
    still finite: outputs n_done .. n_recorded - 1 of this chunk are examined with `finite_at(e)`."""
    t, out_epochs = problem.t, problem.output_epochs
    t_bad = t[min(k_end, len(t) - 1)]
    t_good = t[out_epochs[n_done - 1]] if n_done else t[0]
    for e in range(n_done, n_recorded):
        if not finite_at(e):
            t_bad = t[int(out_epochs[e])]
            break
        t_good = t[int(out_epochs[e])]
    raise TorchinsError(
        f"monte_carlo: replicate {run_id} diverged (non-finite state or covariance) between t = {t_good:.6g} s "
        f"and t = {t_bad:.6g} s: expected a filter model and GNSS setup that keep the covariance finite"
    )
