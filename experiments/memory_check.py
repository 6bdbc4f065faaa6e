"""Peak memory of Monte-Carlo runs: a 600 s flight at 100 Hz, 24 error states, B replicates, float64.

    python experiments/memory_check.py [B ...]          # default 1024

Each run executes in a fresh process and reports its peak resident set size (ru_maxrss), the outputs' share of
it, and the rest (interpreter, torch, working buffers), which does not grow with the flight's length: noise is
generated and consumed in chunks of `time_chunk` samples.
"""
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
from torchins.aiding import GNSS
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.options import RunOptions
from torchins.processes import AR1, WN
from torchins.statespace import ImuModel
import math
def gm(tau, sd, f=100.0):
    phi = math.exp(-1.0 / (tau * f))
    return AR1(phi, sd * sd * (1 - phi * phi))
model = ImuModel(gyro=WN(1e-6) + gm(5.0, 5e-5) + gm(200.0, 1e-4),
                 accel=WN(1e-4) + gm(10.0, 2e-3) + gm(100.0, 5e-3) + gm(1000.0, 5e-3))
traj = figure_eight(duration={duration}, freq=100.0)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
r = monte_carlo(traj, truth=model, filter_model=model,
                aiding=GNSS(rate=1.0, outages=[(300.0, 360.0)] if {duration} > 400 else []),
                n_runs={B}, seed=0, options=RunOptions(progress=False))
wall = time.perf_counter() - t
out_bytes = sum(getattr(r, k).numel() * r.position_error.element_size() for k in
                ("position_error", "velocity_error", "orientation_error", "covariance", "sensor_states",
                 "sensor_variances"))
print(json.dumps(dict(B={B}, duration={duration}, peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      import_mb=before / 1024, outputs_mb=out_bytes / 2**20, wall_s=wall,
                      backend=r.metadata["config"]["backend"])))
"""


def measure(B: int, duration: float = 600.0) -> dict:
    import pathlib

    root = str(pathlib.Path(__file__).resolve().parent.parent)
    res = subprocess.run([sys.executable, "-c", CHILD.format(root=root, B=B, duration=duration)],
                         capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    for B in [int(a) for a in sys.argv[1:]] or [1024]:
        m = measure(B)
        print(f"B = {m['B']}, {m['duration']:.0f} s flight ({m['backend']}): peak RSS {m['peak_mb']:.0f} MB "
              f"(after imports {m['import_mb']:.0f} MB; outputs {m['outputs_mb']:.0f} MB = "
              f"{m['outputs_mb'] / m['B'] * 1024:.0f} KB per replicate), {m['wall_s']:.1f} s")
