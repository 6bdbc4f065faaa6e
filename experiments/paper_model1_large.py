"""Paper VI-A1, large model set (Figs. 4, 5, 7): gyro WN + one AR1 of variance 5e-8 rad^2/s^2, 12 tau_c, as the
authors' software ran it (zero-start truth, P0 = 0), 5 calibration draws, both AVLR rules.

    python experiments/paper_model1_large.py                      # full size (N = 500, 12 instances, 5 draws)
    python experiments/paper_model1_large.py --runs 64 --instances 5 --repeats 1 --segment 200 220   # reduced
"""
import sys

from paper_common import run_experiment, sweep_claims

PEAK = ("When the WV has a peak (intermediate tau_c), AVLR is worse: up to 50% in position and 80% in "
        "orientation.", 150, 180)


def claims(data, extra):
    return sweep_claims(data, extra, PEAK, small=False)


if __name__ == "__main__":
    sys.exit(run_experiment("paper_model1_large", claims,
                            compare_with=["paper_model1_small", "paper_model1_large_stationary"]))
