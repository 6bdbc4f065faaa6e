"""IMU noise sources: model sampling, static-recording windows, batch/chunk invariance, errors."""
import numpy as np
import pytest
import torch

from torchins.errors import TorchinsError
from torchins.noise import ImuNoise, ModelNoise, StaticChannel, StaticNoise
from torchins.processes import SensorModel
from torchins.rng import derive_seed

GYRO = "WN(sigma2=1e-6) + AR1(phi=0.99, sigma2=1e-10) + RW(gamma2=1e-14)"
ACCEL = "WN(sigma2=1e-4) + QN(q2=1e-6) + RC(sigma2=1e-4)"


def draw(stream, lengths):
    parts = [stream.next(k) for k in lengths]
    return torch.cat([g for g, _ in parts], 1), torch.cat([a for _, a in parts], 1)


def recording(n=6000, freq=100.0, offset=(0.0, 0.0, 9.81)):
    """Distinguishable synthetic readings: sample t, axis j of gyro is t + 0.1 j (+ noise-free offset on accel)."""
    t = np.arange(n, dtype=np.float64)[:, None]
    gyro = t + 0.1 * np.arange(3)
    accel = -2.0 * t + np.asarray(offset)
    return gyro, accel, freq


# -------------------------------------------------------------------------------------------------- models
def test_model_noise_is_batch_and_chunk_invariant():
    src = ModelNoise(GYRO, ACCEL)
    n = 9000
    g1, a1 = draw(src.open([0, 1, 2, 3], seed=5, n_samples=n), [n])
    g2, a2 = draw(src.open([3, 1], seed=5, n_samples=n), [1, 4095, 10, 4894])
    assert g1.shape == a1.shape == (4, n, 3) and g1.dtype == torch.float64
    assert torch.equal(g2, g1[[3, 1]]) and torch.equal(a2, a1[[3, 1]])
    assert not torch.equal(g1[0], g1[1])


def test_model_noise_uses_named_sensor_streams():
    src = ModelNoise(SensorModel(GYRO), ACCEL)
    g, a = src.open([7], seed=2, n_samples=100, tag="imu").next(100)
    assert torch.equal(g, SensorModel(GYRO).sample([7], 100, seed=2, tag="imu/gyro"))
    assert torch.equal(a, SensorModel(ACCEL).sample([7], 100, seed=2, tag="imu/accel"))
    g2, _ = src.open([7], seed=2, n_samples=100, tag="imu2").next(100)
    assert not torch.equal(g, g2)


def test_none_means_no_noise_and_models_accept_any_rate():
    src = ImuNoise(gyro=GYRO)
    assert src.freq is None
    g, a = src.open([0, 1], 0, 50, freq=400.0).next(50)
    assert torch.equal(a, torch.zeros(2, 50, 3)) and g.abs().sum() > 0
    g32, _ = src.open([0], 0, 10, dtype=torch.float32).next(10)
    assert g32.dtype == torch.float32


# -------------------------------------------------------------------------------------------------- static
def test_static_windows_follow_the_documented_starts():
    gyro, accel, freq = recording()
    src = StaticNoise(gyro, accel, freq, name="rec")
    ids, seed, n = [0, 5, 2], 17, 1500
    g, a = draw(src.open(ids, seed, n, freq=100.0), [n])
    span = len(gyro) - n + 1
    for r, i in enumerate(ids):
        s = derive_seed(seed, "static-window", "imu", "rec", i) % span
        assert torch.equal(g[r], torch.from_numpy(gyro[s : s + n] - gyro.mean(0)))
        assert torch.equal(a[r], torch.from_numpy(accel[s : s + n] - accel.mean(0)))
    assert src.gyro.window_starts(ids, seed, n) == src.accel.window_starts(ids, seed, n)
    assert len(set(src.gyro.window_starts(range(20), seed, n))) > 10  # replicates get different windows
    assert torch.allclose(src.accel.data.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-9)


def test_static_noise_is_batch_and_chunk_invariant():
    gyro, accel, freq = recording()
    src = StaticNoise(gyro, accel, freq, name="rec")
    g1, a1 = draw(src.open([4, 8, 1], 3, 2000), [2000])
    g2, a2 = draw(src.open([1, 4], 3, 2000), [1, 999, 1000])
    assert torch.equal(g2[0], g1[2]) and torch.equal(a2[1], a1[0])


def test_remove_mean_off_keeps_gravity():
    gyro, accel, freq = recording()
    src = StaticNoise(gyro, accel, freq, remove_mean=False)
    g, a = src.open([0], 1, 10).next(10)
    s = src.gyro.window_starts([0], 1, 10)[0]
    assert torch.equal(a[0], torch.from_numpy(accel[s : s + 10]))


def test_mixed_sources():
    gyro, accel, freq = recording()
    rec = StaticNoise(gyro, accel, freq, name="rec")
    src = ImuNoise(gyro=rec.gyro, accel=ACCEL)
    assert src.freq == 100.0
    g, a = src.open([0, 1], 4, 300).next(300)
    g_ref, _ = rec.open([0, 1], 4, 300).next(300)
    assert torch.equal(g, g_ref)
    assert torch.equal(a, SensorModel(ACCEL).sample([0, 1], 300, seed=4, tag="imu/accel"))


def test_from_npz(tmp_path):
    gyro, accel, freq = recording(n=500, freq=200.0)
    path = tmp_path / "bench_run.npz"
    np.savez(path, gyro=gyro, accel=accel, freq=np.float64(freq))
    src = StaticNoise.from_npz(path)
    assert src.freq == 200.0 and src.n_samples == 500 and src.gyro.name == "bench_run"
    g, _ = src.open([0], 0, 500).next(500)
    assert torch.equal(g[0], torch.from_numpy(gyro - gyro.mean(0)))
    np.savez(tmp_path / "bad.npz", gyro=gyro, freq=1.0)
    with pytest.raises(TorchinsError, match="accel"):
        StaticNoise.from_npz(tmp_path / "bad.npz")
    with pytest.raises(TorchinsError, match="path"):
        StaticNoise.from_npz(tmp_path / "missing.npz")


def test_damaged_npz_reads_as_in_load_static(tmp_path):
    from test_data import _damaged

    from torchins.data import load_static

    for fault, path in _damaged(tmp_path).items():
        messages = []
        for where, load in (("StaticNoise.from_npz", StaticNoise.from_npz), ("load_static", load_static)):
            with pytest.raises(TorchinsError) as e:
                load(path)
            assert str(e.value).startswith(f"{where}: {path}: cannot read as an .npz file ("), fault
            messages.append(str(e.value)[len(where):])
        assert messages[0] == messages[1] and "pickled" not in messages[0]


def test_real_static_recording(shared_data):
    path = shared_data / "static" / "adis16405_imu1.npz"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    src = StaticNoise.from_npz(path)
    assert src.freq == 100.0 and src.n_samples == 1_000_000
    assert abs(float(src.accel.mean[2])) > 9.0  # gravity was in the raw accelerometer readings
    g, a = draw(src.open([0, 1], seed=0, n_samples=20000, freq=100.0), [7000, 13000])
    assert g.shape == a.shape == (2, 20000, 3)
    assert float(a.mean().abs()) < 0.1 and float(g.std()) < 0.1  # noise about zero in rad/s and m/s^2


# -------------------------------------------------------------------------------------------------- errors
def test_errors_name_the_problem():
    gyro, accel, freq = recording(n=1000)
    src = StaticNoise(gyro, accel, freq, name="short-run")
    with pytest.raises(TorchinsError, match="short-run.*n_samples = 1001"):
        src.open([0], 0, 1001)
    with pytest.raises(TorchinsError, match="short-run.*freq = 200"):
        src.open([0], 0, 10, freq=200.0)
    stream = src.open([0], 0, 10)
    stream.next(6)
    with pytest.raises(TorchinsError, match="4 samples left"):
        stream.next(5)
    with pytest.raises(TorchinsError, match="shape"):
        StaticNoise(gyro[:, :2], accel, freq)
    with pytest.raises(TorchinsError, match="accel.shape"):
        StaticNoise(gyro, accel[:10], freq)
    with pytest.raises(TorchinsError, match="freq"):
        StaticNoise(gyro, accel, 0.0)
    with pytest.raises(TorchinsError, match="finite"):
        StaticChannel(np.full((5, 3), np.nan), 100.0, "nan-run")
    other = StaticNoise(*recording(n=1000, freq=50.0), name="slow")
    with pytest.raises(TorchinsError, match="same rate"):
        ImuNoise(gyro=src.gyro, accel=other.accel)
    with pytest.raises(TorchinsError, match="gyro recording channel"):
        ImuNoise(gyro=src.accel)
    with pytest.raises(TorchinsError, match="accel"):
        ModelNoise(GYRO, src.accel)
    with pytest.raises(TorchinsError, match="gyro"):
        ImuNoise(gyro=3.0)
    with pytest.raises(TorchinsError, match="n_samples"):
        ModelNoise(GYRO, ACCEL).open([0], 0, -1)
    with pytest.raises(TorchinsError, match="ids"):
        ModelNoise(GYRO, ACCEL).open([0.5], 0, 10)
