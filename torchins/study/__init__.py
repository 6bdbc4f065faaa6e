"""Studies: sweeps of Monte-Carlo evaluations over true-model instances x filter models (the paper's V-VI).

    from torchins.scenario import load_scenario
    from torchins.study import run_study, report
    sc = load_scenario("paper_model1_large", n_runs=50, instances=4)
    run_study(sc, "out/model1")          # resumable: finished cells are skipped on a rerun
    print(report("out/model1"))          # figures, report.md, report.html
    # or all three at once: run_scenario("paper_model1_large", out="out/model1", n_runs=50, instances=4)

Modules: `pipeline` (one cell: calibration, Monte-Carlo, statistics), `runner` (planning, skipping, progress),
`executor` (serial, process pools, Dask), `store` (the output folder format), `report` (figures and tables),
`run` (`run_scenario`: a file validated, run and reported).
"""
from .executor import FuturesExecutor, SerialExecutor
from .report import load_study, report
from .run import default_out, run_scenario
from .runner import RunSummary, raise_failures, run_study
from .store import Store

__all__ = ["FuturesExecutor", "RunSummary", "SerialExecutor", "Store", "default_out", "load_study", "raise_failures",
           "report", "run_scenario", "run_study"]
