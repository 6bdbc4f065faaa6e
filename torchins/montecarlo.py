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
import os
import platform
import sys
import threading
import time
import warnings
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch

from . import so3
from .aiding import GNSS
from .conventions import initial_sensor_covariance
from .ekf import ErrorStateEKF
from .errors import TorchinsError, bad_input
from .filters import NativeChunkFilter, SharedGainFilter, TorchFilter
from .loop import INITIAL_ERROR_TAG, Recorder, initial_errors, perturbed_start, run_replicates
from .options import BACKENDS, RunOptions, as_options
from .problem import build_problem
from .results import MonteCarloResult
from .rng import check_seed
from .statespace import StateSpace, as_imu_model, build_state_space
from .threads import intra_op, policy

if TYPE_CHECKING:
    from .trajectory import Trajectory

__all__ = ["BACKENDS", "INITIAL_ERROR_TAG", "Progress", "RunOptions", "as_noise_source", "initial_errors",
           "intra_op_threads", "monte_carlo", "perturbed_start"]


def as_noise_source(truth: Any) -> Any:
    """A noise source (anything with `open(ids, seed, n_samples, dtype, device)`), or a model to sample."""
    if hasattr(truth, "open"):
        return truth
    model = as_imu_model(truth, "monte_carlo", "truth")
    from .noise import ModelNoise

    return ModelNoise(gyro=model.gyro, accel=model.accel)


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
    trajectory: Trajectory,
    *,
    truth: Any,
    filter_model: Any,
    aiding: Any = None,
    n_runs: int,
    seed: int,
    p0: Any = None,
    sensor_p0: Any = "stationary",
    gravity: float | None = None,
    output_rate: float = 1.0,
    options: RunOptions | dict | None = None,
    gnss: Any = None,
) -> MonteCarloResult:
    """Run `n_runs` replicates of the aided INS filter along `trajectory` and collect errors and covariances.

    Args:
        trajectory: the truth, a `torchins.Trajectory` (T samples; its rate is the IMU rate, Hz).
        truth: the IMU noise: a noise source (`torchins.noise`: `ModelNoise`, `StaticNoise`, a recording pool), or
            an `ImuModel` / (gyro, accel) pair of per-sample models to sample.
        filter_model: the filter's `ImuModel` (or (gyro, accel) pair, or a prebuilt `StateSpace` of S states).
        aiding: a `GNSS` receiver model (rate, noise, outages), any `torchins.aiding.Measurement`, or a list of them
            (each with its own plan; where several are due at one epoch they update the state one after the other,
            in list order). `gnss` is its former name, still accepted (deprecated).
        n_runs: number of replicates N.
        seed: non-negative int naming all random streams; replicate i's noise depends on (seed, i) only.
        p0: initial navigation uncertainty: `InitialError` (sigmas of position m, velocity m/s, attitude rad), a
            dict of those, or a (9, 9) covariance of [dp, dv, dtheta] (m^2, (m/s)^2, rad^2); defaults to
            `InitialError()`. Zero is allowed: every replicate then starts at the true navigation state and the
            filter knows it (P0 = 0). Not to be confused with `StateSpace.p0`, the sensor states' variances.
        sensor_p0: initial variances of the filter's S sensor-error states: "stationary" (the state space's own:
            AR1 stationary variance, RW one step), "zero" (AR1, RW states known to start at 0) or per-sensor
            values; see `torchins.conventions.check_sensor_rule`.
        gravity: gravity magnitude (m/s^2), default `torchins.imu.GRAVITY`.
        output_rate: output epochs per s (Hz; must divide the IMU rate; epoch 0 is an output).
        options: the execution policy, a `torchins.options.RunOptions` (or a dict of its fields): device, dtype,
            chunk_size, time_chunk, workers, threads, backend, compile, progress, divergence, first_run and
            shared_gain. Shared gain is the covariance-analysis mode (either backend): the covariance and the gains
            are those of one noise-free replicate linearised along the true trajectory, computed once per step and
            shared by every replicate, which then only propagates and corrects its own nominal state. Valid while the
            estimation errors stay small enough that the filter's Jacobians at the estimate equal those at the truth
            (the attitude error enters F through R [f]x): then NEES, coverage and errors match the full EKF within
            Monte-Carlo error (see the tests), at a fraction of the cost. All replicates report the same covariance.
        gnss: former name of `aiding` (deprecated).

    Returns:
        `MonteCarloResult` at the E output epochs: times (E,) s; position_error, velocity_error (N, E, 3) m, m/s
        (NED, estimate minus truth); orientation_error (N, E, 3) rad (Log(R_hat^T R)); covariance (N, E, 9, 9) of
        those errors; sensor_states, sensor_variances (N, E, S).

    Raises:
        TorchinsError: inconsistent inputs (the message names the argument), and, with divergence="raise", a
            replicate that diverges.

    Example:
        >>> from torchins import GNSS, ImuModel, WN
        >>> from torchins.generators import figure_eight
        >>> model = ImuModel(gyro=WN(1e-6), accel=WN(1e-4))
        >>> r = monte_carlo(figure_eight(duration=3.0, freq=100.0), truth=model, filter_model=model,
        ...                 aiding=GNSS(rate=1.0), n_runs=2, seed=0, options=RunOptions(backend="torch"))
        >>> tuple(r.position_error.shape)
        (2, 3, 3)
    """
    if gnss is not None:
        if aiding is not None:
            raise bad_input("monte_carlo", "gnss", gnss, "no value beside aiding (gnss is aiding's former name)")
        warnings.warn("monte_carlo: gnss= is deprecated, pass aiding=", DeprecationWarning, stacklevel=2)
        aiding = gnss
    if aiding is None:
        raise bad_input("monte_carlo", "aiding", None, "a GNSS(...) receiver model, a Measurement or a list of them")
    opt = as_options(options)
    n_runs = _count("n_runs", n_runs, 1)
    seed = check_seed(seed)
    dtype, device = opt.dtype, opt.device
    source = as_noise_source(truth)
    problem = build_problem(trajectory, aiding=aiding, p0=p0, gravity=gravity, output_rate=output_rate, dtype=dtype,
                            device=device)
    freq = problem.freq
    src_freq = getattr(source, "freq", None)
    if src_freq is not None and abs(float(src_freq) - freq) > 1e-9 * freq:
        raise bad_input("monte_carlo", "truth.freq", float(src_freq),
                        f"the trajectory's IMU rate {freq:g} Hz (noise recorded at another rate)")
    ss = filter_model if isinstance(filter_model, StateSpace) else build_state_space(
        as_imu_model(filter_model, "monte_carlo", "filter_model"), dtype, device)
    ss = initial_sensor_covariance(ss, sensor_p0)
    ekf = ErrorStateEKF(ss, problem.dt, problem.gravity)
    # compile: one worker thread unless told otherwise (compilation is per process, and one batch at a time keeps
    # the shapes static)
    workers = 1 if opt.compile and opt.workers is None else opt.workers

    ids_all = list(range(opt.first_run, opt.first_run + n_runs))
    if not opt.compile and _use_native(opt.backend, ss, problem):
        outs = _native_outputs(n_runs, len(problem.output_epochs), ss.n)  # batches write their rows in place
        filt = NativeChunkFilter(problem, ekf, opt.shared_gain, outs, opt.first_run)
    else:
        cls = SharedGainFilter if opt.shared_gain else TorchFilter
        filt = cls(problem, ekf, _compiled_step(ekf, device) if opt.compile else None)
    bar = Progress(n_runs, opt.progress, float(n_runs) * problem.K * ekf.n ** 2)
    parts = _run_all(problem, filt, source, seed, ids_all, opt, workers, bar)
    if filt.backend == "native":
        out = _native_results(problem, outs)
    else:
        out = {}
        for k in list(parts[0]):  # key by key, releasing the batches' arrays as they are joined (peak memory)
            out[k] = torch.cat([p.pop(k) for p in parts], 0) if len(parts) > 1 else parts[0].pop(k)

    (t0, t1), aids = problem.reference.span, problem.aiding
    single_gnss = len(aids) == 1 and isinstance(aids[0], GNSS)
    meta = dict(
        config=dict(
            trajectory=dict(name=str(getattr(trajectory, "name", "") or ""), n_samples=problem.trajectory_length,
                            freq=freq, t0=t0, t1=t1),
            truth=repr(truth), filter_model=repr(filter_model), state_labels=list(ss.labels),
            gnss=aids[0].config() if single_gnss else [_aiding_config(m) for m in aids],
            p0=problem.P0.tolist(), sensor_p0=ss.p0.tolist(), n_runs=n_runs, first_run=opt.first_run,
            output_rate=float(output_rate), gravity=problem.gravity,
            dtype=str(dtype).replace("torch.", ""), device=str(device),
            backend=filt.backend, shared_gain=opt.shared_gain, compile=opt.compile,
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


def intra_op_threads(n: int) -> intra_op:
    """Run the block with `n` intra-op CPU threads, restoring the setting after (`torchins.threads.intra_op`)."""
    return intra_op(_count("threads", n, 1), "monte_carlo")


def _run_all(problem, filt, source, seed: int, ids_all: list, opt: RunOptions, workers, bar: "Progress") -> list:
    """Outputs of every batch (torch filters; None for the native one, which writes them in place), in
    replicate order; batches run on `workers` threads."""
    cpu = problem.device.type == "cpu"
    if workers is None:
        workers = (os.cpu_count() or 1) if cpu else 1
    threads = policy(opt.threads, "monte_carlo")
    n = len(ids_all)
    size = min(opt.chunk_size, -(-n // workers))
    batches = [ids_all[i : i + size] for i in range(0, n, size)]
    done = [0.0] * len(batches)
    lock = threading.Lock()

    def one(j):
        with intra_op(threads):  # each worker thread sets its own count (torch keeps one per thread)
            return batch(j)

    def batch(j):
        ids = batches[j]

        def report(frac):
            with lock:
                done[j] = frac * len(ids)
                bar(sum(done))

        native = filt.backend == "native"
        rec = None if native else Recorder()

        def check(state, chunk):
            ok = filt.finite(state)
            if bool(ok.all()) or opt.divergence == "record":
                return
            b = int((~ok).nonzero()[0][0])
            if native:
                o = state.outs
                finite_at = lambda e: bool(np.isfinite(o["p"][b, e]).all() and np.isfinite(o["cov"][b, e]).all())  # noqa: E731
            else:
                finite_at = lambda e: rec.finite_at(b, e)  # noqa: E731
            _diverged(problem, ids[b], chunk.out_lo, chunk.out_hi, chunk.k_hi - 1, finite_at)

        run_replicates(problem, filt, ids, source, seed, time_chunk=opt.time_chunk, observers=() if native else (rec,),
                       check=check, report=report)
        return None if native else rec.result()

    with intra_op(threads):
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
