"""Studies: sweeps of Monte-Carlo evaluations over true-model instances x filter models (the paper's V-VI).

    from torchins.scenario import load_scenario
    from torchins.study import run_study, report
    sc = load_scenario("paper_model1_large", n_runs=50, instances=4)
    run_study(sc, "out/model1")          # resumable: finished cells are skipped on a rerun
    print(report("out/model1"))          # figures, report.md, report.html

Modules: `pipeline` (one cell: calibration, Monte-Carlo, statistics), `runner` (planning, skipping, progress),
`executor` (serial, process pools, Dask), `store` (the output folder format), `report` (figures and tables).
"""
from .executor import FuturesExecutor, SerialExecutor
from .report import load_study, report
from .runner import RunSummary, raise_failures, run_study
from .store import Store

__all__ = ["FuturesExecutor", "RunSummary", "SerialExecutor", "Store", "load_study", "raise_failures", "report",
           "run_study"]
