"""Warnings on degenerate fits, each on a case that triggers it, and the IEEE-952 summary against closed forms."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_calibration_gmwm import simulate

from torchins.calibration import wavelet_variance
from torchins.calibration.diagnostics import BI_FACTOR, bound_tau_c, fit_warnings, ieee952, ieee952_summary
from torchins.processes import AR1, RW, WN, Sum, parse_model

FREQ = 100.0
T = 2**17


@pytest.fixture(scope="module")
def wn_rw():
    """WV of 2 series of WN(1e-4) + RW(1e-9) (T samples at FREQ) and the true model."""
    model = parse_model("WN(sigma2=1e-4) + RW(gamma2=1e-9)")
    return wavelet_variance(simulate(model, 2, T, seed=4), FREQ), model


def test_the_true_model_has_no_warning(wn_rw):
    wv, model = wn_rw
    assert fit_warnings(model, wv, 0, T / FREQ) == [] and fit_warnings(model, wv, 1, T / FREQ) == []


def test_a_vanished_variance_is_flagged(wn_rw):
    wv, model = wn_rw
    fit = Sum([WN(1.55e-289), *model])  # GMWM's "WN(sigma2=1.55e-289)" of a recording without that term
    (w,) = fit_warnings(fit, wv, 0, T / FREQ)
    assert w.kind == "vanished" and w.message.startswith("WN(sigma2=1.55e-289) is below 0.1% of the WV")
    assert [x.kind for x in fit_warnings(Sum([WN(0.0), *model]), wv, 0, T / FREQ)] == ["vanished"]


def test_a_correlation_time_beyond_the_recording_is_flagged(wn_rw):
    wv, model = wn_rw
    duration = T / FREQ
    phi = math.exp(-1 / (4.5e13 * FREQ))           # tau_c = 4.5e13 s, as fitted on a real gyro
    long = Sum([model.terms[0], AR1(phi=phi, sigma2=1e-9)])
    kinds = [w.kind for w in fit_warnings(long, wv, 0, duration)]
    assert kinds == ["long_memory"] and "exceeds the recording's 1.31e+03 s" in fit_warnings(long, wv, 0, duration)[0].message
    # bounded at the recording's length (the calibrate default): still flagged, as sitting at its bound
    bounded, notes = bound_tau_c(long, duration, FREQ)
    assert notes == [f"AR1 tau_c 4.5e+13 s bounded to {duration:.3g} s"]
    assert bounded.terms[1].tau_c(FREQ) == pytest.approx(duration, rel=1e-9) and bounded.terms[1].sigma2 == 1e-9
    (w,) = fit_warnings(bounded, wv, 0, duration, max_tau_c=duration)
    assert w.kind == "long_memory" and "at its bound" in w.message
    # a correlation time inside the recording is no warning
    short = Sum([model.terms[0], AR1.from_tau_variance(10.0, 1e-8, FREQ)])
    assert "long_memory" not in [x.kind for x in fit_warnings(short, wv, 0, duration)]


def test_a_model_outside_the_band_over_a_decade_is_flagged(wn_rw):
    wv, model = wn_rw
    (w,) = fit_warnings(Sum([model.terms[0]]), wv, 0, T / FREQ)  # white noise only: below the band where RW rules
    assert w.kind == "outside_band" and w.message.startswith("model WV below the 95% band over tau")
    lo, hi = w.span
    assert math.log10(hi / lo) >= 1
    # the flagged scales are exactly those of the run: below the band there, inside just before
    s = wv.scales.numpy()
    implied = Sum([model.terms[0]]).haar_wv(wv.tau.to(torch.float64)).numpy()
    inside = (s >= lo) & (s <= hi)
    assert (implied[inside] < wv.ci_low[0].numpy()[inside]).all()
    first = int(np.flatnonzero(inside)[0])
    assert implied[first - 1] >= wv.ci_low[0].numpy()[first - 1]


def test_ieee952_figures_against_closed_forms():
    sigma2, gamma2 = 1e-6, 1e-12
    model = Sum([WN(sigma2), RW(gamma2)])
    taus = 2.0 ** np.arange(0, 16) / FREQ
    c = ieee952(model, FREQ, taus)
    assert c["N"] == pytest.approx(math.sqrt(sigma2 / FREQ), rel=1e-12)
    assert c["K"] == pytest.approx(math.sqrt(gamma2 * FREQ), rel=1e-12)
    m = taus * FREQ
    av = sigma2 / m + gamma2 * (2 * m**2 + 1) / (6 * m)  # discrete WN and RW Allan variances
    assert c["B"] == pytest.approx(np.sqrt(av).min() / BI_FACTOR, rel=1e-9)
    s = ieee952_summary(model, "gyro", FREQ, taus)
    assert s["angle random walk [deg/sqrt(h)]"] == pytest.approx(math.degrees(math.sqrt(sigma2 / FREQ)) * 60, rel=1e-12)
    assert s["rate random walk [deg/h/sqrt(h)]"] == pytest.approx(math.degrees(math.sqrt(gamma2 * FREQ)) * 3600 * 60,
                                                                   rel=1e-12)
    assert s["bias instability [deg/h]"] == pytest.approx(math.degrees(c["B"]) * 3600, rel=1e-12)
    a = ieee952_summary(Sum([WN(1e-4), AR1.from_tau_variance(100.0, 1e-8, FREQ)]), "accel", FREQ, taus)
    assert a["velocity random walk [m/s/sqrt(h)]"] == pytest.approx(math.sqrt(1e-4 / FREQ) * 60, rel=1e-12)
    assert a["acceleration random walk [m/s/h/sqrt(h)]"] is None
    ((tau_c, sd),) = a["Gauss-Markov [tau_c s, sd mg]"]
    assert tau_c == pytest.approx(100.0) and sd == pytest.approx(1e-4 / 9.80665e-3, rel=1e-9)


def test_real_gyro_fit_warns_in_console_yaml_and_figure(shared_data, tmp_path):
    """The fit that came back without comment: ADIS16405 recording 1, gyros, WN + 2*AR1 (gyro z: phi -> 1)."""
    import yaml

    from torchins.calibration import calibrate_command

    text = calibrate_command("adis16405_imu1", model="WN + 2*AR1", method="gmwm", channels=["gyro"],
                             out=tmp_path / "raw", max_tau_c=None)
    assert "warning: WN(sigma2=" in text and "exceeds the recording's 1e+04 s" in text
    doc = yaml.safe_load((tmp_path / "raw" / "models.yaml").read_text())
    kinds = " ".join(doc["sensors"]["gyro"]["gmwm"]["warnings"]["gyro z"])
    assert "its variance is at its bound" in kinds and "indistinguishable from a random walk" in kinds
    # by default the correlation time is bounded at the recording's length, and that is said too
    text = calibrate_command("adis16405_imu1", model="WN + 2*AR1", method="gmwm", channels=["gyro"],
                             out=tmp_path / "bounded")
    doc = yaml.safe_load((tmp_path / "bounded" / "models.yaml").read_text())
    assert doc["max_tau_c"] == 10000.0 and "AR1 tau_c at its bound" in text
    (note,) = doc["sensors"]["gyro"]["gmwm"]["bounded"]["gyro z"]
    assert note.startswith("AR1 tau_c") and note.endswith("bounded to 1e+04 s")
    assert (tmp_path / "bounded" / "gyro_wv.png").stat().st_size > 10_000
