"""Paper VI-A1, small model set (Figs. 6, 8): gyro WN + one AR1 of variance 5e-9 rad^2/s^2, 12 tau_c.

    python experiments/paper_model1_small.py                      # full size (N = 500, 12 instances)
    python experiments/paper_model1_small.py --runs 64 --instances 5 --segment 200 220   # reduced
"""
import sys

from paper_common import run_experiment, sweep_claims

CLAIM = ("When the WV has a peak (intermediate tau_c), AVLR is worse, though less than with the large AR1 "
         "variance (Fig. 6).")


def claims(data, extra):
    return sweep_claims(data, extra, CLAIM, small=True)


if __name__ == "__main__":
    sys.exit(run_experiment("paper_model1_small", claims, compare_with="paper_model1_large"))
