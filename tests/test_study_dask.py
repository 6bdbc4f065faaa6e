"""A study run through Dask distributed (a local cluster of worker processes), as torchins.study.executor
documents, gives the serial results. Skipped where `distributed` is not installed (pip install torchins[dask])."""
import numpy as np
import pytest
from test_study import SWEEP as BASE

from torchins.scenario import load_scenario
from torchins.study import FuturesExecutor, load_study, run_study

distributed = pytest.importorskip("distributed", reason="Dask distributed is not installed (torchins[dask])")

# the tiny sweep of the study tests, without its calibration, with two fixed filters
SWEEP = {k: v for k, v in BASE.items() if k != "calibration"} | {
    "filters": {"true": "truth", "white": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}}}


def test_dask_workers_write_the_serial_results(config, tmp_path):
    sc = load_scenario(config)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        summary = run_study(sc, tmp_path / "dask", executor=FuturesExecutor(client, distributed.as_completed),
                            progress=False)
    assert (summary.planned, summary.ran, summary.failed) == (4, 4, {})
    run_study(sc, tmp_path / "serial", progress=False)
    a, b = load_study(tmp_path / "dask"), load_study(tmp_path / "serial")
    assert sorted(a.cells) == sorted(b.cells) == ["i000-true", "i000-white", "i001-true", "i001-white"]
    for c in b.cells:
        for k, v in b.arrays(c).items():
            np.testing.assert_array_equal(a.arrays(c)[k], v, err_msg=f"{c}: {k}")
