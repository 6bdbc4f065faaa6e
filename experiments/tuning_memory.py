"""Peak memory of back-propagating the NLL through the whole 600 s UAV flight at 100 Hz with B = 64 replicates
(torchins.tuning.run_losses: exact gradient, checkpointed segments of 200 samples), and the graph size per second
of flight without checkpointing (measured on 20 s), each in a fresh process.

    python experiments/tuning_memory.py          (about 3-4 minutes on one CPU core)

Writes experiments/tuning/memory.json and (re)writes experiments/tuning/results.md.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

SETTINGS = {
    "600 s, B = 64, exact gradient, checkpoint 200 samples": dict(duration=600.0, checkpoint=200, window=None),
    "20 s, B = 64, no checkpointing": dict(duration=20.0, checkpoint=0, window=None),
    "600 s, B = 64, forward only (no gradient)": dict(duration=600.0, checkpoint=200, window=None, backward=False),
    "60 s, B = 64, exact gradient, checkpoint 200 samples": dict(duration=60.0, checkpoint=200, window=None),
    "60 s, as above, MALLOC_MMAP_THRESHOLD_=65536": dict(duration=60.0, checkpoint=200, window=None),
}
# glibc malloc keeps freed small blocks in its heap: with long-lived checkpoint states between the temporaries
# the heap fragments; blocks >= 64 KiB served by mmap return to the system when freed
ENV = {"60 s, as above, MALLOC_MMAP_THRESHOLD_=65536": {"MALLOC_MMAP_THRESHOLD_": "65536"}}


def measure(duration: float, checkpoint: int, window, backward: bool = True):
    """Run in a child process: (peak RSS during the run MB, baseline RSS MB, peak bytes held by autograd MB, s)."""
    import torch

    from torchins.aiding import GNSS
    from torchins.data import load_trajectory
    from torchins.statespace import ImuModel
    from torchins.tuning import LearnableModel, TuningProblem, run_losses

    torch.set_num_threads(1)
    traj = load_trajectory("uav_flight_600s", smooth=True)
    if duration < traj.duration:
        traj = traj.segment(0.0, duration)
    truth = ImuModel(gyro="WN(sigma2=1e-8) + AR1(phi=0.998768, sigma2=1.23e-11) + AR1(phi=0.999877, sigma2=1.23e-12)",
                     accel="WN(sigma2=2.5e-9)")
    t_end = float(traj.t[-1])
    problem = TuningProblem(traj, GNSS(outages=[(0.5 * t_end, 0.6 * t_end)]), truth)
    model = LearnableModel(truth, learn=["gyro.*"])
    # bytes of the tensors autograd holds for the backward pass, current and peak: each saved tensor is wrapped,
    # and counted until autograd releases the wrapper (storages shared by several saved tensors count each time)
    held = {"now": 0, "peak": 0}

    class Held:
        def __init__(self, t):
            self.t, self.n = t, t.untyped_storage().nbytes()
            held["now"] += self.n
            held["peak"] = max(held["peak"], held["now"])

        def __del__(self):
            held["now"] -= self.n

    base = _rss_mb("VmRSS")
    _reset_peak_rss()
    t0 = time.perf_counter()
    with torch.autograd.graph.saved_tensors_hooks(Held, lambda h: h.t):
        out = run_losses(problem, model, range(64), 1, ["nll"], backward=backward, checkpoint=checkpoint,
                         window=window)
    seconds = time.perf_counter() - t0
    peak = _rss_mb("VmHWM")
    assert (not backward or torch.isfinite(model.theta.grad).all()) and abs(out.objective) < 1e6
    return dict(peak_rss_mb=peak, base_rss_mb=base, peak_saved_mb=held["peak"] / 2**20, seconds=seconds,
                samples=problem.n_samples)


def _rss_mb(field: str) -> float:
    """VmRSS (current) or VmHWM (peak) resident set size of this process, MB (Linux)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"{field} not in /proc/self/status")


def _reset_peak_rss() -> None:
    """Reset VmHWM to the current RSS (Linux >= 4.0), so that the peak is that of the run only."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        print(json.dumps(measure(**json.loads(sys.argv[2]))))
        return
    from tuning_common import save

    runs = []
    for name, kw in SETTINGS.items():
        env = dict(os.environ, **ENV.get(name, {}))
        out = subprocess.run([sys.executable, __file__, "--child", json.dumps(kw)], capture_output=True, text=True,
                             check=True, env=env)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        r["setting"] = name
        r["peak_increase_mb"] = r["peak_rss_mb"] - r["base_rss_mb"]
        runs.append(r)
        print(name, r, flush=True)
    per_s = runs[1]["peak_saved_mb"] / 20.0
    doc = dict(
        description=("Filter model WN + 2*AR1 (gyro, 6 states) + WN (accel), n = 15 error states; 1 Hz GNSS with "
                     "one outage; loss: NLL at every output epoch; every gyro parameter learned. Peak memory held by "
                     "autograd: the largest total size of the tensors saved for the backward pass alive at once "
                     "(saved-tensor hooks; checkpoint states included). Peak RSS: the peak resident set size of "
                     "the fresh process during the run (VmHWM, reset before it): everything, the flight, the noise "
                     "and the allocator's slack included. Without checkpointing the graph holds "
                     f"{per_s:.0f} MB per second of flight at B = 64 (measured on 20 s), ~{per_s * 600 / 1024:.0f} GB "
                     "for the 600 s flight. With checkpointing the autograd memory stays small and the rest of the RSS "
                     "is not live tensors (see the forward-only row): most likely glibc heap fragmentation "
                     "(long-lived checkpoint states between freed temporaries), consistent with its growth with "
                     "the flight length and with the 60 s rows, where serving large blocks by mmap cuts the peak."),
        runs=runs,
    )
    save("memory", doc)


if __name__ == "__main__":
    main()
