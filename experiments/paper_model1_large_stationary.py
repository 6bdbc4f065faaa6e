"""Paper VI-A1, large model set, with a stationary truth (turn-on biases) and realistic initial conditions: a
finding beyond the paper, read beside paper_model1_large (the paper's conventions).

    python experiments/paper_model1_large_stationary.py           # N = 500, 12 instances, 5 draws
    python experiments/paper_model1_large_stationary.py --runs 64 --instances 5 --repeats 1 --segment 200 220
"""
import sys

from paper_common import run_experiment, sweep_claims
from paper_model1_large import PEAK


def claims(data, extra):
    return sweep_claims(data, extra, PEAK, small=False)


if __name__ == "__main__":
    sys.exit(run_experiment("paper_model1_large_stationary", claims, compare_with=["paper_model1_large"]))
