"""Paper VI-B stand-in (Fig. 13): the Xsens MTi-g simulated from the GMWM model the authors ship, calibrated on
five 2 h synthetic recordings; paper conventions. Read beside paper_real_adis16405 (real noise).

    python experiments/paper_mtig.py                              # full size (N = 500, whole flight, 5 draws)
    python experiments/paper_mtig.py --runs 64 --repeats 1 --segment 200 220                         # reduced
"""
import sys

from paper_common import run_experiment, single_claims

if __name__ == "__main__":
    sys.exit(run_experiment("paper_mtig", single_claims, compare_with=["paper_real_adis16405"]))
