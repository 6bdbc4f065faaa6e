"""Paper VI-B with a real sensor (Figs. 12, 13): models calibrated on one ADIS16405 static recording, the
flight corrupted with windows of the five others.

    python experiments/paper_real_adis16405.py                    # full size (N = 500, whole flight)
    python experiments/paper_real_adis16405.py --runs 64 --segment 200 220               # reduced
"""
import sys

import numpy as np

from paper_common import cell_stats, pct, pts, run_experiment, windows


def claims(data, extra):
    a, b = data.arrays(data.cell(0, "AVLR")), data.arrays(data.cell(0, "GMWM"))
    rp = a["position_mean"] / b["position_mean"] * 100
    ro = a["orientation_mean"] / b["orientation_mean"] * 100
    rax = a["orientation_axis"] / b["orientation_axis"] * 100
    w = windows(data)
    axis_max = np.nanmax(rax, 0)
    worst = ["x", "y", "z"][int(np.argmax(axis_max))]
    abs_axis = np.nanmean(b["orientation_axis"], 0)
    sg, sa = cell_stats(data, data.cell(0, "GMWM")), cell_stats(data, data.cell(0, "AVLR"))
    return [
        ("AVLR models are worse than GMWM ones on a real MEMS IMU: up to 15% in position, 45% in orientation.",
         f"max AVLR/GMWM position {pct(np.nanmax(rp))} (outage mean {pct(np.nanmean(rp[w['outage']]))}), "
         f"orientation {pct(np.nanmax(ro))} (mean {pct(np.nanmean(ro))})",
         "agrees (AVLR worse)" if np.nanmax(rp) > 105 and np.nanmax(ro) > 105 else "differs"),
        ("The largest orientation error is on the yaw axis, where AVLR is up to 50% worse.",
         f"max AVLR/GMWM per body axis x/y/z: {', '.join(pct(v) for v in axis_max)} (worst: {worst}); "
         f"GMWM mean error per axis {', '.join(f'{v * 57.29578:.3g}' for v in abs_axis)} deg",
         "agrees" if worst == "z" and int(np.argmax(abs_axis)) == 2 else "partly" if worst == "z" else "differs"),
        ("GMWM's uncertainty is more trustworthy than AVLR's (coverage, Sec. VI-A).",
         f"coverage error in the outage: GMWM {pts(sg['cov_outage'])}, AVLR {pts(sa['cov_outage'])}; epochs with "
         f"NEES in bounds: GMWM {sg['nees_inside']:.0%}, AVLR {sa['nees_inside']:.0%}",
         "agrees" if abs(sg["cov_outage"]) < abs(sa["cov_outage"]) else "differs"),
    ]


if __name__ == "__main__":
    sys.exit(run_experiment("real_adis16405", claims, name="paper_real_adis16405"))
