"""Test oracle: the filter in plain NumPy, one replicate at a time, dense matrices, loops.

Written independently of `torchins.ekf`, `torchins.statespace` and the time loop (its own state-space
construction, dense F and Q = G W G^T, its own Rodrigues formula, mechanisation, measurement rows and schedule)
and fed the same inputs (truth noise, initial errors, measurement noise), so agreement of the two checks the
batched filters. It is also the tests' speed baseline.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import torch
from scipy.spatial.transform import Rotation

from torchins.aiding import GNSS, Reference, as_gnss, integer_ratio
from torchins.ekf import initial_covariance
from torchins.processes import AR1, DR, QN, RC, RW, WN
from torchins.results import MonteCarloResult
from torchins.statespace import as_imu_model

# measured components: index into [p, v] and the sign of h
ROWS = {"pn": (0, 1.0), "pe": (1, 1.0), "pd": (2, 1.0), "vn": (3, 1.0), "ve": (4, 1.0), "vd": (5, 1.0),
        "alt": (2, -1.0)}


def _exp(w: np.ndarray) -> np.ndarray:
    t = math.sqrt(float(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if t < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(t) / t * K + (1 - math.cos(t)) / (t * t) * K @ K


def _hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


class DenseModel:
    """Sensor-error model as dense matrices: x' = Phi x + d + eta, e = C x + w, Cov([w; eta]) = W."""

    def __init__(self, model):
        model = as_imu_model(model, "oracle", "filter_model")
        phi, q, cvec, drift, x0, p0, chan, crossv = [], [], [], [], [], [], [], []
        white = np.zeros(6)
        for c, chan_model in enumerate(list(model.gyro.axes) + list(model.accel.axes)):
            for term in chan_model:
                v = {k: float(val) for k, val in term.params.items()}
                if isinstance(term, WN):
                    white[c] += v["sigma2"]
                    continue
                if isinstance(term, AR1):
                    row = (v["phi"], v["sigma2"], 1.0, 0.0, 0.0, v["sigma2"] / (1 - v["phi"] ** 2), 0.0)
                elif isinstance(term, RW):
                    row = (1.0, v["gamma2"], 1.0, 0.0, 0.0, v["gamma2"], 0.0)
                elif isinstance(term, RC):
                    row = (1.0, 0.0, 1.0, 0.0, 0.0, v["sigma2"], 0.0)
                elif isinstance(term, DR):
                    row = (1.0, 0.0, 1.0, v["omega"], v["omega"], 0.0, 0.0)
                elif isinstance(term, QN):
                    white[c] += v["q2"]
                    row = (0.0, v["q2"], -1.0, 0.0, 0.0, v["q2"], v["q2"])
                for lst, val in zip((phi, q, cvec, drift, x0, p0, crossv), row):
                    lst.append(val)
                chan.append(c)
        S = len(phi)
        self.S = S
        self.Phi = np.diag(phi) if S else np.zeros((0, 0))
        self.drift, self.x0, self.P0s = np.array(drift), np.array(x0), np.diag(p0) if S else np.zeros((0, 0))
        self.C = np.zeros((6, S))
        for j, c in enumerate(chan):
            self.C[c, j] = cvec[j]
        self.W = np.zeros((6 + S, 6 + S))
        self.W[:6, :6] = np.diag(white)
        for j, c in enumerate(chan):
            self.W[6 + j, 6 + j] = q[j]
            self.W[c, 6 + j] = self.W[6 + j, c] = crossv[j]


def oracle_filter(model: DenseModel, gyro_meas, accel_meas, p0, v0, R0, P0nav, dt, g, fixes, out_epochs):
    """Run the filter for one replicate.

    gyro_meas, accel_meas: (K-1, 3) measured IMU samples; (p0, v0, R0): nominal start; P0nav (9, 9);
    fixes: dict epoch -> list of (y (m,), H (m, n), Rm (m, m)), applied in list order; out_epochs: epochs to record.
    Returns a dict of arrays (E, ...): position p_hat, velocity v_hat, attitude R_hat, sensor states x_hat,
    covariance P (E, n, n).
    """
    S = model.S
    n = 9 + S
    p, v, R = np.array(p0, float), np.array(v0, float), np.array(R0, float)
    x = model.x0.copy()
    P = np.zeros((n, n))
    P[:9, :9] = P0nav
    P[9:, 9:] = model.P0s
    gvec = np.array([0.0, 0.0, g])
    outs = {k: [] for k in ("p", "v", "R", "x", "P")}
    wanted = set(int(k) for k in out_epochs)
    K = len(gyro_meas) + 1
    for k in range(K):
        if k > 0:
            e = model.C @ x
            w = gyro_meas[k - 1] - e[:3]
            f = accel_meas[k - 1] - e[3:]
            dR = _exp(w * dt)
            F = np.eye(n)
            F[0:3, 3:6] = dt * np.eye(3)
            F[3:6, 6:9] = -dt * R @ _hat(f)
            F[3:6, 9:] = -dt * R @ model.C[3:]
            F[6:9, 6:9] = dR.T
            F[6:9, 9:] = -dt * model.C[:3]
            F[9:, 9:] = model.Phi
            G = np.zeros((n, 6 + S))
            G[3:6, 3:6] = -dt * R
            G[6:9, 0:3] = -dt * np.eye(3)
            G[9:, 6:] = np.eye(S)
            P = F @ P @ F.T + G @ model.W @ G.T
            p, v, R = p + v * dt, v + (R @ f + gvec) * dt, R @ dR
            x = model.Phi @ x + model.drift
        for y, H, Rm in fixes.get(k, ()):
            h = H[:, :6] @ np.concatenate([p, v])
            Sm = H @ P @ H.T + Rm
            cf = scipy.linalg.cho_factor(Sm, lower=True)
            Kg = scipy.linalg.cho_solve(cf, H @ P).T
            A = np.eye(n) - Kg @ H
            P = A @ P @ A.T + Kg @ Rm @ Kg.T
            P = 0.5 * (P + P.T)
            dx = Kg @ (y - h)
            p, v, R, x = p + dx[0:3], v + dx[3:6], R @ _exp(dx[6:9]), x + dx[9:]
        if k in wanted:
            for key, val in zip(("p", "v", "R", "x", "P"), (p, v, R, x, P)):
                outs[key].append(np.array(val))
    return {k: np.array(v) for k, v in outs.items()}


def _rows_matrix(rows, n: int) -> np.ndarray:
    """H (m, n) of position/velocity components `rows`."""
    H = np.zeros((len(rows), n))
    for i, r in enumerate(rows):
        j, s = ROWS[r]
        H[i, j] = s
    return H


def oracle_monte_carlo(trajectory, truth, filter_model, aiding, n_runs, seed, output_rate=1.0, p0=None,
                       gravity=None, first_run=0) -> MonteCarloResult:
    """Same inputs and outputs as `torchins.monte_carlo` (float64, CPU), one replicate after another. aiding: a
    GNSS, or a list of measurements of position/velocity components (their `rows()` among `ROWS`), applied in
    list order where several are due."""
    from torchins import imu
    from torchins.montecarlo import as_noise_source, initial_errors, perturbed_start

    aiding = [as_gnss(a) if isinstance(a, (GNSS, dict)) else a
              for a in (aiding if isinstance(aiding, (list, tuple)) else [aiding])]
    model = DenseModel(filter_model)
    g = float(imu.GRAVITY if gravity is None else gravity)
    freq, dt = float(trajectory.freq), float(trajectory.dt)
    gyro, accel = (np.asarray(torch.as_tensor(a, dtype=torch.float64))
                   for a in imu.imu_from_trajectory(trajectory, g))
    p_ref, v_ref, R_ref = (torch.as_tensor(a, dtype=torch.float64) for a in imu.reference_states(trajectory))
    K = p_ref.shape[0]
    t_all = np.asarray(torch.as_tensor(trajectory.t, dtype=torch.float64))
    t = t_all[:K]
    out_epochs = np.arange(0, K, integer_ratio("oracle", "output_rate", output_rate, freq))
    reference = Reference(t=t, p=p_ref, v=v_ref, R=R_ref, freq=freq, span=(float(t_all[0]), float(t_all[-1])))
    P0 = initial_covariance(p0)
    n = 9 + model.S
    pv_ref = np.concatenate([p_ref.numpy(), v_ref.numpy()], 1)  # (K, 6)
    sources = []
    for m in aiding:
        plan = m.plan(reference)
        H = _rows_matrix(m.rows(), n)
        sources.append((m, plan, H, np.diag(np.array(m.sigmas()) ** 2), pv_ref[plan.epochs] @ H[:, :6].T))
    source = as_noise_source(truth)
    keys = ("position_error", "velocity_error", "orientation_error", "covariance", "sensor_states", "sensor_variances")
    res = {k: [] for k in keys}
    sign = np.array([-1.0, -1, -1, 1, 1, 1])
    sel = [0, 1, 2, 6, 7, 8]
    for i in range(first_run, first_run + n_runs):
        gn, an = source.open([i], seed, K - 1, torch.float64, "cpu").next(K - 1)
        err = initial_errors(seed, [i], P0)
        ps, vs, Rs = perturbed_start(p_ref[0], v_ref[0], R_ref[0], err)
        fixes = {}
        for m, plan, H, Rm, y_true in sources:
            noise = m.noise(seed, [i], plan.index).numpy()[0]
            for j, k in enumerate(plan.epochs):
                fixes.setdefault(int(k), []).append((y_true[j] + noise[j], H, Rm))
        o = oracle_filter(model, gyro + gn[0].numpy(), accel + an[0].numpy(), ps[0].numpy(), vs[0].numpy(),
                          Rs[0].numpy(), P0, dt, g, fixes, out_epochs)
        pr, vr, Rr = p_ref.numpy()[out_epochs], v_ref.numpy()[out_epochs], R_ref.numpy()[out_epochs]
        res["position_error"].append(o["p"] - pr)
        res["velocity_error"].append(o["v"] - vr)
        rel = np.einsum("eji,ejk->eik", o["R"], Rr)
        res["orientation_error"].append(Rotation.from_matrix(rel).as_rotvec())
        res["covariance"].append(o["P"][:, sel][:, :, sel] * sign[:, None] * sign[None, :])
        res["sensor_states"].append(o["x"])
        res["sensor_variances"].append(np.diagonal(o["P"], axis1=1, axis2=2)[:, 9:])
    return MonteCarloResult(
        times=torch.as_tensor(t[out_epochs]),
        run_ids=torch.arange(first_run, first_run + n_runs),
        metadata=dict(config=dict(implementation="oracle"), seed=seed),
        **{k: torch.as_tensor(np.stack(v)) for k, v in res.items()},
    )
