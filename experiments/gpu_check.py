"""GPU check: filter throughput on a CUDA device and the consistency test there, printed as one table.

    python experiments/gpu_check.py                  # on a machine with an NVIDIA GPU (takes a few minutes)
    python experiments/gpu_check.py --device cpu --quick   # the same script on the CPU, tiny sizes (smoke test)

Throughput: the batched torch filter (the compiled kernels are CPU-only) on the 24-state model (gyro WN + 2 AR1,
accel WN + 3 AR1 per axis), float64 and float32, B from 1024 to 65536 (or up to --max-batch), eager, at the
largest B also with `compile=True` (torch.compile; CUDA graphs on a GPU), and its shared-gain mode at B = 65536
and 2 x --max-batch; a 41 s flight at 100 Hz (4095 IMU steps: the noise is generated in blocks of 4096 samples,
so a shorter flight would time mostly unused noise) after a warm-up run, replicate-steps per second = B x steps
/ wall time (synchronised). At B = 131072 the noise buffers alone take 13 GB per sensor. The consistency check
runs a filter with the true model on a 60 s survey flight with a 20 s outage and reports the time-averaged NEES
(expected 6) and the fraction of epochs inside the 70% region (expected 0.7) with their Monte-Carlo standard
errors, as tests/test_consistency.py does.

Next to each figure: the ceiling of the eager step at this batch size (`torchins.roofline`: the step's kernels
and bytes per replicate-step, counted on the meta device, against the device's copy bandwidth and kernel launch
latency measured here), and the ceiling of any step that reads and writes the filter state once per step.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import platform
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from scipy import stats  # noqa: E402

from torchins.aiding import GNSS  # noqa: E402
from torchins.bench import filter_model  # noqa: E402
from torchins.generators import figure_eight, fixed_wing_survey  # noqa: E402
from torchins.montecarlo import monte_carlo  # noqa: E402
from torchins.options import RunOptions  # noqa: E402
from torchins.processes import AR1, WN  # noqa: E402
from torchins.roofline import step_cost  # noqa: E402
from torchins.statespace import ImuModel  # noqa: E402


def gm(tau: float, sd: float, f: float = 100.0) -> AR1:
    phi = math.exp(-1.0 / (tau * f))
    return AR1(phi, sd * sd * (1 - phi * phi))


MODEL24 = filter_model(24)
TRUE = ImuModel(gyro=WN(1e-6) + gm(5.0, 5e-5) + gm(200.0, 1e-4), accel=WN(1e-4) + gm(100.0, 5e-3))


def sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def throughput(device: str, B: int, dtype, duration: float, mode: str = "eager") -> float:
    """Replicate-steps/s of `monte_carlo` on the torch backend, `mode` "eager", "compiled" or "shared-gain"."""
    traj = figure_eight(duration=duration, freq=100.0)
    kw = dict(truth=MODEL24, filter_model=MODEL24, aiding=GNSS(), n_runs=B, seed=0,
              options=RunOptions(device=device, dtype=dtype, chunk_size=B, backend="torch", progress=False,
                                 compile=mode == "compiled", shared_gain=mode == "shared-gain"))
    monte_carlo(figure_eight(duration=0.5, freq=100.0), **kw)  # warm-up
    sync(device)
    t = time.perf_counter()
    monte_carlo(traj, **kw)
    sync(device)
    return B * (len(traj) - 2) / (time.perf_counter() - t)


def bandwidth(device: str, nbytes: int) -> float:
    """Device memory bandwidth (bytes/s, read + write) of a copy of `nbytes`, best of 5."""
    a = torch.empty(nbytes // 8, dtype=torch.float64, device=device)
    b = torch.empty_like(a)
    best = math.inf
    for _ in range(5):
        sync(device)
        t = time.perf_counter()
        b.copy_(a)
        sync(device)
        best = min(best, time.perf_counter() - t)
    return 2 * a.numel() * 8 / best


def launch_latency(device: str, n: int = 2000) -> float:
    """Seconds per small kernel issued from Python (the eager step's per-kernel cost when its data is small)."""
    x = torch.zeros(16, device=device)
    sync(device)
    t = time.perf_counter()
    for _ in range(n):
        x.add_(1.0)
    sync(device)
    return (time.perf_counter() - t) / n


def consistency(device: str, n_runs: int) -> dict:
    traj = fixed_wing_survey(duration=60.0, freq=100.0)
    gnss = GNSS(rate=1.0, sigma_h=1.0, sigma_v=2.0, outages=[(25.0, 45.0)])
    r = monte_carlo(traj, truth=TRUE, filter_model=TRUE, aiding=gnss, n_runs=n_runs, seed=3,
                    options=RunOptions(device=device, chunk_size=n_runs, backend="torch"))
    e = torch.cat([r.position_error, r.orientation_error], -1)
    q = torch.einsum("nei,neij,nej->ne", e, torch.linalg.inv(r.covariance), e).numpy()
    nees, inside = q.mean(1), (q <= stats.chi2.ppf(0.7, 6)).mean(1)
    se = lambda x: float(x.std(ddof=1) / np.sqrt(len(x)))  # noqa: E731
    return dict(n_runs=n_runs, nees=float(nees.mean()), nees_se=se(nees), coverage=float(inside.mean()),
                coverage_se=se(inside))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--quick", action="store_true", help="tiny sizes, no compiled rows (a smoke test)")
    p.add_argument("--max-batch", type=int, default=65536)
    p.add_argument("--out", default=None, help="also write the figures as JSON")
    a = p.parse_args(argv)
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        print("gpu_check: no CUDA device here (use --device cpu for a smoke test)", file=sys.stderr)
        return 2
    name = torch.cuda.get_device_name(a.device) if a.device.startswith("cuda") else platform.processor() or "cpu"
    print(f"device: {a.device} ({name}); torch {torch.__version__}; python {platform.python_version()}")
    batches = [64, 256] if a.quick else [b for b in (1024, 4096, 16384, 65536) if b <= a.max_batch]
    # the shared-gain step moves 3 KB per replicate-step: it needs larger batches to hide its launches
    shared = [256] if a.quick else sorted({min(65536, a.max_batch), 2 * a.max_batch})
    duration = 0.3 if a.quick else 40.96
    bw, launch = bandwidth(a.device, 2**24 if a.quick else 2**30), launch_latency(a.device, 200 if a.quick else 2000)
    print(f"copy bandwidth {bw / 1e9:.4g} GB/s, kernel launch {launch * 1e6:.3g} us")
    rows = []
    print(f"{'B':>7} {'dtype':>8} {'step':>11} {'replicate-steps/s':>18} {'eager ceiling':>14} {'fused ceiling':>14}")
    for dtype in (torch.float64, torch.float32):
        # eager at every B; compiled (CUDA graphs on a GPU) at the largest, where it matters most
        cases = [(b, "eager") for b in batches] + ([] if a.quick else [(batches[-1], "compiled")])
        for B, mode in cases + [(b, "shared-gain") for b in shared]:
            rate = throughput(a.device, B, dtype, duration, mode)
            cost = step_cost(MODEL24, B, dtype)
            per = cost.per_step(mode == "shared-gain")
            rows.append(dict(B=B, dtype=str(dtype).replace("torch.", ""), mode=mode, replicate_steps_per_s=rate,
                             eager_ceiling=cost.bound(bw, launch, mode == "shared-gain"),
                             fused_ceiling=cost.fused_bound(bw), bytes_per_replicate_step=per.bytes,
                             kernels_per_step=per.kernels))
            print(f"{B:>7} {rows[-1]['dtype']:>8} {mode:>11} {rate:>18.4g} {rows[-1]['eager_ceiling']:>14.4g} "
                  f"{rows[-1]['fused_ceiling'] if mode != 'shared-gain' else math.nan:>14.4g}", flush=True)
    c = consistency(a.device, 40 if a.quick else 500)
    print(f"consistency (N = {c['n_runs']}): time-averaged NEES {c['nees']:.3f} +- {c['nees_se']:.3f} (expected 6), "
          f"70% region {c['coverage']:.3f} +- {c['coverage_se']:.3f} (expected 0.7)")
    if a.out:
        out = dict(device=a.device, name=name, bandwidth=bw, launch=launch, rows=rows, consistency=c)
        pathlib.Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
