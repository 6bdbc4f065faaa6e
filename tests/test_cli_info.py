"""`torchins info` and the one-line note when the compiled kernels cannot be used."""
import pytest

import torchins.native as native
from torchins.aiding import GNSS
from torchins.cli import main
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.processes import WN
from torchins.statespace import ImuModel


def test_info_names_backend_generator_threads_devices_and_folders(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out.splitlines()
    keys = [line.split(":", 1)[0] for line in out]
    assert keys == ["torchins", "CPU backend", "random generator", "threads", "devices", "data folder",
                    "kernel cache folder"]
    why = native.unavailable()
    assert ("compiled kernels (native)" in out[1]) == (why is None)


def _run():
    model = ImuModel(gyro=WN(1e-6), accel=WN(1e-4))
    return monte_carlo(figure_eight(duration=5, freq=100), truth=model, filter_model=model, aiding=GNSS(), n_runs=2,
                       seed=0)


@pytest.mark.parametrize("why, noted", [("cc: command not found", True), (native.DISABLED, False)])
def test_a_missing_fast_path_is_said_once_on_stderr(monkeypatch, capsys, why, noted):
    monkeypatch.setattr(native, "_state", {"lib": None, "why": why})
    _run()
    _run()
    err = capsys.readouterr().err.splitlines()
    if noted:
        assert len(err) == 1 and why in err[0] and "TORCHINS_NATIVE=0" in err[0] and "C compiler" in err[0]
    else:
        assert err == []
