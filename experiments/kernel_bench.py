"""Throughput of the full-EKF kernels on one input: the C kernel (ekf.c), its numba port (numba_ekf) and the
torch filter (torchins.ekf), replicate-steps per wall second and per CPU second of this process.

The workload is that of `torchins.bench` (`filter_model`: 15 or 24 error states): B replicates, T IMU steps
at 100 Hz of a smooth signal with per-replicate IMU noise, a GNSS position fix every 100 steps (1 Hz), the
outputs recorded every 10 steps. Every kernel gets the same inputs (`case`), as `NativeFilter.run` takes them.

    from kernel_bench import case, measure, table     # with experiments/ on sys.path
    rows = [measure(k, case(states, B, T)) for ...]
"""
from __future__ import annotations

import time

import numpy as np
import torch

ROWS = ("pn", "pe", "pd")
SIGMAS = (0.5, 0.5, 0.8)
DT, G = 0.01, 9.80665


def case(states: int, B: int, T: int, seed: int = 0) -> dict:
    """The inputs of one run (module docstring): 'nf' the NativeFilter, 'start' its `start` arguments, 'args'
    those of `run` after the state, 'ekf' the torch filter, 'B', 'T', 'states'."""
    from torchins.aiding import GNSS
    from torchins.bench import filter_model
    from torchins.ekf import ErrorStateEKF
    from torchins.native.filter import NativeFilter, as_c
    from torchins.statespace import build_state_space

    ss = build_state_space(filter_model(states))
    gen = torch.Generator().manual_seed(seed)
    randn = lambda *shape: torch.randn(*shape, generator=gen, dtype=torch.float64)  # noqa: E731
    t = torch.arange(T, dtype=torch.float64)[:, None] * DT
    phase = torch.tensor([0.0, 1.0, 2.0])
    imu = torch.cat([0.1 * torch.sin(t + phase), torch.tensor([0.0, 0.0, -G]) + 0.3 * torch.cos(t + phase)], 1)
    noise = (1e-3 * randn(B, T, 3), 1e-2 * randn(B, T, 3))  # rad/s, m/s^2
    fix_step = np.arange(99, T, 100, dtype=np.int64)
    out_step = np.arange(9, T, 10, dtype=np.int64)
    y = randn(B, len(fix_step), len(ROWS))
    ekf = ErrorStateEKF(ss, DT, G)
    gnss = GNSS(sigma_h=SIGMAS[0], sigma_v=SIGMAS[2])  # measures ROWS
    nf = NativeFilter(ss, DT, G, [(ekf.measurement_matrix(gnss)[:, :9], SIGMAS)])
    P0nav = torch.diag(torch.tensor([1.0, 1, 2, 0.1, 0.1, 0.2, 1e-4, 1e-4, 4e-4], dtype=torch.float64))
    zero3 = torch.zeros(B, 3, dtype=torch.float64)
    start = (zero3, zero3, torch.eye(3, dtype=torch.float64).expand(B, 3, 3), ss.x0.expand(B, ss.n),
             torch.block_diag(P0nav, torch.diag(ss.p0)))
    ytrue, ynoise = as_c(torch.zeros(len(fix_step), len(ROWS))), as_c(y)
    E, S = len(out_step), ss.n
    outs = dict(p=np.empty((B, E, 3)), v=np.empty((B, E, 3)), R=np.empty((B, E, 3, 3)), x=np.empty((B, E, S)),
                cov=np.empty((B, E, 6, 6)), var=np.empty((B, E, S)))
    args = (B, noise, as_c(imu), fix_step, ytrue, ynoise, out_step, 0, outs)
    return dict(nf=nf, start=start, args=args, ekf=ekf, gnss=gnss, P0nav=P0nav, B=B, T=T, states=states)


def runner(kernel: str, c: dict):
    """A zero-argument function running case c once with `kernel` ('c', 'numba' or 'torch')."""
    nf, start, args = c["nf"], c["start"], c["args"]
    if kernel == "c":
        return lambda: nf.run(nf.start(*start), *args)
    if kernel == "numba":
        import numba_ekf

        return lambda: numba_ekf.run(nf, nf.start(*start), *args)
    if kernel == "torch":
        return lambda: _torch_run(c)
    if kernel == "numpy":
        return lambda: _numpy_run(c)
    raise ValueError(f"kernel {kernel!r}: expected 'c', 'numba', 'torch' or 'numpy'")


def _torch_run(c: dict) -> tuple:
    """The torch filter over the same schedule (outputs not recorded): final positions (B, 3), covariances."""
    ekf, (p, v, R, _, _), (_, noise, imu, fix_step, ytrue, ynoise, _, _, _) = c["ekf"], c["start"], c["args"]
    st = ekf.initial(p, v, R, c["P0nav"])
    H = ekf.measurement_matrix(c["gnss"])
    Rm = torch.diag(torch.tensor(SIGMAS, dtype=torch.float64) ** 2)
    imu = torch.from_numpy(imu)
    fixes = {int(k): j for j, k in enumerate(fix_step)}
    y = torch.from_numpy(ytrue)[None] + torch.from_numpy(ynoise)
    gyro = imu[:, None, :3] + noise[0].transpose(0, 1)  # (T, B, 3), as the time loop hands them over
    accel = imu[:, None, 3:] + noise[1].transpose(0, 1)
    i0 = 0
    for i in [*sorted(fixes), imu.shape[0] - 1]:  # samples i0..i, then the fix after sample i
        st = ekf.propagate_many(st, gyro[i0 : i + 1], accel[i0 : i + 1])
        i0 = i + 1
        if i in fixes:
            st = ekf.update(st, c["gnss"], y[:, fixes[i]], Rm, H)[0]
    return st.p.numpy(), st.covariance().numpy()


def _np_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, batched: Exp(w) (B, 3, 3) of rotation vectors w (B, 3)."""
    th = np.linalg.norm(w, axis=1)[:, None, None]
    K = _np_hat(w)
    small = th < 1e-8
    a = np.where(small, 1.0 - th**2 / 6, np.sin(th) / np.where(small, 1.0, th))
    b = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(th)) / np.where(small, 1.0, th**2))
    return np.eye(3) + a * K + b * (K @ K)


def _np_hat(w: np.ndarray) -> np.ndarray:
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return K


def _numpy_run(c: dict) -> tuple:
    """The fair baseline: a vectorised NumPy error-state EKF over all replicates at once, on the full
    covariance (B, n, n): per step the dense transition F (B, n, n) and process noise Q, P' = F P F^T + Q by
    batched matmul, the mechanisation, Joseph updates by Cholesky solves (the filter of `torchins.ekf`, as the
    dense baseline of tests/test_bench_filter.py; no QN cross-covariance in these models). Returns the final
    positions (B, 3) and covariances (B, n, n)."""
    ss, (p, v, R, x, P0), (B, noise, imu, fix_step, ytrue, ynoise, _, _, _) = c["ekf"].ss, c["start"], c["args"]
    n, dt = 9 + ss.n, DT
    C = ss.selection().numpy()
    phi, white, q = ss.phi.numpy(), ss.white.numpy(), ss.q.numpy()
    F0 = np.eye(n)
    F0[0:3, 3:6] = dt * np.eye(3)
    F0[6:9, 9:] = -dt * C[:3]
    F0[9:, 9:] = np.diag(phi)
    Ca, wa = -dt * C[3:], dt * dt * white[3:]
    Q0 = np.zeros((n, n))
    Q0[6:9, 6:9] = np.diag(dt * dt * white[:3])
    Q0[9:, 9:] = np.diag(q)
    p, v, R, x = (t.numpy().copy() for t in (p, v, R.contiguous(), x.contiguous()))
    P = np.broadcast_to(P0.numpy(), (B, n, n)).copy()
    gn, an = noise[0].numpy(), noise[1].numpy()
    H = np.zeros((3, n))
    H[:, :3] = np.eye(3)
    Rm = np.diag(np.asarray(SIGMAS) ** 2)
    fixes = {int(k): j for j, k in enumerate(fix_step)}
    y = ytrue[None] + ynoise
    g = np.array([0.0, 0.0, G])
    for i in range(imu.shape[0]):
        e = x @ C.T
        w, f = imu[i, :3] + gn[:, i] - e[:, :3], imu[i, 3:] + an[:, i] - e[:, 3:]
        E = _np_exp(w * dt)
        F = np.broadcast_to(F0, (B, n, n)).copy()
        F[:, 3:6, 6:9] = -dt * R @ _np_hat(f)
        F[:, 3:6, 9:] = R @ Ca
        F[:, 6:9, 6:9] = np.swapaxes(E, 1, 2)
        Q = np.broadcast_to(Q0, (B, n, n)).copy()
        Q[:, 3:6, 3:6] = (R * wa) @ np.swapaxes(R, 1, 2)
        P = F @ P @ np.swapaxes(F, 1, 2) + Q
        a = (R @ f[:, :, None])[:, :, 0] + g
        p, v, R, x = p + v * dt, v + a * dt, R @ E, x * phi
        if i in fixes:
            PH = P @ H.T  # (B, n, 3)
            L = np.linalg.cholesky(H @ PH + Rm)
            K = np.swapaxes(np.linalg.solve(np.swapaxes(L, 1, 2), np.linalg.solve(L, np.swapaxes(PH, 1, 2))), 1, 2)
            A = np.eye(n) - K @ H
            P = A @ P @ np.swapaxes(A, 1, 2) + K @ Rm @ np.swapaxes(K, 1, 2)
            P = 0.5 * (P + np.swapaxes(P, 1, 2))
            dx = (K @ (y[:, fixes[i]] - p)[:, :, None])[:, :, 0]
            p, v, R, x = p + dx[:, :3], v + dx[:, 3:6], R @ _np_exp(dx[:, 6:9]), x + dx[:, 9:]
    return p, P


def measure(kernel: str, c: dict, repeats: int = 3) -> dict:
    """Best of `repeats` timed runs (after one untimed run, which compiles numba's kernel): replicate-steps per
    wall second and per CPU second of this process (time.process_time)."""
    fn = runner(kernel, c)
    fn()
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    work = c["B"] * c["T"]
    return dict(kernel=kernel, states=c["states"], B=c["B"], T=c["T"], wall_s=best_wall,
                per_s=work / best_wall, per_cpu_s=work / max(best_cpu, 1e-9))


def table(rows: list[dict]) -> str:
    """Markdown table of `measure` rows: M replicate-steps/s (wall) and per CPU-second, each kernel's ratio to
    the C kernel of the same case (CPU time)."""
    c_rate = {(r["states"], r["B"]): r["per_cpu_s"] for r in rows if r["kernel"] == "c"}
    out = ["| states | B | kernel | M rep-steps/s | M rep-steps/CPU-s | C / kernel (CPU) |", "|---|---|---|---|---|---|"]
    for r in rows:
        ref = c_rate.get((r["states"], r["B"]))
        ratio = f"{ref / r['per_cpu_s']:.2f}" if ref else "-"
        out.append(f"| {r['states']} | {r['B']} | {r['kernel']} | {r['per_s'] / 1e6:.3f} | {r['per_cpu_s'] / 1e6:.3f} | {ratio} |")
    return "\n".join(out)
