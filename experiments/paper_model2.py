"""Paper VI-A2 (Figs. 9, 10, 11): gyro WN + two AR1 with a flat WV region, 12 instances over tau_c1.

    python experiments/paper_model2.py                            # full size (N = 500, 12 instances)
    python experiments/paper_model2.py --runs 64 --instances 5 --segment 200 220         # reduced
"""
import sys

from paper_common import run_experiment, sweep_claims

CLAIM = ("AVLR cannot model the flat (bias-instability) WV region: its models are worse in position and "
         "orientation (Fig. 10).")


def claims(data, extra):
    return sweep_claims(data, extra, CLAIM, model1=False)


if __name__ == "__main__":
    sys.exit(run_experiment("paper_model2", claims))
