"""Tuning of filter sensor models through the EKF (torchins.tuning, experimental)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import yaml
from body_velocity import BodyVelocity
from test_ekf import dense_F

from torchins import generators
from torchins.aiding import GNSS
from torchins.ekf import ErrorStateEKF, InitialError, make_state
from torchins.errors import TorchinsError
from torchins.filters import TorchFilter
from torchins.loop import Recorder, run_replicates
from torchins.metrics import nees
from torchins.montecarlo import initial_errors, monte_carlo
from torchins.options import RunOptions
from torchins.processes import AR1, WN, SensorModel
from torchins.statespace import ImuModel, build_state_space
from torchins.tuning import LearnableModel, Loss, TuningProblem, apply_gradients, as_losses, project, run_losses, train

TRUTH = ImuModel(gyro="WN(sigma2=1e-6) + AR1(phi=0.99, sigma2=1e-8)", accel="WN(sigma2=1e-4)")
# a filter model exercising every branch of the propagation: RW and QN states (QN's cross covariance),
# per-axis accelerometer white noise (rotated process noise) and an accelerometer AR1
RICH = ImuModel(gyro="WN(sigma2=2e-6) + QN(q2=1e-7) + AR1(phi=0.95, sigma2=3e-8) + RW(gamma2=1e-11)",
                accel=["WN(sigma2=1e-4) + AR1(phi=0.999, sigma2=1e-9)", "WN(sigma2=2e-4) + AR1(phi=0.999, sigma2=1e-9)",
                       "WN(sigma2=3e-4) + AR1(phi=0.999, sigma2=1e-9)"])
ALL_LOSSES = ["nll", "nll@outage", "mse:orientation@outage", "mse:position@all", "innovation"]


@pytest.fixture(scope="module")
def small():
    """8 s figure-eight at 50 Hz, 1 Hz GNSS with an outage from 3 to 6 s."""
    traj = generators.figure_eight(duration=8.0, freq=50.0)
    gnss = GNSS(outages=[(3.0, 6.0)])
    return traj, gnss, TuningProblem(traj, gnss, TRUTH, p0=InitialError())


def test_run_reproduces_monte_carlo(small):
    traj, gnss, _ = small
    problem = TuningProblem(traj, gnss, TRUTH, p0=InitialError())
    ref = monte_carlo(traj, truth=TRUTH, filter_model=RICH, aiding=gnss, n_runs=3, seed=11,
                      options=RunOptions(chunk_size=3, progress=False))
    out = run_losses(problem, RICH, [0, 1, 2], 11, ALL_LOSSES, collect=True, checkpoint=None)
    rec = out.records
    assert torch.allclose(rec["times"], ref.times.double())
    assert (rec["position_error"] - ref.position_error).abs().max() < 1e-9
    assert (rec["orientation_error"] - ref.orientation_error).abs().max() < 1e-12
    sd = torch.sqrt(torch.diagonal(ref.covariance, dim1=-2, dim2=-1))
    assert ((rec["covariance"] - ref.covariance).abs() / (sd[..., :, None] * sd[..., None, :])).max() < 1e-9
    # the losses against an independent evaluation from the monte_carlo result
    L = torch.linalg.cholesky(ref.covariance)
    nll = 0.5 * (nees(ref) + 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1) + 6 * math.log(2 * math.pi))
    t = ref.times.numpy()
    inside = torch.as_tensor((t >= 3.0) & (t < 6.0))
    assert out.values["nll"] == pytest.approx(float(nll.mean()), rel=1e-9)
    assert out.values["nll@outage"] == pytest.approx(float(nll[:, inside].mean()), rel=1e-9)
    e_o = (ref.orientation_error ** 2).sum(-1)
    assert out.values["mse:orientation@outage"] == pytest.approx(float(e_o[:, inside].mean()), rel=1e-9)
    assert out.values["mse:position@all"] == pytest.approx(float((ref.position_error ** 2).sum(-1).mean()), rel=1e-9)


def test_several_aiding_sources_run_as_in_the_time_loop_and_differentiate(small):
    """Tuning runs the problem's whole aiding list as the Monte-Carlo time loop does (here in other chunks), and
    differentiates through a state-dependent Jacobian: gradient against central finite differences."""
    traj, gnss, _ = small
    aiding = [gnss, BodyVelocity()]
    problem = TuningProblem(traj, aiding, TRUTH, p0=InitialError())
    rec = Recorder()
    ekf = ErrorStateEKF(build_state_space(RICH), problem.problem.dt, problem.problem.gravity)
    run_replicates(problem.problem, TorchFilter(problem.problem, ekf), [0, 1], problem.noise, 3, time_chunk=7,
                   observers=[rec])
    ref = rec.result()
    out = run_losses(problem, RICH, [0, 1], 3, ["nll"], collect=True)
    assert (out.records["orientation_error"] - ref["orientation_error"]).abs().max() < 1e-12
    assert (out.records["position_error"] - ref["position_error"]).abs().max() < 1e-9
    model = LearnableModel(TRUTH, tie_axes=True)
    model.zero_grad()
    losses = ["innovation", "nll"]
    run_losses(problem, model, [0, 1], 3, losses, backward=True, checkpoint=9)
    g, th, h = model.theta.grad.clone(), model.theta.detach().clone(), 1e-5
    fd = torch.zeros_like(th)
    for i in range(len(th)):
        vals = []
        for s in (1.0, -1.0):
            model.set_theta(th + s * h * torch.eye(len(th), dtype=th.dtype)[i])
            vals.append(run_losses(problem, model, [0, 1], 3, losses).objective)
        fd[i] = (vals[0] - vals[1]) / (2 * h)
    model.set_theta(th)
    assert (g - fd).abs().max() < 1e-5 * fd.abs().max() and (fd.abs() > 0).all()


def test_innovation_loss_closed_form():
    """With one fix, at epoch 0, the innovation is dp + noise with covariance P0_pos + R: NLL in closed form."""
    traj = generators.static(duration=4.0, freq=20.0)
    gnss = GNSS(sigma_h=0.7, sigma_v=1.3, outages=[(0.5, 3.9)])
    p0 = InitialError(position=[1.0, 2.0, 0.5])
    problem = TuningProblem(traj, gnss, TRUTH, p0=p0)
    ids, seed = [3, 4, 5, 6], 21
    out = run_losses(problem, TRUTH, ids, seed, ["innovation"])
    dp = initial_errors(seed, ids, p0.covariance())[:, :3]
    noise = gnss.noise(seed, ids, np.array([0]))[:, 0]
    S = torch.diag(torch.tensor([1.0 + 0.49, 4.0 + 0.49, 0.25 + 1.69], dtype=torch.float64))
    nu = dp + noise  # y - p_hat = (p + noise) - (p - dp)
    expected = 0.5 * ((nu ** 2 / torch.diagonal(S)).sum(-1) + torch.logdet(S) + 3 * math.log(2 * math.pi))
    assert out.values["innovation"] == pytest.approx(float(expected.mean()), rel=1e-12)


def _dense_propagate(ekf, st, gyro, accel):
    """Reference for `ErrorStateEKF.propagate`: P' = F P F^T + Q with F and Q formed densely (B, n, n)."""
    nom = ekf.propagate_nominal(st, gyro, accel)
    _, f = ekf.corrected(st, gyro, accel)
    B, n, dt, ss = gyro.shape[0], ekf.n, ekf.dt, ekf.ss
    F = dense_F(ekf, st.R, f, nom.R.mT @ st.R)
    Q = torch.zeros(B, n, n, dtype=gyro.dtype)
    Q[:, 3:6, 3:6] = st.R @ torch.diag(dt * dt * ss.white[3:]) @ st.R.mT  # -dt R w_a
    Q[:, 6:9, 6:9] = torch.diag(dt * dt * ss.white[:3])  # -dt w_g
    Q[:, 9:, 9:] = torch.diag(ss.q)
    X = ss.selection().abs() * ss.cross  # (6, S) Cov(w, eta), QN only
    Q[:, 3:6, 9:] = -dt * st.R @ X[3:]
    Q[:, 6:9, 9:] = -dt * X[:3]
    Q[:, 9:, 3:9] = Q[:, 3:9, 9:].mT
    return make_state(nom.p, nom.v, nom.R, nom.x, F @ st.covariance() @ F.mT + Q)


def test_block_sparse_filter_gives_the_dense_losses_and_gradients(small, monkeypatch):
    """The tuning runs differentiate the block-sparse propagation of `ErrorStateEKF`: its losses and gradients
    equal those of the dense F P F^T + Q, for a model with every kind of state, checkpointed or not."""
    _, _, problem = small
    # RICH with accelerometer QN too (the cross covariance rotated into the dv rows)
    model = LearnableModel(ImuModel(gyro=RICH.gyro, accel=[s.to_string() + " + QN(q2=1e-6)" for s in RICH.accel.axes]))

    def run(**kw):
        model.zero_grad()
        out = run_losses(problem, model, [0, 1, 2], 5, ALL_LOSSES, backward=True, **kw)
        return out.values, model.theta.grad.clone()

    values, grads = run(checkpoint=7)
    monkeypatch.setattr(ErrorStateEKF, "propagate", _dense_propagate)
    dense_values, dense_grads = run(checkpoint=None)
    for name in ALL_LOSSES:
        assert values[name] == pytest.approx(dense_values[name], rel=1e-10, abs=0), name
    assert (grads - dense_grads).abs().max() < 1e-8 * dense_grads.abs().max()
    assert (dense_grads != 0).sum() >= len(grads) - 3  # the comparison covers (almost) every parameter


def _objective(problem, model, **kw):
    return run_losses(problem, model, [0, 1, 2], 5, ALL_LOSSES, **kw)


def test_gradient_matches_finite_differences(small):
    _, _, problem = small
    model = LearnableModel(RICH, tie_axes=True, freeze=["*.QN[0].*"])
    model.zero_grad()
    _objective(problem, model, backward=True, checkpoint=None)
    g = model.theta.grad.clone()
    th = model.theta.detach().clone()
    fd = torch.zeros_like(th)
    h = 1e-5
    for i in range(len(th)):
        vals = []
        for s in (1.0, -1.0):
            t = th.clone()
            t[i] += s * h
            model.set_theta(t)
            vals.append(_objective(problem, model).objective)
        fd[i] = (vals[0] - vals[1]) / (2 * h)
    model.set_theta(th)
    assert (g - fd).abs().max() < 1e-5 * fd.abs().max()
    assert (fd.abs() > 0).all()


def test_checkpointing_is_exact_and_windows_truncate(small):
    _, _, problem = small
    model = LearnableModel(TRUTH, tie_axes=True)
    grads, objs = {}, {}
    settings = {"plain": dict(checkpoint=None), "ckpt": dict(checkpoint=7),
                "one window": dict(window=100.0, checkpoint=0), "windows": dict(window=2.0, checkpoint=13)}
    for name, kw in settings.items():
        model.zero_grad()
        objs[name] = _objective(problem, model, backward=True, **kw).objective
        grads[name] = model.theta.grad.clone()
    # memory controls never change the forward values: checkpointing and a single window compute the same terms
    # (equal to rounding: on some CPUs the recomputed segments take other vector kernels), several windows only
    # sum the same terms in another order
    assert objs["ckpt"] == pytest.approx(objs["plain"], rel=1e-13, abs=0)
    assert objs["one window"] == pytest.approx(objs["plain"], rel=1e-13, abs=0)
    assert objs["windows"] == pytest.approx(objs["plain"], rel=1e-12)
    assert (grads["ckpt"] - grads["plain"]).abs().max() < 1e-12 * grads["plain"].abs().max()
    assert (grads["one window"] - grads["plain"]).abs().max() < 1e-12 * grads["plain"].abs().max()
    # truncation drops the dependence of each window's start on the parameters: a different gradient
    assert (grads["windows"] - grads["plain"]).abs().max() > 1e-3 * grads["plain"].abs().max()
    # burn-in: no loss before `start`, and the value equals that of an untruncated run from `start`
    a = run_losses(problem, model, [0, 1], 5, ["nll"], start=4.0)
    b = run_losses(problem, model, [0, 1], 5, ["nll"], start=4.0, backward=True, checkpoint=5)
    assert a.objective == pytest.approx(b.objective, rel=1e-12)
    assert a.objective != pytest.approx(run_losses(problem, model, [0, 1], 5, ["nll"]).objective, rel=1e-3)


@pytest.mark.parametrize("ar1", ["variance", "sigma2"])
def test_learnable_model_round_trip(ar1):
    m = LearnableModel(RICH, ar1=ar1)
    back = m.export()
    for a, b in zip(back.channels(), RICH.channels()):
        for ta, tb in zip(a, b):
            assert type(ta) is type(tb)
            for k in ta.param_names:
                assert float(getattr(ta, k)) == pytest.approx(float(getattr(tb, k)), rel=1e-12)
    assert f"gyro.y.AR1[0].{ar1}" in m.names and "accel.z.WN[0].sigma2" in m.names
    if ar1 == "variance":  # the stationary variance sigma2 / (1 - phi^2)
        assert m.values()["gyro.x.AR1[0].variance"] == pytest.approx(3e-8 / (1 - 0.95**2), rel=1e-12)
        i = m.names.index("gyro.x.AR1[0].phi")
        t = m.theta.detach().clone()
        t[i] += 1.0  # phi moves, the stationary variance stays
        m.set_theta(t)
        ar = m.export().gyro.axes[0].terms[2]
        assert float(ar.variance) == pytest.approx(3e-8 / (1 - 0.95**2), rel=1e-12) and float(ar.phi) > 0.95


def test_learnable_model_bounds_and_names():
    m = LearnableModel(RICH)
    # any unconstrained value is a valid model (phi in [0, 1), amplitudes > 0)
    m.set_theta(torch.full_like(m.theta, 80.0))
    ex = m.export()
    assert all(0 <= float(t.phi) < 1 for s in ex.channels() for t in s if isinstance(t, AR1))
    m.set_theta(torch.full_like(m.theta, -80.0))
    assert all(float(t.sigma2) > 0 for s in m.export().channels() for t in s if isinstance(t, WN))
    # patterns: brackets are literal, frozen parameters are buffers
    f = LearnableModel(RICH, learn=["gyro.*"], freeze=["*.AR1[0].phi"])
    assert all(n.startswith("gyro.") for n in f.names) and not any("AR1[0].phi" in n for n in f.names)
    assert "gyro.x.AR1[0].phi" in f.fixed_names and "accel.x.WN[0].sigma2" in f.fixed_names
    # tied axes start at the geometric mean of the axes' amplitudes
    t = LearnableModel(RICH, tie_axes=True)
    assert t.values()["accel.xyz.WN[0].sigma2"] == pytest.approx((1e-4 * 2e-4 * 3e-4) ** (1 / 3), rel=1e-12)
    # the differentiable model carries the graph back to theta
    s2 = t.imu_model().accel.axes[0].terms[0].sigma2
    s2.backward()
    assert t.theta.grad[t.names.index("accel.xyz.WN[0].sigma2")] == pytest.approx(float(s2.detach()), rel=1e-12)


def test_learnable_model_errors():
    with pytest.raises(TorchinsError, match="every parameter set"):
        LearnableModel(ImuModel(gyro="WN + AR1", accel="WN(sigma2=1)"))
    with pytest.raises(TorchinsError, match="same processes on the three axes"):
        LearnableModel(ImuModel(gyro=["WN(sigma2=1)", "WN(sigma2=1)", "RW(gamma2=1)"], accel="WN(sigma2=1)"),
                       tie_axes=True)
    with pytest.raises(TorchinsError, match="learn"):
        LearnableModel(TRUTH, learn="gyro.*")


def test_project_avlr_onto_gauss_markov():
    avlr = ImuModel(gyro="WN(sigma2=1e-8) + RW(gamma2=1e-11)", accel="WN(sigma2=2.5e-9)")
    p = project(avlr, ("WN + 2*AR1", "WN"), max_scale=2**16)
    assert p.accel == avlr.accel  # same structure: copied
    wn, a1, a2 = p.gyro.axes[0].terms
    assert float(wn.sigma2) == pytest.approx(1e-8, rel=0.05)
    tau = torch.tensor([2.0**j for j in range(1, 17)], dtype=torch.float64)
    nu = avlr.gyro.axes[0].haar_wv(tau)
    for ar in (a1, a2):  # both alive, correlation times within the fitted scales
        assert float((ar.haar_wv(tau) / nu).max()) > 0.01
        assert -1.0 / math.log(float(ar.phi)) <= 2**16 / 4 * (1 + 1e-9)
    assert float(a1.phi) < float(a2.phi)
    # at short scales the projection keeps the source's WV (where the random walk acts like the AR1s)
    assert (p.gyro.axes[0].haar_wv(tau[:8]) / nu[:8] - 1).abs().max() < 0.05


def test_apply_gradients_skips_non_finite_and_clips():
    m = LearnableModel(TRUTH)
    opt = torch.optim.SGD([m.theta], lr=1.0)
    before = m.theta.detach().clone()
    m.theta.grad = torch.full_like(m.theta, math.nan)
    assert apply_gradients(m, opt, clip=1.0) == (False, pytest.approx(math.nan, nan_ok=True))
    assert torch.equal(m.theta.detach(), before) and m.theta.grad is None
    m.theta.grad = torch.full_like(m.theta, 3.0)
    stepped, norm = apply_gradients(m, opt, clip=0.5)
    assert stepped and norm == pytest.approx(3.0 * math.sqrt(len(before)))
    assert float((before - m.theta.detach()).norm()) == pytest.approx(0.5)  # one SGD step of the clipped norm


def test_train_improves_validation_and_keeps_the_best(small):
    traj, gnss, problem = small
    # only the gyro white noise is wrong, 1000x too large (on this short flight a smaller error hardly moves the
    # objective past the validation runs' own noise), and only it is learned
    wrong = ImuModel(gyro="WN(sigma2=1e-3) + AR1(phi=0.99, sigma2=1e-8)", accel="WN(sigma2=1e-4)")
    model = LearnableModel(wrong, learn=["gyro.*WN*"], tie_axes=True)
    seen = []
    res = train(model, problem, ["nll", "mse"], train_runs=4, val_runs=4, train_seed=3, val_seed=4, iterations=4,
                lr=0.3, lr_decay=0.5, patience=2, checkpoint=50, progress=seen.append)
    assert len(seen) == len(res.history)
    assert [h["lr"] for h in res.history[1:3]] == pytest.approx([0.3, 0.15])  # the lr each step was taken with
    vals = [h["val_objective"] for h in res.history]
    assert res.best_objective == min(vals) < vals[0]
    assert res.losses[1].scale == pytest.approx(res.history[0]["val"]["mse:orientation@outage"])
    assert model.theta.detach().tolist() == pytest.approx(res.history[res.best_iteration]["theta"])
    # the white noise comes down
    assert model.values()["gyro.xyz.WN[0].sigma2"] < 1e-3
    with pytest.raises(TorchinsError, match="disjoint"):
        train(model, problem, ["nll"], train_seed=7, val_seed=7)


def test_losses_parse_and_reject_bad_input():
    assert [x.name for x in as_losses(["nll", "mse", "innovation", "nll@outage", "mse:position@all"])] == \
        ["nll", "mse:orientation@outage", "innovation", "nll@outage", "mse:position@all"]
    assert Loss.parse({"kind": "mse", "quantity": "position", "weight": 2.0}).weight == 2.0
    for bad in ("nlll", "innovation@outage", "mse:speed", {"kind": "nll", "weight": -1}):
        with pytest.raises(TorchinsError):
            Loss.parse(bad)
    with pytest.raises(TorchinsError, match="distinct"):
        as_losses(["nll", "nll"])


def test_run_rejects_bad_input(small):
    _, _, problem = small
    with pytest.raises(TorchinsError, match="start"):
        run_losses(problem, TRUTH, [0], 1, ["nll"], start=100.0)
    with pytest.raises(TorchinsError, match="outage"):
        run_losses(problem, TRUTH, [0], 1, ["nll@outage"], start=6.5)
    with pytest.raises(TorchinsError, match="window"):
        run_losses(problem, TRUTH, [0], 1, ["nll"], window=-1.0)


def test_tune_command_writes_model_history_and_figure(tmp_path):
    from torchins.tuning import tune_command

    cfg = {
        "name": "tiny",
        "trajectory": {"generator": "figure_eight", "duration": 8, "freq": 50},
        "gnss": {"outages": [[3, 6]]},
        "truth": {"gyro": TRUTH.gyro.to_string(), "accel": TRUTH.accel.to_string()},
        "filters": {"true": "truth"},
        "tuning": {"init": {"gyro": "WN(sigma2=1e-5) + AR1(phi=0.9, sigma2=1e-8)", "accel": "WN(sigma2=1e-4)"},
                   "learn": ["gyro.*"], "tie_axes": True, "losses": ["nll"], "iterations": 2,
                   "train": {"runs": 3, "seed": 5}, "validation": {"runs": 3, "seed": 6}, "lr": 0.2},
    }
    path = tmp_path / "tune.yaml"
    path.write_text(yaml.safe_dump(cfg))
    text = tune_command(path, out=tmp_path / "out", progress=False)
    assert "tuned tiny" in text
    doc = yaml.safe_load((tmp_path / "out" / "tuned_model.yaml").read_text())
    tuned = ImuModel(gyro=doc["tuned"]["gyro"], accel=doc["tuned"]["accel"])
    assert isinstance(tuned.gyro, SensorModel) and isinstance(tuned.gyro.axes[0].terms[1], AR1)
    assert doc["validation"]["tuned"]["nll"] <= doc["validation"]["start"]["nll"]
    assert (tmp_path / "out" / "learning_curve.png").stat().st_size > 1000
    assert (tmp_path / "out" / "history.json").exists()
    cfg["tuning"]["init"] = "gmwm"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(TorchinsError, match="calibration.methods"):
        tune_command(path, out=tmp_path / "out2", progress=False)


def test_static_recordings_feed_the_run(shared_data):
    from torchins.noise import StaticNoise
    from torchins.scenario import RecordingPool

    pool = RecordingPool([StaticNoise.from_npz(shared_data / "static" / f"adis16405_imu{i}.npz") for i in (5, 6)])
    traj = generators.figure_eight(duration=3.0, freq=100.0)
    gnss = GNSS()
    model = ImuModel(gyro="WN(sigma2=5e-5) + AR1(phi=0.9999, sigma2=1e-12)", accel="WN(sigma2=2.5e-3)")
    ref = monte_carlo(traj, truth=pool, filter_model=model, aiding=gnss, n_runs=2, seed=8,
                      options=RunOptions(chunk_size=2, progress=False))
    out = run_losses(TuningProblem(traj, gnss, pool), model, [0, 1], 8, ["nll"], collect=True)
    assert (out.records["orientation_error"] - ref.orientation_error).abs().max() < 1e-12


def test_learnable_model_near_unit_root_ar1_under_float32_default():
    """An AR1 at phi ~ 1 (a random walk in disguise) keeps a finite stationary variance whatever the default dtype."""
    before = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)
    try:
        m = LearnableModel(ImuModel(gyro="WN(sigma2=1e-8) + AR1(phi=0.9999999999999, sigma2=1e-12)",
                                    accel="WN(sigma2=1)"))
    finally:
        torch.set_default_dtype(before)
    ar = m.export().gyro.axes[0].terms[1]
    assert float(ar.sigma2) == pytest.approx(1e-12, rel=1e-9) and math.isfinite(m.values()["gyro.x.AR1[0].variance"])
