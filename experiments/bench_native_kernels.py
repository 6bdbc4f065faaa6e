"""The full-EKF kernels compared: C (ekf.c), a vectorised NumPy EKF (the baseline), the numba port (when numba is
installed) and the torch filter, as one markdown table.

    python experiments/bench_native_kernels.py [--steps 2000] [--torch]

15 and 24 error states, B = 1, 64, 1024 (`experiments/kernel_bench.py`); replicate-steps per wall second and
per CPU second (best of 3 after a warm-up run), one thread; the load average of the machine printed before and
after, since the figures are only comparable at equal load. --torch adds the torch filter (slow at B = 1).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import torch  # noqa: E402
from kernel_bench import case, measure, table  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="IMU steps per run (100 Hz)")
    ap.add_argument("--torch", action="store_true", help="also time the torch filter")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        import numba  # noqa: F401

        ported = ["numba"]
    except ImportError:
        ported = []
    kernels = ["c", "numpy"] + ported + (["torch"] if a.torch else [])
    print(f"load average before: {os.getloadavg()}", flush=True)
    rows = []
    for states in (15, 24):
        for B in (1, 64, 1024):
            T = max(100, min(a.steps, a.steps * 64 // B))  # similar work per case
            c = case(states, B, T)
            for k in kernels:
                rows.append(measure(k, c))
                print(rows[-1], flush=True)
    print(f"load average after: {os.getloadavg()}")
    print(table(rows))


if __name__ == "__main__":
    main()
