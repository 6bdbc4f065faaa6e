"""Paper VI-A2 (Figs. 9, 10, 11): gyro WN + two AR1 with a flat WV region, 12 instances over tau_c1, the MTi-g
gyro model as instance 5; paper conventions, 5 calibration draws, both AVLR rules.

    python experiments/paper_model2.py                            # full size (N = 500, 12 instances, 5 draws)
    python experiments/paper_model2.py --runs 64 --instances 5 --repeats 1 --segment 200 220         # reduced
"""
import sys

import numpy as np
from paper_common import run_experiment, sweep_claims

PEAK = ("AVLR cannot model the flat (bias-instability) WV region: its models are worse in position and "
        "orientation (Fig. 10).", None, None)
MTIG = 5  # the instance whose gyro model is the MTi-g's


def claims(data, extra):
    return sweep_claims(data, extra, PEAK, model1=False)


def fig9b(data, out):
    """The paper's Fig. 9b: the MTi-g instance's theoretical gyro WV among the others, against the empirical WV
    (95% interval) of its simulated 3 h calibration recording and of a real MEMS gyro (ADIS16405, recording 1,
    x axis), with the models GMWM and AVLR fitted to that recording."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchins.calibration import wavelet_variance
    from torchins.data import data_dir, load_static

    inst = [i for i in data.instances if data.cell(i, "GMWM")]
    if MTIG not in inst:
        return []
    a = data.arrays(data.cell(MTIG, "GMWM"))
    tau = a["wv_tau"]
    fig, ax = plt.subplots(figsize=(7.2, 5.0))
    for i in inst:
        if i != MTIG:
            ax.loglog(tau, data.arrays(data.cell(i, "GMWM"))["wv_truth"][0], color="0.75", lw=1)
    ax.loglog([], [], color="0.75", lw=1, label="other instances (true models)")
    ax.fill_between(tau, a["wv_ci_low"][0], a["wv_ci_high"][0], color="tab:green", alpha=0.2, lw=0)
    ax.loglog(tau, a["wv_empirical"][0], color="tab:green", lw=1.2, marker=".", ms=4,
              label="its simulated 3 h recording (95% interval)")
    ax.loglog(tau, a["wv_truth"][0], color="tab:green", lw=2.5,
              label=f"instance {MTIG}: the MTi-g gyro model (tau_c1 = {data.param(MTIG):.3g} s)")
    for f, ls in (("GMWM", "--"), ("AVLR", ":")):
        c = data.cell(MTIG, f)
        if c:
            ax.loglog(tau, data.arrays(c)["wv_filter"][0], color="k", ls=ls, lw=1.3, label=f"{f} fit (draw 0)")
    try:
        rec = load_static(data_dir() / "static" / "adis16405_imu1.npz")
        x = rec.gyro[:, 0].numpy()
        wv = wavelet_variance(x - x.mean(), rec.freq)
        ax.fill_between(wv.scales.numpy(), wv.ci_low.numpy(), wv.ci_high.numpy(), color="tab:red", alpha=0.2, lw=0)
        ax.loglog(wv.scales.numpy(), wv.variance.numpy(), color="tab:red", lw=1.2, marker=".", ms=4,
                  label="real MEMS gyro: ADIS16405 x axis, 10^4 s (95% interval)")
    except Exception as e:  # the figure still shows the model without the real recording
        print(f"fig9b: no ADIS16405 recording ({e})", file=sys.stderr)
    ax.set_xlabel("scale tau [s]")
    ax.set_ylabel("Haar wavelet variance [(rad/s)^2]")
    ax.set_title(f"{data.study['name']}: one instance against MEMS gyro data (paper Fig. 9b)")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    lo = np.nanmin(a["wv_truth"][0]) / 10
    ax.set_ylim(bottom=max(lo, 1e-16))
    fig.tight_layout()
    fig.savefig(out / "fig9b_mtig.png", dpi=120)
    plt.close(fig)
    return ["fig9b_mtig.png"]


if __name__ == "__main__":
    sys.exit(run_experiment("paper_model2", claims, figures_hook=fig9b))
