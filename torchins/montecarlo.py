"""Monte-Carlo engine: noisy IMU + GNSS through the batched EKF, replicate by replicate batch, time by chunk.

Replicate i (ids first_run, first_run + 1, ...) draws everything random from streams keyed by (seed, i):
the truth IMU noise (from the noise source), its initial estimation error and its GNSS noise. Its outputs are
therefore identical whatever `chunk_size` (replicates per batch) and `time_chunk` (IMU samples per noise
chunk) are; only B x time_chunk x 6 noise values are ever in memory.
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
from .aiding import GNSS, as_gnss, integer_ratio
from .ekf import ErrorStateEKF, FilterState, covariance_sqrt, initial_covariance, output_covariance
from .conventions import initial_sensor_covariance
from .errors import TorchinsError, bad_input
from .results import MonteCarloResult
from .rng import NormalStream, check_seed
from .statespace import StateSpace, as_imu_model, build_state_space

INITIAL_ERROR_TAG = "ekf/initial-error"


def as_noise_source(truth):
    """A noise source (anything with `open(ids, seed, n_samples, dtype, device)`), or a model to sample."""
    if hasattr(truth, "open"):
        return truth
    model = as_imu_model(truth, "monte_carlo", "truth")
    from .noise import ModelNoise

    return ModelNoise(gyro=model.gyro, accel=model.accel)


def initial_errors(seed: int, ids, P0: np.ndarray, dtype=torch.float64, device="cpu") -> torch.Tensor:
    """Initial estimation errors [dp, dv, dtheta] (B, 9) of replicates `ids`, drawn from N(0, P0) (9, 9)."""
    z = NormalStream(seed, INITIAL_ERROR_TAG, 9).initial(ids, dtype, device)
    L = torch.as_tensor(covariance_sqrt(P0), dtype=dtype, device=device)
    return z @ L.T


def perturbed_start(p, v, R, err: torch.Tensor):
    """Nominal start (B, ...) from true p (3,), v (3,), R (3, 3) and errors err (B, 9): p = p_hat + dp,
    v = v_hat + dv, R = R_hat Exp(dtheta)."""
    R_hat = R @ so3.exp(-err[:, 6:9])
    return p - err[:, 0:3], v - err[:, 3:6], R_hat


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
    from . import imu

    n_runs = _count("n_runs", n_runs, 1)
    chunk_size = _count("chunk_size", chunk_size, 1)
    time_chunk = _count("time_chunk", time_chunk, 1)
    first_run = _count("first_run", first_run, 0)
    seed = check_seed(seed)
    device = torch.device(device)
    if dtype not in (torch.float64, torch.float32):
        raise bad_input("monte_carlo", "dtype", dtype, "torch.float64 or torch.float32")
    gnss = as_gnss(gnss)
    g = float(imu.GRAVITY if gravity is None else gravity)
    source = as_noise_source(truth)

    freq, dt = float(trajectory.freq), float(trajectory.dt)
    src_freq = getattr(source, "freq", None)
    if src_freq is not None and abs(float(src_freq) - freq) > 1e-9 * freq:
        raise bad_input("monte_carlo", "truth.freq", float(src_freq),
                        f"the trajectory's IMU rate {freq:g} Hz (noise recorded at another rate)")
    ss = filter_model if isinstance(filter_model, StateSpace) else build_state_space(
        as_imu_model(filter_model, "monte_carlo", "filter_model"), dtype, device)
    ss = initial_sensor_covariance(ss, sensor_p0)
    model_repr = repr(filter_model)

    gyro, accel = imu.imu_from_trajectory(trajectory, g)
    p_ref, v_ref, R_ref = imu.reference_states(trajectory)
    gyro, accel, p_ref, v_ref, R_ref = (torch.as_tensor(a).to(dtype=dtype, device=device)
                                        for a in (gyro, accel, p_ref, v_ref, R_ref))
    t_all = np.asarray(torch.as_tensor(trajectory.t).detach().cpu(), dtype=np.float64)
    K = p_ref.shape[0]  # epochs 0..K-1; IMU sample k takes epoch k to k + 1
    t_ep = t_all[:K]
    m_out = integer_ratio("monte_carlo", "output_rate", output_rate, freq)
    out_epochs = np.arange(0, K, m_out)
    if not len(out_epochs):
        raise TorchinsError("monte_carlo: no output epoch: expected output_rate to give at least one epoch")
    plan = gnss.plan_times(t_ep, freq, span=(t_all[0], t_all[-1]))
    P0 = initial_covariance(p0)

    ekf = ErrorStateEKF(ss, dt, g)
    if divergence not in ("raise", "record"):
        raise bad_input("monte_carlo", "divergence", divergence, "'raise' or 'record'")
    if backend not in BACKENDS:
        raise bad_input("monte_carlo", "backend", backend, " or ".join(repr(b) for b in BACKENDS))
    if compile and (backend == "native" or shared_gain):
        raise bad_input("monte_carlo", "compile", True, "backend 'torch' or 'auto' without shared_gain (the native "
                        "filter is compiled already)")
    if compile and workers is None:
        workers = 1  # one thread: compilation is per process, and one batch at a time keeps the shapes static
    native = None if compile else _native_filter(backend, ss, dt, g, gnss, plan.rows, dtype, device)
    ctx = _Context(ekf=ekf, source=source, seed=seed, gyro=gyro, accel=accel, p_ref=p_ref, v_ref=v_ref,
                   R_ref=R_ref, t=t_ep, gnss=gnss, plan=plan, out_epochs=out_epochs, P0=P0, dtype=dtype,
                   device=device, time_chunk=time_chunk, native=native, shared_gain=bool(shared_gain),
                   first_run=first_run, divergence=divergence, step=_compiled_step(ekf, device) if compile else ekf.propagate)

    ids_all = list(range(first_run, first_run + n_runs))
    bar = Progress(n_runs, progress, float(n_runs) * K * ekf.n ** 2)
    if native is not None:  # every batch writes its rows of the outputs in place: nothing to join
        from .native.filter import as_c

        ctx.outs = _native_outputs(n_runs, len(out_epochs), native.S)
        ctx.native_y_true, ctx.native_imu = as_c(ctx.y_true), as_c(ctx.imu)  # (J, m), (K - 1, 6)
    parts = _run_all(ctx, ids_all, chunk_size, workers, threads, bar)
    if native is not None:
        out = _native_results(ctx, ctx.outs)
    else:
        out = {}
        for k in list(parts[0]):  # key by key, releasing the batches' arrays as they are joined (peak memory)
            out[k] = torch.cat([p.pop(k) for p in parts], 0) if len(parts) > 1 else parts[0].pop(k)

    meta = dict(
        config=dict(
            trajectory=dict(name=str(getattr(trajectory, "name", "") or ""), n_samples=int(len(t_all)), freq=freq,
                            t0=float(t_all[0]), t1=float(t_all[-1])),
            truth=repr(truth), filter_model=model_repr, state_labels=list(ss.labels), gnss=gnss.config(),
            p0=P0.tolist(), sensor_p0=ss.p0.tolist(), n_runs=n_runs, first_run=first_run, output_rate=float(output_rate), gravity=g,
            dtype=str(dtype).replace("torch.", ""), device=str(device),
            backend="native" if native is not None else "torch", shared_gain=bool(shared_gain), compile=bool(compile),
        ),
        seed=seed,
        versions=_versions(),
    )
    return MonteCarloResult(
        times=torch.as_tensor(t_ep[out_epochs]),
        run_ids=torch.tensor(ids_all, dtype=torch.int64),
        state_labels=tuple(ss.labels),
        metadata=meta,
        **out,
    )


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


def _native_filter(backend, ss, dt, g, gnss, rows, dtype, device):
    """The compiled filter when `backend` asks for it (or "auto" allows it), else None."""
    if backend == "torch":
        return None
    from .native.filter import NativeFilter, why_not

    if backend == "auto":
        why = why_not(ss, dtype, device, rows)
        if why is not None:
            from . import native

            if why == native.unavailable():  # the request suits the kernels, but they are missing here
                native.note_fallback()
            return None
    return NativeFilter(ss, dt, g, rows, gnss.sigmas(), dtype, device)  # raises, saying why, where it cannot run


@contextlib.contextmanager
def intra_op_threads(n: int):
    """Run the block with `n` intra-op CPU threads (torch.set_num_threads), restoring the setting after."""
    before = torch.get_num_threads()
    torch.set_num_threads(_count("threads", n, 1))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run_all(ctx: "_Context", ids_all: list, chunk_size: int, workers, threads, bar: "Progress") -> list:
    """Outputs of every batch, in replicate order; batches run on `workers` threads."""
    cpu = ctx.device.type == "cpu"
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
        def report(frac):
            with lock:
                done[j] = frac * len(batches[j])
                bar(sum(done))

        return _run_batch(ctx, batches[j], report)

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


class _Context:
    """Everything shared by the batches of one call (references on the target device, plans, the filter)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)
        plan, ekf = self.plan, self.ekf
        self.H = ekf.measurement_matrix(plan.rows)
        sig = torch.tensor(self.gnss.sigmas(), dtype=self.dtype, device=self.device)
        self.Rm = torch.diag(sig * sig)
        ep = torch.as_tensor(plan.epochs, device=self.device)
        self.y_true = measurement_truth(plan.rows, self.p_ref[ep], self.v_ref[ep])  # (J, m)
        self.fix_at = {int(k): j for j, k in enumerate(plan.epochs)}  # epoch -> fix number in the plan
        self.out_at = {int(k): e for e, k in enumerate(self.out_epochs)}
        self.P0_t = torch.as_tensor(self.P0, dtype=self.dtype, device=self.device)
        self.imu = torch.cat([self.gyro, self.accel], 1)  # (K - 1, 6) noise-free readings


def _record(ctx: _Context, st: FilterState, k: int, cov: FilterState | None = None) -> dict:
    """Outputs of one epoch k (each (B, ...)), errors against the reference state of epoch k; the covariance
    outputs from `cov` (one replicate's, for all) when given, else from `st`."""
    B = st.p.shape[0]
    cov = st if cov is None else cov
    return dict(
        position_error=st.p - ctx.p_ref[k],
        velocity_error=st.v - ctx.v_ref[k],
        orientation_error=so3.log(st.R.mT @ ctx.R_ref[k]),
        covariance=output_covariance(cov.nav_covariance()).expand(B, 6, 6),
        sensor_states=st.x.clone(),  # a copy: under CUDA graphs st.x is a buffer that the next step rewrites
        sensor_variances=cov.sensor_variances().expand(B, -1),
    )


class _FullFilter:
    """How `_run_batch` steps the torch filter: every replicate its own covariance and gains."""

    cov = None  # the covariance outputs come from each replicate's own state

    def __init__(self, ctx: _Context):
        self.ctx = ctx

    def start(self, p, v, R) -> FilterState:
        return self.ctx.ekf.initial(p, v, R, self.ctx.P0_t)

    def step(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor, k: int) -> FilterState:
        """IMU sample k - 1 (measured gyro, accel (B, 3)) takes epoch k - 1 to k."""
        return self.ctx.step(st, gyro, accel)

    def fix(self, st: FilterState, y: torch.Tensor, j: int) -> FilterState:
        """Fix number j of the plan, measured y (B, m)."""
        c = self.ctx
        return c.ekf.update(st, y, c.H, c.Rm, c.plan.rows)


class _SharedGain(_FullFilter):
    """The shared-gain mode of the torch filter (see `monte_carlo`): `cov`, one noise-free replicate started
    on the truth and fed noise-free fixes, runs the full filter; its gains correct every replicate's nominal
    state, and its covariance is every replicate's. The replicates' own covariance fields are never used."""

    def __init__(self, ctx: _Context):
        super().__init__(ctx)
        self.cov = ctx.ekf.initial(ctx.p_ref[:1], ctx.v_ref[:1], ctx.R_ref[:1], ctx.P0_t)

    def start(self, p, v, R) -> FilterState:
        # the replicates keep only their nominal states; the covariance fields are the reference's
        return self.cov._replace(p=p, v=v, R=R, x=self.ctx.ekf.ss.x0.expand(p.shape[0], self.ctx.ekf.S))

    def step(self, st: FilterState, gyro: torch.Tensor, accel: torch.Tensor, k: int) -> FilterState:
        imu = self.ctx.imu[k - 1 : k]
        self.cov = self.ctx.ekf.propagate(self.cov, imu[:, :3], imu[:, 3:])
        return self.ctx.ekf.propagate_nominal(st, gyro, accel)

    def fix(self, st: FilterState, y: torch.Tensor, j: int) -> FilterState:
        c, ekf = self.ctx, self.ctx.ekf
        self.cov, K = ekf.update_with_gain(self.cov, c.y_true[j : j + 1], c.H, c.Rm, c.plan.rows)
        return ekf.correct(st, K, y, c.plan.rows)


def _run_batch(ctx: _Context, ids: list, report: Callable) -> dict:
    """All epochs of replicates `ids`; returns the stacked outputs (B, E, ...) on the CPU."""
    if ctx.native is not None:
        return _run_batch_native(ctx, ids, report)
    n_samples = ctx.p_ref.shape[0] - 1
    stream = ctx.source.open(ids, ctx.seed, n_samples, ctx.dtype, ctx.device)
    err0 = initial_errors(ctx.seed, ids, ctx.P0, ctx.dtype, ctx.device)
    p, v, R = perturbed_start(ctx.p_ref[0], ctx.v_ref[0], ctx.R_ref[0], err0)
    mode = (_SharedGain if ctx.shared_gain else _FullFilter)(ctx)
    st = mode.start(p, v, R)
    records: list[dict] = []

    def fix(st, k, noise, j0):
        j = ctx.fix_at[k]
        return mode.fix(st, ctx.y_true[j] + noise[:, j - j0], j)

    def record(st, k):
        records.append(_record(ctx, st, k, mode.cov))

    # epoch 0 (a fix there updates the prior before the first output)
    if 0 in ctx.fix_at:
        st = fix(st, 0, ctx.gnss.noise(ctx.seed, ids, ctx.plan.index[:1], ctx.dtype, ctx.device), 0)
    if 0 in ctx.out_at:
        record(st, 0)
    epochs = ctx.plan.epochs
    for t0 in range(0, n_samples, ctx.time_chunk):
        Tc = min(ctx.time_chunk, n_samples - t0)
        gn, an = stream.next(Tc)
        # measured IMU samples (Tc, B, 6), time first so that each step reads one contiguous block
        meas = (torch.cat([gn, an], 2).transpose(0, 1) + ctx.imu[t0 : t0 + Tc, None]).contiguous()
        # fixes at epochs t0 + 1 .. t0 + Tc
        lo, hi = np.searchsorted(epochs, [t0 + 1, t0 + Tc + 1])
        noise = ctx.gnss.noise(ctx.seed, ids, ctx.plan.index[lo:hi], ctx.dtype, ctx.device)
        n_rec0 = len(records)
        for i in range(Tc):
            k = t0 + i + 1
            st = mode.step(st, meas[i, :, :3], meas[i, :, 3:], k)
            if k in ctx.fix_at:
                st = fix(st, k, noise, lo)
            if k in ctx.out_at:
                record(st, k)
        _check_finite(ctx, st, ids, records, n_rec0, t0 + Tc)
        report((t0 + Tc) / n_samples)
    return {key: torch.stack([r[key] for r in records], 1).cpu() for key in records[0]}


def _native_outputs(N: int, E: int, S: int) -> dict:
    """Kernel outputs (N, E, ...) float64: p, v (m, m/s NED), R (3, 3), x (S), cov (6, 6), var (S)."""
    return dict(p=np.empty((N, E, 3)), v=np.empty((N, E, 3)), R=np.empty((N, E, 3, 3)), x=np.empty((N, E, S)),
                cov=np.empty((N, E, 6, 6)), var=np.empty((N, E, S)))


def _native_results(ctx: _Context, outs: dict) -> dict:
    """The result arrays of `_record` (each (N, E, ...)) from the kernel outputs, errors computed in place."""
    ep = torch.as_tensor(ctx.out_epochs)
    t = {k: torch.from_numpy(a) for k, a in outs.items()}
    return dict(
        position_error=t["p"].sub_(ctx.p_ref[ep].cpu()),
        velocity_error=t["v"].sub_(ctx.v_ref[ep].cpu()),
        orientation_error=so3.log(t.pop("R").mT @ ctx.R_ref[ep].cpu()),
        covariance=t["cov"],
        sensor_states=t["x"],
        sensor_variances=t["var"],
    )


def _run_batch_native(ctx: _Context, ids: list, report: Callable) -> None:
    """`_run_batch` with the compiled filter: the same draws, the same epochs; writes rows ids of ctx.outs."""
    from .native.filter import as_c

    nf, B, K = ctx.native, len(ids), ctx.p_ref.shape[0]
    n_samples = K - 1
    f64 = torch.float64
    stream = ctx.source.open(ids, ctx.seed, n_samples, f64, "cpu")
    err0 = initial_errors(ctx.seed, ids, ctx.P0, f64, "cpu")
    p, v, R = perturbed_start(ctx.p_ref[0], ctx.v_ref[0], ctx.R_ref[0], err0)
    x0 = ctx.ekf.ss.x0.detach().to(f64).expand(B, nf.S)
    P0 = torch.block_diag(ctx.P0_t.detach(), torch.diag(ctx.ekf.ss.p0.detach()).to(f64)) if nf.S else ctx.P0_t
    state = nf.start(p, v, R, x0, P0)
    # shared-gain mode: the reference replicate starts on the truth and gets noise-free fixes
    ref = nf.start(ctx.p_ref[:1], ctx.v_ref[:1], ctx.R_ref[:1], x0[:1], P0) if ctx.shared_gain else None
    row0 = ids[0] - ctx.first_run  # batches are consecutive runs: their output rows are one block
    outs = {k: a[row0 : row0 + B] for k, a in ctx.outs.items()}
    epochs, out_epochs = ctx.plan.epochs, ctx.out_epochs

    def fixes(k_lo, k_hi, t0):
        """Fixes at epochs [k_lo, k_hi), as kernel steps relative to sample t0 (epoch t0 + 1 + step)."""
        lo, hi = np.searchsorted(epochs, [k_lo, k_hi])
        noise = ctx.gnss.noise(ctx.seed, ids, ctx.plan.index[lo:hi], f64, "cpu")
        step = np.asarray(epochs[lo:hi], dtype=np.int64) - t0 - 1
        return as_c(step, np.int64), ctx.native_y_true[lo:hi], as_c(noise)

    def outputs(k_lo, k_hi, t0):
        lo, hi = np.searchsorted(out_epochs, [k_lo, k_hi])
        return as_c(np.asarray(out_epochs[lo:hi], dtype=np.int64) - t0 - 1, np.int64), int(lo)

    # epoch 0 (a fix there updates the prior before the first output)
    fs, yt, yn = fixes(0, 1, 0)
    os_, e0 = outputs(0, 1, 0)
    no_imu = np.zeros((0, 6))
    nf.run(state, B, None, no_imu, fs, yt, yn, os_, e0, outs, ref)
    n_done = len(os_)  # output epochs recorded so far
    for t0 in range(0, n_samples, ctx.time_chunk):
        Tc = min(ctx.time_chunk, n_samples - t0)
        noise = stream.next(Tc)  # gyro, accel (B, Tc, 3), read in place by the kernel
        fs, yt, yn = fixes(t0 + 1, t0 + Tc + 1, t0)
        os_, e0 = outputs(t0 + 1, t0 + Tc + 1, t0)
        nf.run(state, B, noise, ctx.native_imu[t0 : t0 + Tc], fs, yt, yn, os_, e0, outs, ref)
        ok = nf.finite(state, B)
        if not ok.all():
            b = int((~ok).nonzero()[0][0])
            _diverged(ctx, ids[b], n_done, e0 + len(os_), t0 + Tc,
                      lambda e: bool(np.isfinite(outs["p"][b, e]).all() and np.isfinite(outs["cov"][b, e]).all()))
        n_done = e0 + len(os_)
        report((t0 + Tc) / n_samples)


def _check_finite(ctx: _Context, st: FilterState, ids, records, n_rec0: int, k_end: int) -> None:
    """Raise naming the first replicate whose state or covariance is no longer finite (one sync per chunk)."""
    ok = st.finite()
    if bool(ok.all()):
        return
    b = int((~ok).nonzero()[0])

    def finite_at(r):
        vals = torch.cat([records[r][key][b].flatten() for key in ("position_error", "covariance")])
        return bool(torch.isfinite(vals).all())

    _diverged(ctx, ids[b], n_rec0, len(records), k_end, finite_at)


def _diverged(ctx: _Context, run_id: int, n_done: int, n_recorded: int, k_end: int, finite_at: Callable) -> None:
    """Raise naming replicate `run_id`, found non-finite after epoch k_end, and the last output epoch where it was
    still finite: outputs n_done .. n_recorded - 1 of this chunk are examined with `finite_at(e)`. Nothing
    when divergence is recorded rather than raised."""
    if ctx.divergence == "record":
        return
    t_bad = ctx.t[min(k_end, len(ctx.t) - 1)]
    t_good = ctx.t[ctx.out_epochs[n_done - 1]] if n_done else ctx.t[0]
    for e in range(n_done, n_recorded):
        if not finite_at(e):
            t_bad = ctx.t[int(ctx.out_epochs[e])]
            break
        t_good = ctx.t[int(ctx.out_epochs[e])]
    raise TorchinsError(
        f"monte_carlo: replicate {run_id} diverged (non-finite state or covariance) between t = {t_good:.6g} s "
        f"and t = {t_bad:.6g} s: expected a filter model and GNSS setup that keep the covariance finite"
    )
