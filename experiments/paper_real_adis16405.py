"""Paper VI-B with a real sensor (Figs. 12, 13): models calibrated on windows of one ADIS16405 static recording
(5 draws), the flight corrupted with windows of the five others; paper conventions.

    python experiments/paper_real_adis16405.py                    # full size (N = 500, whole flight, 5 draws)
    python experiments/paper_real_adis16405.py --runs 64 --repeats 1 --segment 200 220               # reduced
"""
import sys

from paper_common import run_experiment, single_claims

if __name__ == "__main__":
    sys.exit(run_experiment("real_adis16405", single_claims, name="paper_real_adis16405",
                            compare_with=["paper_mtig"]))
