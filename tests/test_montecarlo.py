"""Monte-Carlo engine: noise-free runs, batch/chunk invariance, bad input, divergence, files, gradients."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from torchins import metrics
from torchins.aiding import GNSS, Outage
from torchins.ekf import InitialError
from torchins.errors import TorchinsError
from torchins.generators import figure_eight
from torchins.montecarlo import intra_op_threads, monte_carlo
from torchins.noise import StaticNoise
from torchins.options import RunOptions
from torchins.processes import AR1, DR, QN, RC, RW, WN
from torchins.results import MonteCarloResult
from torchins.statespace import ImuModel

RICH = ImuModel(gyro=WN(1e-6) + AR1(0.999, 1e-10) + RW(1e-14),
                accel=[WN(1e-4) + AR1(0.99, 1e-7) + QN(1e-7), WN(1e-4) + RC(1e-4) + DR(1e-7), WN(2e-4)])
ARRAYS = ("position_error", "velocity_error", "orientation_error", "covariance", "sensor_states", "sensor_variances")


@pytest.fixture(scope="module")
def traj():
    return figure_eight(duration=12.0, freq=100.0, altitude_amplitude=3.0)


class InjectedNoise:
    """Noise source serving zeros, or NaN at one (replicate, sample): exercises the engine's contract only."""

    def __init__(self, bad=None, freq=None):
        self.bad, self.freq = bad, freq

    def open(self, ids, seed, n_samples, dtype, device):
        return _Stream(self, list(ids), dtype, device)


class _Stream:
    def __init__(self, src, ids, dtype, device):
        self.src, self.ids, self.dtype, self.device, self.t = src, ids, dtype, device, 0

    def next(self, T):
        g = torch.zeros(len(self.ids), T, 3, dtype=self.dtype, device=self.device)
        if self.src.bad is not None:
            i, k = self.src.bad
            if i in self.ids and self.t <= k < self.t + T:
                g[self.ids.index(i), k - self.t, 0] = float("nan")
        self.t += T
        return g, g.clone()


OPTIONS = {f.name for f in dataclasses.fields(RunOptions)}


def run(traj, truth=RICH, model=RICH, gnss=None, n_runs=4, **kw):
    """Seed 11, `RICH` for both models and a GNSS with velocity, baro and an outage unless told otherwise; keywords
    naming a `RunOptions` field go into the options."""
    gnss = gnss or GNSS(rate=2.0, velocity=True, sigma_vel=0.05, baro=0.5, outages=[(2.0, 4.0)])
    opt = RunOptions(**{k: kw.pop(k) for k in list(kw) if k in OPTIONS})
    return monte_carlo(traj, truth=truth, filter_model=model, aiding=gnss, n_runs=n_runs, seed=11, options=opt, **kw)


def test_noise_free_run_reproduces_the_trajectory(traj):
    """No IMU noise, no initial error, no fix: the filter follows the truth while its covariance grows."""
    model = ImuModel(gyro=WN(1e-6) + AR1(0.999, 1e-10), accel=WN(1e-4) + RW(1e-12) + QN(1e-7))  # zero-mean
    r = run(traj, truth=InjectedNoise(), model=model, gnss=GNSS(outages=[(0.0, 12.0)]), n_runs=2,
            p0=InitialError(position=0.0, velocity=0.0, attitude=0.0), gravity=9.7)  # any g, used consistently
    assert float(r.position_error.abs().max()) < 1e-8
    assert float(r.orientation_error.abs().max()) < 1e-11
    var = torch.diagonal(r.covariance, dim1=-2, dim2=-1)
    assert bool((var[:, -1] > var[:, 1]).all())
    assert r.times.tolist() == [float(t) for t in range(12)]


def _same_to_rounding(a: torch.Tensor, b: torch.Tensor, msg: str) -> None:
    """Equal to 1e-12 of the array's scale: the torch filter propagates the samples between two events at once
    for small batches (`ErrorStateEKF.propagate_many`), summing in an order that depends on where a batch or
    time chunk ends, so near-zero elements differ by rounding of the array's larger values."""
    torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12 * float(b.abs().max()) + 1e-300, msg=msg)


def test_results_do_not_depend_on_batching_or_chunking(backend):
    traj = figure_eight(duration=4.5, freq=100.0, altitude_amplitude=3.0)
    ref = run(traj, n_runs=9, chunk_size=500, backend=backend)
    for chunk_size, time_chunk in ((1, 1000), (7, 333), (4, 97)):
        r = run(traj, n_runs=9, chunk_size=chunk_size, time_chunk=time_chunk, backend=backend)
        for k in ARRAYS:
            _same_to_rounding(getattr(r, k), getattr(ref, k), k)
    tail = run(traj, n_runs=3, first_run=6, backend=backend)
    for k in ARRAYS:
        _same_to_rounding(getattr(tail, k), getattr(ref, k)[6:], k)
    assert tail.run_ids.tolist() == [6, 7, 8]


def test_outputs_and_metadata(traj):
    r = run(traj, n_runs=3, output_rate=4.0)
    N, E, S = 3, 12 * 4, 10
    assert r.position_error.shape == (N, E, 3) and r.covariance.shape == (N, E, 6, 6)
    assert r.sensor_states.shape == (N, E, S) and r.sensor_variances.shape == (N, E, S)
    assert r.state_labels[:3] == ("gyro.x.AR1[0]", "gyro.x.RW[0]", "gyro.y.AR1[0]")
    torch.testing.assert_close(r.covariance, r.covariance.mT, rtol=0, atol=0)
    assert bool((torch.linalg.eigvalsh(r.covariance) > 0).all())
    assert bool((r.sensor_variances >= 0).all())
    # the DR state is deterministic: known drift, zero variance
    j = r.state_labels.index("accel.y.DR[0]")
    assert float(r.sensor_variances[..., j].abs().max()) < 1e-25
    cfg = r.metadata["config"]
    assert cfg["gnss"]["outages"] == [[2.0, 4.0]] and cfg["n_runs"] == 3 and r.metadata["seed"] == 11
    assert set(r.metadata["versions"]) >= {"torchins", "torch", "numpy"}


def test_save_and_load_round_trip(traj, tmp_path):
    r = run(traj, n_runs=2)
    path = r.save(tmp_path / "run.npz")
    with np.load(path, allow_pickle=False) as z:  # plain numpy reads it
        meta = json.loads(str(z["metadata"]))
        np.testing.assert_array_equal(z["position_error"], r.position_error.numpy())
    assert meta["state_labels"] == list(r.state_labels) and meta["seed"] == 11
    back = MonteCarloResult.load(path)
    for k in ARRAYS + ("times", "run_ids"):
        assert torch.equal(getattr(back, k), getattr(r, k)), k
    assert back.state_labels == r.state_labels and back.metadata["config"] == r.metadata["config"]
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(TorchinsError, match="junk.npz"):
        MonteCarloResult.load(tmp_path / "junk.npz")


def test_divergence_names_the_replicate_and_the_time(traj, backend):
    with pytest.raises(TorchinsError, match=r"replicate 5 diverged .* between t = 5 s and t = 6 s"):
        run(traj, truth=InjectedNoise(bad=(5, 534)), n_runs=8, chunk_size=3, time_chunk=400, backend=backend)


def test_bad_input(traj):
    with pytest.raises(TorchinsError, match="at most the IMU rate"):
        run(traj, gnss=GNSS(rate=200.0))
    with pytest.raises(TorchinsError, match="not an integer"):
        run(traj, gnss=GNSS(rate=3.0))
    with pytest.raises(TorchinsError, match="inside the trajectory"):
        run(traj, gnss=GNSS(outages=[(10.0, 13.0)]))
    with pytest.raises(TorchinsError, match="inside the trajectory"):
        run(traj, gnss=GNSS(outages=[(-1.0, 2.0)]))
    with pytest.raises(TorchinsError, match="end"):
        GNSS(outages=[(5.0, 4.0)])
    with pytest.raises(TorchinsError, match="truth.freq"):
        run(traj, truth=InjectedNoise(freq=200.0))
    with pytest.raises(TorchinsError, match="output_rate"):
        run(traj, output_rate=0.3)
    with pytest.raises(TorchinsError, match="positive semi-definite"):
        run(traj, p0=np.diag([1.0] * 8 + [-1.0]))
    with pytest.raises(TorchinsError, match="n_runs"):
        run(traj, n_runs=0)
    with pytest.raises(TorchinsError, match="sigma_h"):
        GNSS(sigma_h=0.0)
    with pytest.raises(TorchinsError, match="filter_model"):
        run(traj, model="WN")


def test_real_static_noise_source_and_its_rate(shared_data):
    src = StaticNoise.from_npz(shared_data / "static" / "adis16405_imu2.npz")
    model = ImuModel(gyro=WN(1e-5) + AR1(0.999, 1e-10), accel=WN(1e-3) + AR1(0.999, 1e-8))
    r = monte_carlo(figure_eight(duration=5.0, freq=100.0), truth=src, filter_model=model, aiding=GNSS(), n_runs=3,
                    seed=0)
    assert bool(torch.isfinite(r.covariance).all()) and float(r.orientation_error.abs().max()) > 0
    with pytest.raises(TorchinsError, match="truth.freq"):
        monte_carlo(figure_eight(duration=5.0, freq=200.0), truth=src, filter_model=model, aiding=GNSS(), n_runs=3,
                    seed=0)


def test_gnss_plan_and_noise_streams():
    t = np.arange(0, 1001) / 100.0
    g = GNSS(rate=2.0, outages=[Outage(2.0, 3.5), (8.0, 8.6)])
    plan = g.plan_times(t, 100.0)
    want = [k for k in range(0, 1001, 50) if not (200 <= k < 350 or 800 <= k < 860)]
    assert plan.epochs.tolist() == want and plan.index.tolist() == [k // 50 for k in want]
    # a fix's noise depends only on (seed, replicate, fix number): not on outages, batch or other channels
    n1 = g.noise(3, [4, 9], plan.index)
    n2 = GNSS(rate=2.0, velocity=True, baro=1.0).noise(3, [9], plan.index)
    torch.testing.assert_close(n2[0, :, :3], n1[1], rtol=0, atol=0)
    assert n2.shape == (1, len(want), 7)
    z = GNSS(rate=2.0).noise(3, list(range(300)), np.arange(40)) / torch.tensor([1.0, 1.0, 2.0])
    assert abs(float(z.mean())) < 4 / np.sqrt(z.numel()) and abs(float(z.var()) - 1) < 4 * np.sqrt(2 / z.numel())


def test_progress_reports(traj):
    seen = []
    run(traj, n_runs=5, chunk_size=2, progress=lambda done, total: seen.append((done, total)))
    assert seen[-1] == (5, 5) and all(b == 5 for _, b in seen) and len(seen) >= 3


def test_gradients_wrt_filter_parameters():
    """d(mean NEES)/d(AR1 phi, AR1 sigma2, WN sigma2) of the gyro model, checked by finite differences."""
    traj = figure_eight(duration=0.5, freq=100.0)
    truth = ImuModel(gyro=WN(1e-4) + AR1(0.9, 1e-5), accel=WN(1e-3))
    gnss = GNSS(rate=10.0, sigma_h=0.05, sigma_v=0.05)

    def loss(phi, s2, w):
        model = ImuModel(gyro=WN(w) + AR1(phi, s2), accel=WN(1e-3))
        r = monte_carlo(traj, truth=truth, filter_model=model, aiding=gnss, n_runs=3, seed=2, output_rate=10.0,
                        p0=InitialError(position=0.05, velocity=0.05, attitude=0.01))
        return metrics.nees(r).mean() + r.orientation_error.pow(2).sum() * 1e4

    args = tuple(torch.tensor(v, requires_grad=True) for v in (0.9, 1e-5, 1e-4))
    with intra_op_threads(1):  # the backward pass runs outside monte_carlo's own thread setting
        assert torch.autograd.gradcheck(loss, args, eps=1e-8, atol=1e-6, rtol=1e-4)
        g = torch.autograd.grad(loss(*args), args)
    assert all(float(x.abs()) > 0 for x in g)


def test_compiled_torch_step_equals_the_eager_filter():
    """`compile=True` (torch.compile of the propagation; CUDA graphs on a GPU) changes rounding only."""
    traj = figure_eight(duration=5.0, freq=100.0, altitude_amplitude=3.0)
    kw = dict(n_runs=3, backend="torch", output_rate=10.0)
    eager = run(traj, **kw)
    comp = run(traj, compile=True, **kw)
    assert comp.metadata["config"]["compile"] is True
    for k in ARRAYS:
        torch.testing.assert_close(getattr(comp, k), getattr(eager, k), rtol=1e-10, atol=1e-12, msg=k)
    with pytest.raises(TorchinsError, match="compile"):
        run(traj, compile=True, backend="native")


def test_a_step_that_reuses_its_output_buffers_gives_the_same_results(monkeypatch):
    """CUDA graphs write each step's outputs into the same static buffers: a step whose results live in buffers
    rewritten by the next call (as there) must give the eager results, outputs between fixes included."""
    import torchins.montecarlo as mc

    def buffered_step(ekf, device):
        buffers = None

        def step(st, gyro, accel):
            nonlocal buffers
            new = ekf.propagate(st, gyro, accel)
            if buffers is None:
                buffers = type(new)(*(t.clone() for t in new))
            for b, t in zip(buffers, new):
                b.copy_(t)
            return buffers

        return step

    traj = figure_eight(duration=5.0, freq=100.0, altitude_amplitude=3.0)
    # 10 Hz outputs, 2 Hz fixes, an outage; one worker as `compile` takes, so that both runs step the same
    # batch (batched kernels may round differently by batch size on some CPUs)
    kw = dict(n_runs=3, backend="torch", output_rate=10.0, workers=1)
    # the eager filter stepped sample by sample, as a compiled step is (not batched over time)
    monkeypatch.setattr(mc, "_compiled_step", lambda ekf, device: lambda st, gyro, accel: ekf.propagate(st, gyro, accel))
    eager = run(traj, compile=True, **kw)
    monkeypatch.setattr(mc, "_compiled_step", buffered_step)
    reused = run(traj, compile=True, **kw)
    for k in ARRAYS:
        assert torch.equal(getattr(reused, k), getattr(eager, k)), k


def test_torch_shared_gain_mode_equals_the_native_one(traj):
    """The shared-gain mode of the torch filter (any device and dtype) against the compiled filter's, on every
    process type with velocity, baro and an outage; auto picks torch where the compiled filter cannot run."""
    from torchins.native import unavailable

    if unavailable():
        pytest.skip(f"native kernels unavailable: {unavailable()}")
    kw = dict(n_runs=10, shared_gain=True, output_rate=10.0)
    native, ours = run(traj, backend="native", **kw), run(traj, backend="torch", **kw)
    assert ours.metadata["config"]["backend"] == "torch" and ours.metadata["config"]["shared_gain"] is True
    for k in ARRAYS:
        x = getattr(native, k)
        torch.testing.assert_close(getattr(ours, k), x, rtol=1e-9, atol=1e-9 * float(x.abs().max()), msg=k)
    assert torch.equal(ours.covariance, ours.covariance[:1].expand_as(ours.covariance))
    single = run(traj, dtype=torch.float32, **kw)
    assert single.metadata["config"]["backend"] == "torch"
    err = (single.position_error.double() - native.position_error).abs().max()
    assert float(err) < 1e-3 * float(native.position_error.abs().max())


def test_loading_a_file_that_is_not_a_result_says_why(tmp_path):
    bad = tmp_path / "run.npz"
    bad.write_text("not an archive")
    with pytest.raises(TorchinsError, match=r"MonteCarloResult.load: .*run.npz: cannot read as an .npz file \(not a zip"):
        MonteCarloResult.load(bad)
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(TorchinsError, match="missing entries"):
        MonteCarloResult.load(tmp_path / "other.npz")


def test_run_options_are_validated_and_physics_is_keyword_only(traj):
    for kw, field in ((dict(chunk_size=0), "chunk_size"), (dict(time_chunk=1.5), "time_chunk"),
                      (dict(workers=0), "workers"), (dict(first_run=-1), "first_run"), (dict(device="gpu0"), "device"),
                      (dict(dtype=torch.int32), "dtype"), (dict(progress="yes"), "progress"),
                      (dict(divergence="ignore"), "divergence"), (dict(shared_gain=1), "shared_gain")):
        with pytest.raises(TorchinsError, match=f"RunOptions: {field} = "):
            RunOptions(**kw)
    assert RunOptions(device="cpu").device == torch.device("cpu")
    with pytest.raises(TorchinsError, match="RunOptions.*chunks"):
        monte_carlo(traj, truth=RICH, filter_model=RICH, aiding=GNSS(), n_runs=1, seed=0, options=dict(chunks=3))
    with pytest.raises(TypeError):  # truth and filter_model cannot be swapped by position
        monte_carlo(traj, RICH, RICH, GNSS(), n_runs=1, seed=0)
    with pytest.raises(TorchinsError, match="options"):
        monte_carlo(traj, truth=RICH, filter_model=RICH, aiding=GNSS(), n_runs=1, seed=0, options="fast")
    short = figure_eight(duration=1.0, freq=100.0)
    with pytest.warns(DeprecationWarning, match="aiding"):
        old = monte_carlo(short, truth=RICH, filter_model=RICH, gnss=GNSS(), n_runs=1, seed=0)
    new = monte_carlo(short, truth=RICH, filter_model=RICH, aiding=GNSS(), n_runs=1, seed=0)
    assert torch.equal(old.position_error, new.position_error)
    with pytest.raises(TorchinsError, match="gnss"):
        monte_carlo(short, truth=RICH, filter_model=RICH, aiding=GNSS(), gnss=GNSS(), n_runs=1, seed=0)
