"""Paper VI-A1, small model set (Figs. 6, 8): gyro WN + one AR1 of variance 5e-9 rad^2/s^2, 12 tau_c, paper
conventions, 5 calibration draws, both AVLR rules.

    python experiments/paper_model1_small.py                      # full size (N = 500, 12 instances, 5 draws)
    python experiments/paper_model1_small.py --runs 64 --instances 5 --repeats 1 --segment 200 220   # reduced
"""
import sys

from paper_common import run_experiment, sweep_claims

PEAK = ("When the WV has a peak (intermediate tau_c), AVLR is worse, though less than with the large AR1 "
        "variance (Fig. 6).", None, None)


def claims(data, extra):
    return sweep_claims(data, extra, PEAK, small=True)


if __name__ == "__main__":
    sys.exit(run_experiment("paper_model1_small", claims, compare_with=["paper_model1_large"]))
