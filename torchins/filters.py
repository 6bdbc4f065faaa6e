"""The filters of the time loop (`torchins.loop`), behind one protocol.

A filter holds the constants of one (problem, filter model) pair and is a pure function of an opaque state:

    start(p, v, R, ids) -> state             the nominal start of B replicates `ids` (p (B, 3) m, v (B, 3) m/s,
                                             R (B, 3, 3)), with the problem's P0 and the model's sensor law
    advance(state, chunk, observers) -> state   all the samples and events of one `loop.Chunk`
    finite(state) -> (B,) bool               whether each replicate's state and covariance are finite

The torch filters implement `advance` with three more steps, which the loop's observers see the results of:

    step(state, gyro, accel, k)              IMU sample k - 1 (measured, (B, 3) each) takes epoch k - 1 to k
    update(state, i, y, k, observers)        measurement i of the problem, measured y (B, m), at epoch k
    outputs(state, k)                        the result arrays (B, ...) at epoch k (errors against the reference)

Implementations: `TorchFilter` (every replicate its own covariance and gains; any device and dtype,
differentiable), `SharedGainFilter` (the covariance and gains of one noise-free replicate shared by all) and
`NativeChunkFilter` (the compiled CPU filter of `torchins.native`, which runs whole chunks itself, either mode).

Measurement updates: a measurement with a constant Jacobian uses H (m, n) (zero sensor columns), the same GEMMs
for every replicate; any other uses its batched H (B, m, 9) at each replicate's nominal state, padded to n. In
shared-gain mode the gain comes from the reference replicate (H at its state) while each replicate's innovation
uses its own prediction h. Several measurements due at one epoch are applied one after the other, in order.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from . import so3
from .ekf import ErrorStateEKF, FilterState, output_covariance
from .errors import TorchinsError
from .problem import Problem

__all__ = ["NativeChunkFilter", "SharedGainFilter", "SharedState", "TorchFilter", "NativeState"]


class TorchFilter:
    """The batched torch filter (`torchins.ekf.ErrorStateEKF`): every replicate its own covariance and gains.
    `propagate`: the propagation step (default `ekf.propagate`; e.g. a compiled one)."""

    backend = "torch"

    def __init__(self, problem: Problem, ekf: ErrorStateEKF, propagate=None):
        self.problem, self.ekf = problem, ekf
        self.propagate = ekf.propagate if propagate is None else propagate
        self.P0 = torch.as_tensor(problem.P0, dtype=problem.dtype, device=problem.device)
        # constant Jacobians padded with zero sensor columns: H (m, n)
        self.H = tuple(None if H is None else torch.nn.functional.pad(H, (0, ekf.S)) for H in problem.jacobians)

    # --- the protocol ---------------------------------------------------------------------------------
    def start(self, p, v, R, ids=None):
        return self.ekf.initial(p, v, R, self.P0)

    def finite(self, state) -> torch.Tensor:
        return state.finite()

    def advance(self, state, chunk, observers=()):
        """Steps i = -1 .. T - 1 of the chunk: i >= 0 propagates sample t0 + i to epoch k = t0 + i + 1 (i = -1:
        epoch t0 itself, before any sample); then the fixes due at k, in measurement order; then the output."""
        due = chunk.due()
        outs = {int(k): e for e, k in enumerate(self.problem.output_epochs[chunk.out_lo : chunk.out_hi].tolist(),
                                                chunk.out_lo)}
        meas = None
        if chunk.T:
            gn, an = chunk.imu_noise
            # measured IMU samples (T, B, 6), time first so that each step reads one contiguous block
            imu = self.problem.imu[chunk.t0 : chunk.t0 + chunk.T, None]
            meas = (torch.cat([gn, an], 2).transpose(0, 1) + imu).contiguous()
        # the samples between two events (a fix or an output) propagate in one call
        t0, done = chunk.t0, 0
        for k in sorted(k for k in set(due) | set(outs) if chunk.k_lo <= k <= t0 + chunk.T):
            if k > t0 + done:
                state = self.steps(state, meas[done : k - t0], t0 + done)
                done = k - t0
            for mi, jj in due.get(k, ()):
                f = chunk.fixes[mi]
                state = self.update(state, mi, f.truth[jj] + f.noise[:, jj], k, observers, f.first + jj)
            if k in outs:
                for ob in observers:
                    ob.output(self, state, k, outs[k])
        if done < chunk.T:
            state = self.steps(state, meas[done:], t0 + done)
        return state

    # --- the steps ------------------------------------------------------------------------------------
    def step(self, state, gyro: torch.Tensor, accel: torch.Tensor, k: int):
        return self.propagate(state, gyro, accel)

    def steps(self, state, meas: torch.Tensor, k0: int):
        """Measured IMU samples meas (T, B, 6) = samples k0 .. k0 + T - 1, taking epoch k0 to k0 + T: in one
        `ErrorStateEKF.propagate_many` (batched over time where that pays), or sample by sample through a
        custom propagation (e.g. a compiled one)."""
        if self.propagate == self.ekf.propagate:
            return self.ekf.propagate_many(state, meas[:, :, :3], meas[:, :, 3:])
        for i in range(meas.shape[0]):
            state = self.step(state, meas[i, :, :3], meas[i, :, 3:], k0 + i + 1)
        return state

    def prediction(self, i: int, st: FilterState) -> tuple:
        """Measurement i's prediction h (B, m) at the nominal states of `st` and H: (m, n) when constant, else
        (B, m, n)."""
        return self.ekf.predict(st, self.problem.aiding[i], self.H[i])

    def update(self, state, i: int, y: torch.Tensor, k: int, observers=(), j: int | None = None):
        """Measurement i with measured y (B, m) at epoch k (fix number j in its plan)."""
        state, _, Sm, innov = self.ekf.update(state, self.problem.aiding[i], y, self.problem.noise_covariances[i],
                                              self.H[i])
        for ob in observers:
            ob.fix(self, i, k, innov, Sm)
        return state

    def outputs(self, state, k: int, cov: FilterState | None = None) -> dict:
        """Outputs (each (B, ...)) at epoch k, errors against the reference state of epoch k; the covariance
        outputs from `cov` (one replicate's, for all) when given, else from `state`."""
        ref = self.problem.reference
        B = state.p.shape[0]
        cov = state if cov is None else cov
        return dict(
            position_error=state.p - ref.p[k],
            velocity_error=state.v - ref.v[k],
            orientation_error=so3.log(state.R.mT @ ref.R[k]),
            covariance=output_covariance(cov.nav_covariance()).expand(B, 6, 6),
            sensor_states=state.x.clone(),  # a copy: under CUDA graphs x is a buffer that the next step rewrites
            sensor_variances=cov.sensor_variances().expand(B, -1),
        )


class SharedState(NamedTuple):
    """State of the shared-gain filter: the replicates' nominal states `st` (B; its covariance fields are the
    reference's at the start, never used) and the reference replicate `ref` (1), which runs the full filter."""

    st: FilterState
    ref: FilterState


class SharedGainFilter(TorchFilter):
    """Covariance-analysis mode (see `torchins.monte_carlo`'s shared_gain): one noise-free replicate started on
    the truth and fed noise-free fixes runs the full filter; its gains correct every replicate's nominal state
    and its covariance is every replicate's."""

    def start(self, p, v, R, ids=None):
        ref = self.problem.reference
        cov = self.ekf.initial(ref.p[:1], ref.v[:1], ref.R[:1], self.P0)
        # the replicates keep only their nominal states; the covariance fields are the reference's
        st = cov._replace(p=p, v=v, R=R, x=self.ekf.ss.x0.expand(p.shape[0], self.ekf.S))
        return SharedState(st, cov)

    def finite(self, state) -> torch.Tensor:
        return state.st.finite()

    def step(self, state, gyro, accel, k: int):
        imu = self.problem.imu[k - 1 : k]
        ref = self.ekf.propagate(state.ref, imu[:, :3], imu[:, 3:])
        return SharedState(self.ekf.propagate_nominal(state.st, gyro, accel), ref)

    def steps(self, state, meas: torch.Tensor, k0: int):
        imu = self.problem.imu[k0 : k0 + meas.shape[0], None]  # (T, 1, 6) noise-free samples of the reference
        ref = self.ekf.propagate_many(state.ref, imu[:, :, :3], imu[:, :, 3:])
        return SharedState(self.ekf.propagate_nominal_many(state.st, meas[:, :, :3], meas[:, :, 3:]), ref)

    def update(self, state, i: int, y, k: int, observers=(), j: int | None = None):
        m = self.problem.aiding[i]
        h_ref, H = self.prediction(i, state.ref)
        y_ref = self.problem.truths[i][j : j + 1]
        ref, K, Sm = self.ekf.innovation_update(state.ref, m.innovation(y_ref, h_ref), H,
                                                self.problem.noise_covariances[i])
        st = state.st
        innov = m.innovation(y, m.h(st.p, st.v, st.R))
        for ob in observers:
            ob.fix(self, i, k, innov, Sm)
        return SharedState(self.ekf.feedback(st, K, innov), ref)

    def outputs(self, state, k: int, cov=None) -> dict:
        return super().outputs(state.st, k, state.ref)


class NativeState(NamedTuple):
    """State of the compiled filter for one batch: groups (ng, stride, LANES) float64, the reference group in
    shared-gain mode (else None), the batch size B and its output rows outs (each (B, E, ...), written in place
    by the kernel)."""

    groups: np.ndarray
    ref: np.ndarray | None
    B: int
    outs: dict


class NativeChunkFilter:
    """The compiled filter (`torchins.native.filter.NativeFilter`, float64 CPU) behind the protocol: it runs a
    whole chunk per kernel call and records the outputs itself into `outs` (each (N, E, ...) float64, the rows
    of the replicates first_run, first_run + 1, ...), so it takes no observers. With several measurements a
    chunk is split at the epochs of the second and later ones, which are applied by calls without samples."""

    backend = "native"

    def __init__(self, problem: Problem, ekf: ErrorStateEKF, shared_gain: bool, outs: dict, first_run: int):
        from .native.filter import NativeFilter, as_c

        self.problem, self.ekf, self.shared_gain = problem, ekf, bool(shared_gain)
        self.outs, self.first_run = outs, first_run
        self.nf = NativeFilter(ekf.ss, problem.dt, problem.gravity,
                               [(H, m.sigmas()) for H, m in zip(problem.jacobians, problem.aiding)],
                               problem.dtype, problem.device)
        self.imu = as_c(problem.imu)  # (K - 1, 6)
        self.truths = [as_c(y) for y in problem.truths]  # (J_i, m_i)
        self.S = self.nf.S

    def start(self, p, v, R, ids) -> NativeState:
        f64, pb, nf = torch.float64, self.problem, self.nf
        B = p.shape[0]
        row0 = ids[0] - self.first_run  # batches are consecutive runs: their output rows are one block
        outs = {k: a[row0 : row0 + B] for k, a in self.outs.items()}
        x0 = self.ekf.ss.x0.detach().to(f64).expand(B, nf.S)
        P0n = torch.as_tensor(pb.P0, dtype=f64)
        P0 = torch.block_diag(P0n, torch.diag(self.ekf.ss.p0.detach()).to(f64)) if nf.S else P0n
        groups = nf.start(p, v, R, x0, P0)
        # shared-gain mode: the reference replicate starts on the truth and gets noise-free fixes
        ref = pb.reference
        shared = nf.start(ref.p[:1], ref.v[:1], ref.R[:1], x0[:1], P0) if self.shared_gain else None
        return NativeState(groups, shared, B, outs)

    def finite(self, state: NativeState) -> np.ndarray:
        return self.nf.finite(state.groups, state.B)

    def advance(self, state: NativeState, chunk, observers=()) -> NativeState:
        if observers:
            raise TorchinsError("monte_carlo: the native filter records its outputs itself (no observers)")
        secondary = sorted({int(k) for f in chunk.fixes[1:] for k in f.epochs})
        cur, lo = chunk.t0, chunk.k_lo
        for k in secondary:  # run to epoch k with the first measurement, then the others due at k, then output k
            self._call(state, chunk, cur, k - cur, lo, k + 1, k, 0)
            for i in range(1, len(chunk.fixes)):
                if k in chunk.fixes[i].epochs:
                    self._call(state, chunk, k, 0, k, k + 1, k, i)
            self._call(state, chunk, k, 0, k, k, k + 1, None)
            cur, lo = k, k + 1
        self._call(state, chunk, cur, chunk.t0 + chunk.T - cur, lo, chunk.k_hi, chunk.k_hi, 0)
        return state

    def _call(self, state: NativeState, chunk, t0: int, T: int, k_lo: int, k_fix: int, k_out: int, i):
        """One kernel call: samples t0 .. t0 + T - 1 of the chunk, the fixes of measurement i (None: none) at
        epochs [k_lo, k_fix), the outputs at epochs [k_lo, k_out)."""
        from .native.filter import as_c

        if i is None:
            i, f_lo, f_hi = 0, 0, 0
        else:
            f = chunk.fixes[i]
            f_lo, f_hi = np.searchsorted(f.epochs, [k_lo, k_fix])
        f = chunk.fixes[i]
        step = as_c(np.asarray(f.epochs[f_lo:f_hi], dtype=np.int64) - t0 - 1, np.int64)
        e_lo, e_hi = self.problem.output_window(k_lo, k_out)
        out_step = as_c(self.problem.output_epochs[e_lo:e_hi].astype(np.int64) - t0 - 1, np.int64)
        noise = None
        if T:
            s = t0 - chunk.t0
            gn, an = chunk.imu_noise
            noise = (gn[:, s : s + T], an[:, s : s + T])  # read in place by the kernel
        j0 = f.first + f_lo
        ytrue = self.truths[i][j0 : j0 + f_hi - f_lo]
        ynoise = as_c(f.noise[:, f_lo:f_hi])
        self.nf.run(state.groups, state.B, noise, self.imu[t0 : t0 + T] if T else _NO_IMU, step, ytrue, ynoise,
                    out_step, e_lo, state.outs, state.ref, model=i)


_NO_IMU = np.zeros((0, 6))
