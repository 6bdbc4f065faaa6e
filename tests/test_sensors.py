"""Built-in sensor models: names resolve, rate conversion keeps the continuous characteristics, and the
shipped models reproduce the published wavelet variances (skipped without the data folder).

'Most scales' is checked as: over each sensor's channels, at least half of all (channel, scale) pairs inside
the published 95% interval, and at least a third of every channel's scales. The intervals at the shortest
scales are a few tenths of a percent wide; the LN200 accelerometers' WV also falls faster than any process
of the family allows (a periodic component), which no sum of WN, QN, RW, DR and AR1 reproduces.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchins.calibration import load_wv_json, wavelet_variance
from torchins.errors import TorchinsError
from torchins.processes import AR1, DR, QN, RW, WN, Sum
from torchins.sensors import resample, sensor_info, sensor_model, sensor_models
from torchins.statespace import ImuModel, build_state_space

PUBLISHED = ("kvh1750", "navchip", "ln200", "imar")


def test_names_resolve():
    assert set(sensor_models()) == {"kvh1750", "navchip", "ln200", "imar", "adis16405"}
    for name in sensor_models():
        info = sensor_info(name)
        assert info["freq"] > 0 and info["source"] and "share_of_scales_inside_ci" in info["fit"]
        model = sensor_model(name, 100.0, accel="ln200" if name == "imar" else None)
        assert isinstance(model, ImuModel)
        build_state_space(model)  # usable as a filter model
        for ch in model.channels():
            assert ch.is_set and len(ch) >= 1
    assert sensor_model("KVH1750").gyro == sensor_model("kvh1750", 1000.0).gyro  # native rate by default


def test_gyro_only_needs_accel():
    with pytest.raises(TorchinsError, match="'imar' has gyroscopes only: pass accel="):
        sensor_model("imar", 100.0)
    m = sensor_model("imar", 100.0, accel="WN(sigma2=1e-6)")
    assert m.accel.axes[0] == Sum([WN(sigma2=1e-6)])
    with pytest.raises(TorchinsError, match="accel"):
        sensor_model("kvh1750", accel="imar")
    with pytest.raises(TorchinsError, match="name = 'nope': expected adis16405, imar, kvh1750, ln200 or navchip"):
        sensor_model("nope")


def av_seconds(model: Sum, freq: float, taus: np.ndarray) -> torch.Tensor:
    return model.allan_variance(torch.as_tensor(np.rint(taus * freq)))


def test_resample_keeps_continuous_characteristics():
    f0, f1 = 400.0, 100.0
    taus = 0.01 * 2.0 ** np.arange(3, 12)  # 0.08 .. 20 s: integer clusters at both rates
    exact = Sum([WN(sigma2=1e-4), QN(q2=1e-5), DR(omega=1e-7)])
    assert torch.allclose(av_seconds(resample(exact, f0, f1), f1, taus), av_seconds(exact, f0, taus), rtol=1e-12)
    # the AV in seconds of the 400 Hz sensor is the AV of its output averaged to 100 Hz: a random walk, a slow
    # AR1 (the stationary variance kept) and a fast one (white noise with its low-frequency PSD) match it at
    # clusters much longer than both sample periods
    fast = AR1(phi=0.3, sigma2=1e-6)
    slow = AR1.from_tau_variance(2.0, 1e-6, f0)
    for model in (Sum([RW(gamma2=1e-10)]), Sum([slow]), Sum([fast])):
        ratio = av_seconds(resample(model, f0, f1), f1, taus) / av_seconds(model, f0, taus)
        assert ((ratio - 1).abs() < 0.05).all(), (model, ratio)
    assert float(resample(slow, f0, f1).terms[0].variance) == pytest.approx(1e-6, rel=0.01)
    assert float(resample(fast, f0, f1).terms[0].tau_c(f1)) == pytest.approx(float(fast.tau_c(f0)), rel=1e-12)
    with pytest.raises(TorchinsError, match="freq_to"):
        resample(exact, f0, 0.0)


def inside_shares(model_axes, wv) -> list[float]:
    tau = wv.tau.to(torch.float64)
    shares = []
    for i, m in enumerate(model_axes):
        nu = m.haar_wv(tau)
        ok = (nu >= wv.ci_low[i]) & (nu <= wv.ci_high[i])
        shares.append(float(ok.to(torch.float64).mean()))
    return shares


def check_shares(shares):
    assert sum(shares) / len(shares) >= 0.5, shares
    assert min(shares) >= 1 / 3, shares


@pytest.mark.parametrize("name", PUBLISHED)
def test_published_variances_reproduced(name, shared_data):
    wv = load_wv_json(shared_data / "variances" / f"{name}_wv.json")
    model = sensor_model(name, accel="ln200" if name == "imar" else None)
    assert sensor_info(name)["freq"] == wv.freq
    check_shares(inside_shares(model.channels()[: len(wv.channels)], wv))


def test_adis16405_recording_reproduced(shared_data):
    with np.load(shared_data / "static" / "adis16405_imu1.npz") as z:
        x = np.concatenate([z["gyro"].T, z["accel"].T], 0)
        freq = float(z["freq"])
    wv = wavelet_variance(x, freq)
    check_shares(inside_shares(sensor_model("adis16405").channels(), wv))
    assert math.isclose(sensor_info("adis16405")["freq"], freq)


def test_built_in_sensors_by_name_in_a_study_file(tmp_path):
    import yaml

    from torchins.errors import TorchinsError
    from torchins.scenario import load_scenario
    from torchins.sensors import sensor_part

    d = {"trajectory": {"generator": "figure_eight", "duration": 20, "freq": 100},
         "truth": {"gyro": "sensor:imar", "accel": "sensor:ln200"},
         "filters": {"navchip": {"gyro": "sensor:navchip", "accel": "sensor:NavChip"}, "true": "truth"}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    sc = load_scenario(p)
    assert sc.truth_models[0].gyro == sensor_part("imar", "gyro", 100.0)
    assert sc.truth_models[0].accel == sensor_part("ln200", "accel", 100.0)
    assert sc.filters["navchip"].model.accel == sensor_part("navchip", "accel", 100.0)
    for bad, match in ((dict(d, truth={"gyro": "sensor:navchp", "accel": "sensor:ln200"}), "did you mean 'navchip'"),
                       (dict(d, truth={"gyro": "sensor:ln200", "accel": "sensor:imar"}), "truth.accel: .*no accel")):
        p.write_text(yaml.safe_dump(bad))
        with pytest.raises(TorchinsError, match=match):
            load_scenario(p)
