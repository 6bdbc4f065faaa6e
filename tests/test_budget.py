"""Error budget: the split over sources against an IMU-rate joint recursion, the filter's own covariance for a
true model, and Monte Carlo with one source at a time."""
import numpy as np
import pytest
import torch
from scipy import stats

from torchins import GNSS, ImuModel, InitialError, generators, monte_carlo, so3
from torchins.budget import QUANTITIES, error_budget, outage_windows
from torchins.ekf import ErrorStateEKF
from torchins.imu import GRAVITY, imu_from_trajectory, reference_states
from torchins.montecarlo import intra_op_threads
from torchins.noise import ImuNoise
from torchins.options import RunOptions
from torchins.statespace import build_state_space

SIGN = torch.tensor([-1.0] * 6 + [1.0] * 3, dtype=torch.float64)
# every process with variance, on both sensors (per-sample parameters at 100 Hz)
RICH = ImuModel("WN(sigma2=1e-6) + QN(q2=4e-7) + AR1(phi=0.998, sigma2=4e-10) + RC(sigma2=1e-7)",
                "WN(sigma2=1e-4) + AR1(phi=0.9995, sigma2=1e-8) + RW(gamma2=1e-10)")
RICH_FILTER = ImuModel("WN(sigma2=2e-6) + RW(gamma2=1e-11)",
                       "WN(sigma2=1e-4) + QN(q2=1e-5) + AR1(phi=0.999, sigma2=2e-8)")
AIDING = GNSS(rate=1, sigma_h=1.0, sigma_v=2.0, velocity=True, sigma_vel=0.2, baro=3.0, outages=[(5, 9)])
P0 = InitialError(position=1.0, velocity=0.1, attitude=0.01)


def joint_recursion(traj, truth, filter_model, gnss, p0, output_rate):
    """Independent reference at the IMU rate: the filter's covariance and gains from `ErrorStateEKF` on the
    noise-free reference (as the shared-gain Monte Carlo runs it), and the actual error covariance of the dense
    augmented state [d, filter estimate, truth states] with all sources at once. Returns (total (E, 9, 9),
    filter covariance (E, 9, 9)) of the reported errors."""
    g, dt, freq = GRAVITY, float(traj.dt), float(traj.freq)
    ss_f, ss_t = build_state_space(filter_model), build_state_space(truth)
    ekf = ErrorStateEKF(ss_f, dt, g)
    gyro, accel = imu_from_trajectory(traj, g)
    p, v, R = reference_states(traj)
    t = traj.t.numpy()
    K = p.shape[0]
    plan = gnss.plan_times(t[:K], freq, span=(t[0], t[-1]))
    H = ekf.measurement_matrix(gnss)
    Rm = torch.diag(torch.tensor(gnss.sigmas(), dtype=torch.float64) ** 2)
    y_true = gnss.h(p[plan.epochs], v[plan.epochs], R[plan.epochs])
    fix_at = {int(k): j for j, k in enumerate(plan.epochs)}
    m_out = round(freq / output_rate)
    P0m = torch.as_tensor(p0.covariance())
    st = ekf.initial(p[:1], v[:1], R[:1], P0m)
    Sf, St = ss_f.n, ss_t.n
    nz = 9 + Sf + St
    Z = torch.zeros(nz, nz, dtype=torch.float64)
    Z[:9, :9] = P0m
    Z[9 + Sf :, 9 + Sf :] = torch.diag(ss_t.p0)
    Cf, Ct = ss_f.selection(), ss_t.selection()
    # joint covariance of the per-sample noises [w (6), eta (St)]
    X = torch.zeros(6, St, dtype=torch.float64)
    X[ss_t.channel, torch.arange(St)] = ss_t.cross
    Qw = torch.cat([torch.cat([torch.diag(ss_t.white), X], 1), torch.cat([X.T, torch.diag(ss_t.q)], 1)], 0)
    A = torch.zeros(nz, nz, dtype=torch.float64)
    A[9 : 9 + Sf, 9 : 9 + Sf] = torch.diag(ss_f.phi)
    A[9 + Sf :, 9 + Sf :] = torch.diag(ss_t.phi)
    totals, fcovs = [], []

    def event(st, Z, k):
        if k in fix_at:
            j = fix_at[k]
            st, Kg = ekf.update(st, gnss, y_true[j : j + 1], Rm, H)[:2]
            Kg, Hn = Kg[0], H[:, :9]
            T = torch.eye(nz, dtype=torch.float64)
            T[:9, :9] -= Kg[:9] @ Hn
            T[9 : 9 + Sf, :9] = Kg[9:] @ Hn
            L = torch.zeros(nz, len(plan.rows), dtype=torch.float64)
            L[:9], L[9 : 9 + Sf] = -Kg[:9], Kg[9:]
            Z = T @ Z @ T.T + L @ Rm @ L.T
        if k % m_out == 0:
            totals.append(Z[:9, :9] * SIGN[:, None] * SIGN)
            fcovs.append(st.nav_covariance()[0] * SIGN[:, None] * SIGN)
        return st, Z

    st, Z = event(st, Z, 0)
    for k in range(K - 1):
        w, f = ekf.corrected(st, gyro[k : k + 1], accel[k : k + 1])
        Fnn = ekf.transition_nav(st.R, f, so3.exp(w * dt).mT)[0]
        B = torch.zeros(9, 6, dtype=torch.float64)
        B[3:6, 3:6] = -dt * st.R[0]
        B[6:9, 0:3] = -dt * torch.eye(3, dtype=torch.float64)
        A[:9, :9], A[:9, 9 : 9 + Sf], A[:9, 9 + Sf :] = Fnn, -B @ Cf, B @ Ct
        G = torch.zeros(nz, 6 + St, dtype=torch.float64)
        G[:9, :6] = B
        G[9 + Sf :, 6:] = torch.eye(St, dtype=torch.float64)
        Z = A @ Z @ A.T + G @ Qw @ G.T
        st = ekf.propagate(st, gyro[k : k + 1], accel[k : k + 1])
        st, Z = event(st, Z, k + 1)
    return torch.stack(totals), torch.stack(fcovs)


@pytest.fixture(autouse=True)
def one_thread():
    # tiny matrices: several intra-op threads only synchronise (and crawl on a shared machine)
    with intra_op_threads(1):
        yield


@pytest.fixture(scope="module")
def short_flight():
    # 1199 IMU samples: the last 49 after the last output fall outside every segment
    return generators.figure_eight(duration=12.0, freq=100.0, altitude=50.0, altitude_amplitude=5.0)


def test_sources_sum_to_the_joint_recursion_for_a_mismatched_filter(short_flight):
    b = error_budget(short_flight, truth=RICH, filter_model=RICH_FILTER, gnss=AIDING, p0=P0, output_rate=2.0,
                     segments_per_chunk=7)
    total, fcov = joint_recursion(short_flight, RICH, RICH_FILTER, AIDING, P0, output_rate=2.0)
    assert b.covariance.shape == (len(b.sources), 24, 9, 9) and b.times[-1] == pytest.approx(11.5)
    assert set(b.sources) >= {"gyro.x.QN[0]", "gyro.z.RC[0]", "accel.y.RW[0]", "accel.z.WN", "gnss.position",
                              "gnss.velocity", "gnss.baro", "initial"}
    scale = total.flatten(1).abs().amax(1)[:, None, None]
    assert ((b.total - total).abs() / scale).max() < 1e-10
    assert ((b.filter_covariance - fcov).abs() / scale).max() < 1e-10
    # every source's covariance is a covariance
    assert torch.linalg.eigvalsh(0.5 * (b.covariance + b.covariance.mT)).min() > -1e-12 * scale.max()
    # the mismatched filter is not consistent: its claim differs from the actual error covariance
    assert ((b.total - b.filter_covariance).abs() / scale).max() > 1e-2


def test_a_true_model_filter_covariance_is_the_actual_error_covariance(short_flight):
    b = error_budget(short_flight, truth=RICH, filter_model=RICH, gnss=AIDING, p0=P0, output_rate=1.0)
    _, fcov = joint_recursion(short_flight, RICH, RICH, AIDING, P0, output_rate=1.0)
    scale = fcov.flatten(1).abs().amax(1)[:, None, None]
    assert ((b.total - fcov).abs() / scale).max() < 1e-9
    sh = b.shares(outage_windows(b))
    assert sh.windows == ("before", "in", "after") and sh.quantities == tuple(QUANTITIES)
    np.testing.assert_allclose(sh.share.sum(0), 1.0, rtol=1e-12)
    # the IMU's share of the horizontal position error grows in the outage
    imu_rows = [i for i, s in enumerate(sh.sources) if s.startswith(("gyro", "accel"))]
    assert sh.share[imu_rows, 1, 0].sum() > 2 * sh.share[imu_rows, 0, 0].sum()


class OneAxis:
    """Noise source: `model` sampled on one axis of one sensor, the five other channels noise-free."""

    freq = None

    def __init__(self, sensor: str, axis: int, model, start: str = "stationary"):
        self.inner, self.sensor, self.axis = ImuNoise(**{sensor: model}, start=start), sensor, axis

    def __repr__(self):
        return f"OneAxis({self.sensor}, {self.axis}, {self.inner!r})"

    def open(self, ids, seed, n_samples, dtype=torch.float64, device="cpu", **kw):
        stream = self.inner.open(ids, seed, n_samples, dtype, device, **kw)
        mask = torch.zeros(2, 3, dtype=dtype)
        mask[("gyro", "accel").index(self.sensor), self.axis] = 1.0

        class Stream:
            def next(self, T):
                g, a = stream.next(T)
                return (g * mask[0]).contiguous(), (a * mask[1]).contiguous()

        return Stream()


N_RUNS, SEED, LEVEL = 300, 11, 0.01
EPOCHS = (15.0, 22.0, 29.0, 34.0)  # s: before, in (twice) and after the outage [20, 30)


def _errors(result, at):
    e = torch.cat([result.position_error, result.velocity_error, result.orientation_error], -1)  # (N, E, 9)
    return e[:, at]


def _source_checks(traj, truth, filter_model, gnss, sources, p0=P0, start="stationary", sensor_p0="stationary"):
    """(source, epoch, component, Monte-Carlo variance, budget variance) for every source (name, noise source or
    None) and every material component: the errors of a run with only that source on, minus those of the run
    with no IMU noise (same seed: the same GNSS noise and initial errors), are that source's contribution."""
    b = error_budget(traj, truth=truth, filter_model=filter_model, gnss=gnss, p0=p0, truth_start=start,
                     sensor_p0=sensor_p0)
    at = [int(np.argmin(np.abs(b.times.numpy() - t))) for t in EPOCHS]
    kw = dict(filter_model=filter_model, aiding=gnss, n_runs=N_RUNS, seed=SEED, p0=p0, sensor_p0=sensor_p0,
              options=RunOptions(shared_gain=True))
    base = _errors(monte_carlo(traj, truth=ImuNoise(), **kw), at)
    total = b.variances.sum(0)[at]  # (4, 9)
    out = []
    for name, noise in sources:
        if noise is None:  # what every run has: the GNSS noise and the initial errors
            d = base
            budget = sum(b.variances[i] for i, s in enumerate(b.sources) if not s.startswith(("gyro", "accel")))
        else:
            d, budget = _errors(monte_carlo(traj, truth=noise, **kw), at) - base, b.variances[b.sources.index(name)]
        mc = (d * d).mean(0)  # (4, 9): the errors have mean zero
        for i in range(len(at)):
            for c in range(9):
                if budget[at[i], c] > 1e-3 * total[i, c]:  # a material share (smaller ones: second-order effects)
                    out.append((name, EPOCHS[i], c, float(mc[i, c]), float(budget[at[i], c])))
    return out


def _assert_within_chi2(checks):
    """N * mc / budget ~ chi2(N) for each check; the level is split over all checks (Bonferroni). Returns the
    sources checked."""
    alpha = LEVEL / len(checks)
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], N_RUNS) / N_RUNS
    bad = [(n, t, c, mc / bv) for n, t, c, mc, bv in checks if not lo <= mc / bv <= hi]
    assert not bad, f"outside [{lo:.3f}, {hi:.3f}]: {bad[:5]}"
    return {n for n, *_ in checks}


def test_sources_agree_with_monte_carlo_one_at_a_time_true_model():
    traj = generators.figure_eight(duration=40.0, freq=100.0)
    model = ImuModel("WN(sigma2=1e-6) + AR1(phi=0.9995, sigma2=1e-9)", "WN(sigma2=1e-4) + AR1(phi=0.9998, sigma2=4e-8)")
    gnss = GNSS(rate=1, sigma_h=1.0, sigma_v=2.0, outages=[(20, 30)])
    sources = [("gyro.z.AR1[0]", OneAxis("gyro", 2, "AR1(phi=0.9995, sigma2=1e-9)")),
               ("accel.x.AR1[0]", OneAxis("accel", 0, "AR1(phi=0.9998, sigma2=4e-8)")),
               ("gyro.x.WN", OneAxis("gyro", 0, "WN(sigma2=1e-6)")),
               ("gnss + initial", None)]
    assert _assert_within_chi2(_source_checks(traj, model, model, gnss, sources)) == {n for n, _ in sources}


def test_sources_agree_with_monte_carlo_under_the_paper_conventions():
    # zero-start truth (the first AR1 value is one innovation) and a filter told P0 = 0 for everything
    traj = generators.figure_eight(duration=40.0, freq=100.0)
    model = ImuModel("WN(sigma2=1e-6) + AR1(phi=0.9995, sigma2=1e-9)", "WN(sigma2=1e-4) + AR1(phi=0.9998, sigma2=4e-8)")
    gnss = GNSS(rate=1, sigma_h=1.0, sigma_v=2.0, outages=[(20, 30)])
    sources = [("gyro.z.AR1[0]", OneAxis("gyro", 2, "AR1(phi=0.9995, sigma2=1e-9)", start="zero")),
               ("accel.y.AR1[0]", OneAxis("accel", 1, "AR1(phi=0.9998, sigma2=4e-8)", start="zero")),
               ("gnss", None)]
    checked = _source_checks(traj, model, model, gnss, sources, p0=InitialError(0.0, 0.0, 0.0), start="zero",
                             sensor_p0="zero")
    assert _assert_within_chi2(checked) == {n for n, _ in sources}


def test_sources_agree_with_monte_carlo_one_at_a_time_mismatched_model():
    traj = generators.fixed_wing_survey(duration=40.0, freq=100.0)
    truth = ImuModel("WN(sigma2=1e-6) + QN(q2=1e-3) + AR1(phi=0.999, sigma2=2e-9)", "WN(sigma2=1e-2) + RC(sigma2=1e-4)")
    filt = ImuModel("WN(sigma2=2e-6) + RW(gamma2=1e-11)", "WN(sigma2=1e-2) + RW(gamma2=1e-9)")
    gnss = GNSS(rate=1, sigma_h=1.0, sigma_v=2.0, velocity=True, sigma_vel=0.1, outages=[(20, 30)])
    sources = [("gyro.y.QN[0]", OneAxis("gyro", 1, "QN(q2=1e-3)")),
               ("gyro.x.AR1[0]", OneAxis("gyro", 0, "AR1(phi=0.999, sigma2=2e-9)")),
               ("accel.y.RC[0]", OneAxis("accel", 1, "RC(sigma2=1e-4)")),
               ("accel.z.WN", OneAxis("accel", 2, "WN(sigma2=1e-2)")),
               ("gnss + initial", None)]
    assert _assert_within_chi2(_source_checks(traj, truth, filt, gnss, sources)) == {n for n, _ in sources}


def test_budget_command_writes_figures_table_and_arrays(tmp_path):
    from torchins.budget_command import budget_command

    b, paths = budget_command("quickstart", tmp_path, overrides=("trajectory.duration=30", "gnss.outages=[[10, 20]]"),
                              filter_name="white noise only")
    assert {p.name for p in paths} == {"budget_position.png", "budget_velocity.png", "budget_attitude.png",
                                       "budget.md", "budget.npz"}
    assert all(p.stat().st_size > 1000 for p in paths if p.suffix == ".png")
    md = (tmp_path / "budget.md").read_text()
    assert "| gyro.z.AR1[0] |" in md and "| before (%) | in (%) | after (%) |" in md
    z = np.load(tmp_path / "budget.npz")
    assert z["variances"].shape == (len(b.sources), 30, 9) and list(z["sources"]) == list(b.sources)
    # the white-noise filter ignores the AR1 biases: its claim is below the actual error in the outage
    sh = b.shares()
    assert sh.rms[1, 0] ** 2 > b.filter_covariance[10:20, 0, 0].mean() + b.filter_covariance[10:20, 1, 1].mean()


def test_budget_refuses_a_calibrated_filter(shared_data):
    from torchins import TorchinsError
    from torchins.budget_command import scenario_inputs

    with pytest.raises(TorchinsError, match="calibrated"):  # the config flies the real UAV trajectory
        scenario_inputs("configs/paper_model1_small.yaml", overrides=("instances.select=[0]",), filter_name="GMWM")


def test_budget_refuses_what_it_cannot_analyse():
    from torchins import TorchinsError

    traj = generators.figure_eight(duration=5.0, freq=50.0)
    with pytest.raises(TorchinsError, match="truth"):
        error_budget(traj, truth=ImuNoise(), filter_model=RICH, gnss=GNSS())
    with pytest.raises(TorchinsError, match="output_rate"):
        error_budget(traj, truth=RICH, filter_model=RICH, gnss=GNSS(), output_rate=0.3)
    b = error_budget(traj, truth=RICH, filter_model=RICH, gnss=GNSS())
    with pytest.raises(TorchinsError, match="no GNSS outage"):
        b.shares()


def test_budget_command_line(tmp_path, capsys):
    from torchins.cli import main

    out = tmp_path / "b"
    assert main(["budget", "quickstart", "--filter", "true model", "--out", str(out), "--set",
                 "trajectory.duration=40", "--set", "gnss.outages=[[20, 30]]"]) == 0
    cap = capsys.readouterr()
    assert "| **total RMS [m]** |" in cap.out and f"wrote {out}/: budget_position.png" in cap.err
    assert {p.name for p in out.iterdir()} >= {"budget_position.png", "budget.md", "budget.npz"}
