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
    nf = NativeFilter(ss, DT, G, [(ekf.measurement_matrix(ROWS)[:, :9], SIGMAS)])
    P0nav = torch.diag(torch.tensor([1.0, 1, 2, 0.1, 0.1, 0.2, 1e-4, 1e-4, 4e-4], dtype=torch.float64))
    zero3 = torch.zeros(B, 3, dtype=torch.float64)
    start = (zero3, zero3, torch.eye(3, dtype=torch.float64).expand(B, 3, 3), ss.x0.expand(B, ss.n),
             torch.block_diag(P0nav, torch.diag(ss.p0)))
    ytrue, ynoise = as_c(torch.zeros(len(fix_step), len(ROWS))), as_c(y)
    E, S = len(out_step), ss.n
    outs = dict(p=np.empty((B, E, 3)), v=np.empty((B, E, 3)), R=np.empty((B, E, 3, 3)), x=np.empty((B, E, S)),
                cov=np.empty((B, E, 6, 6)), var=np.empty((B, E, S)))
    args = (B, noise, as_c(imu), fix_step, ytrue, ynoise, out_step, 0, outs)
    return dict(nf=nf, start=start, args=args, ekf=ekf, P0nav=P0nav, B=B, T=T, states=states)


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
    raise ValueError(f"kernel {kernel!r}: expected 'c', 'numba' or 'torch'")


def _torch_run(c: dict) -> None:
    """The torch filter over the same schedule (outputs not recorded)."""
    ekf, (p, v, R, _, _), (_, noise, imu, fix_step, ytrue, ynoise, _, _, _) = c["ekf"], c["start"], c["args"]
    st = ekf.initial(p, v, R, c["P0nav"])
    H = ekf.measurement_matrix(ROWS)
    Rm = torch.diag(torch.tensor(SIGMAS, dtype=torch.float64) ** 2)
    imu = torch.from_numpy(imu)
    fixes = {int(k): j for j, k in enumerate(fix_step)}
    y = torch.from_numpy(ytrue)[None] + torch.from_numpy(ynoise)
    for i in range(imu.shape[0]):
        st = ekf.propagate(st, imu[i, :3] + noise[0][:, i], imu[i, 3:] + noise[1][:, i])
        if i in fixes:
            st = ekf.update(st, y[:, fixes[i]], H, Rm, ROWS)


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
