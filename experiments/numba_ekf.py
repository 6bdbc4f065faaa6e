"""The full error-state EKF of ekf.c (`tins_ekf_run`) written for numba: the same kernel without a C compiler.

Same model, equations, order of operations and group layout as ekf.c (read its header): the group state of
`NativeFilter.start` (ng, stride, LANES), LANES replicates as the last axis of every quantity, so that the lane
loops are what the compiler vectorises. Every (k, LANES) array here is such a vd array of k rows. Differences
from the C kernel are rounding only: numba is asked for IEEE arithmetic (fastmath off), so products are never
fused into multiply-adds, which the C build lets the compiler do.

numba compiles on first use and caches the machine code in the private folder of `torchins.native.cache`
(`numba_cache_dir`), set before numba is imported: its cache holds code loaded into this process, so it gets
the same owner and mode checks as the C library.
"""
from __future__ import annotations

import math
import os

import numpy as np

from torchins.native import LANES
from torchins.native.cache import UnsafeCache, cache_dir, check_folder

L = LANES

# series coefficients of sin(t)/t and (1 - cos t)/t^2 in t^2 (ekf.c so3_exp)
_A = np.array([1.0, -1.0 / 6, 1.0 / 120, -1.0 / 5040, 1.0 / 362880, -1.0 / 39916800, 1.0 / 6227020800.0,
               -1.0 / 1307674368000.0, 1.0 / 355687428096000.0, -1.0 / 121645100408832000.0,
               1.0 / 51090942171709440000.0])
_B = np.array([0.5, -1.0 / 24, 1.0 / 720, -1.0 / 40320, 1.0 / 3628800, -1.0 / 479001600, 1.0 / 87178291200.0,
               -1.0 / 20922789888000.0, 1.0 / 6402373705728000.0, -1.0 / 2432902008176640000.0,
               1.0 / 1124000727777607680000.0])
_OUT_IDX = np.array([0, 1, 2, 6, 7, 8], dtype=np.int64)
_OUT_SIGN = np.array([-1.0, -1.0, -1.0, 1.0, 1.0, 1.0])
MIN_DECAY = 1e-100  # ekf.c TINS_MIN_DECAY


def numba_cache_dir():
    """The folder numba caches its compiled kernels in: `numba` inside the kernel cache (`cache.cache_dir`),
    created 0700 and checked like it (`cache.check_folder`: this user's, writable by no one else)."""
    root = cache_dir() / "numba"
    try:
        root.mkdir(mode=0o700, exist_ok=True)
    except OSError as e:
        raise UnsafeCache(f"{root}: cannot create the numba cache folder ({e.strerror}): set TORCHINS_CACHE to a "
                          "writable folder of your own") from None
    check_folder(root)
    return root


def _import_numba():
    """numba, imported with its cache folder set to `numba_cache_dir()` (numba reads NUMBA_CACHE_DIR once, at
    import); an already imported numba is pointed there through its config."""
    path = str(numba_cache_dir())
    os.environ["NUMBA_CACHE_DIR"] = path
    import numba

    if numba.config.CACHE_DIR != path:
        numba.config.CACHE_DIR = path
    return numba


_numba = _import_numba()
njit = _numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")  # x / 0 is inf or nan, as in C


@njit
def _so3_exp(u, u0, E):
    """E (9, L) = Exp of the rotation vectors in rows u0..u0+2 of u."""
    for l in range(L):
        x, y, z = u[u0, l], u[u0 + 1, l], u[u0 + 2, l]
        t2 = x * x + y * y + z * z
        a, b = _A[10], _B[10]
        for k in range(9, -1, -1):
            a = a * t2 + _A[k]
            b = b * t2 + _B[k]
        if not t2 < 1.0:
            t = math.sqrt(t2)
            a = math.sin(t) / t
            b = (1.0 - math.cos(t)) / t2
        d = 1.0 - b * t2
        E[0, l] = d + b * x * x
        E[4, l] = d + b * y * y
        E[8, l] = d + b * z * z
        b01, b02, b12 = b * x * y, b * x * z, b * y * z
        E[1, l] = b01 - a * z
        E[3, l] = b01 + a * z
        E[2, l] = b02 + a * y
        E[6, l] = b02 - a * y
        E[5, l] = b12 - a * x
        E[7, l] = b12 + a * x


@njit
def _mat_mul_right(R, E, o):
    """R <- R E (rows of 3x3 row-major matrices, (9, L)); o scratch (9, L)."""
    for i in range(3):
        for k in range(3):
            for l in range(L):
                o[3 * i + k, l] = R[3 * i, l] * E[k, l] + R[3 * i + 1, l] * E[3 + k, l] + R[3 * i + 2, l] * E[6 + k, l]
    R[:, :] = o


@njit
def _clear_empty_channels(chan, S, E, es, w):
    s = 0
    for c in range(6):
        if s < S and chan[s] == c:
            while s < S and chan[s] == c:
                s += 1
            continue
        for j in range(w):
            for l in range(L):
                E[c * es + j, l] = 0.0


@njit
def _opens(chan, s):
    return s == 0 or chan[s - 1] != chan[s]


@njit
def _nav_rows(JM, JR, JD, dt, V, v0, vs, Ev, e0, es, y):
    """y (9, L) = [F v]_nav for the column v = V[v0 + i vs] (i < 9) with sensor products E[e0 + c es] (ekf.c)."""
    for l in range(L):
        for a in range(3):
            vv = V[v0 + (3 + a) * vs, l]
            y[a, l] = V[v0 + a * vs, l] + dt * vv
            y[3 + a, l] = (vv + JM[3 * a, l] * V[v0 + 6 * vs, l] + JM[3 * a + 1, l] * V[v0 + 7 * vs, l]
                           + JM[3 * a + 2, l] * V[v0 + 8 * vs, l] + JR[3 * a, l] * Ev[e0 + 3 * es, l]
                           + JR[3 * a + 1, l] * Ev[e0 + 4 * es, l] + JR[3 * a + 2, l] * Ev[e0 + 5 * es, l])
            y[6 + a, l] = (JD[3 * a, l] * V[v0 + 6 * vs, l] + JD[3 * a + 1, l] * V[v0 + 7 * vs, l]
                           + JD[3 * a + 2, l] * V[v0 + 8 * vs, l] + Ev[e0 + a * es, l])


@njit
def _nav_step(dt, g, c, chan, phi, drift, has_drift, S, st, wm, fm, JM, JR, JD, sc):
    """Nominal step of the group state st with readings wm, fm (3, L); fills JM, JR, JD (9, L). sc: scratch
    (30, L)."""
    e, f, u, E, o = sc[0:6], sc[6:9], sc[9:12], sc[12:21], sc[21:30]
    j = 0
    for ch in range(6):
        for l in range(L):
            e[ch, l] = 0.0
        while j < S and chan[j] == ch:
            for l in range(L):
                e[ch, l] += c[j] * st[15 + j, l]
            j += 1
    for a in range(3):
        for l in range(L):
            u[a, l] = (wm[a, l] - e[a, l]) * dt
            f[a, l] = fm[a, l] - e[3 + a, l]
    _so3_exp(u, 0, E)
    R = st[6:15]
    JR[:, :] = R
    for i in range(3):
        for l in range(L):
            r0, r1, r2 = R[3 * i, l], R[3 * i + 1, l], R[3 * i + 2, l]
            JM[3 * i, l] = -dt * (r1 * f[2, l] - r2 * f[1, l])
            JM[3 * i + 1, l] = -dt * (r2 * f[0, l] - r0 * f[2, l])
            JM[3 * i + 2, l] = -dt * (r0 * f[1, l] - r1 * f[0, l])
        for k in range(3):
            for l in range(L):
                JD[3 * i + k, l] = E[3 * k + i, l]
    for a in range(3):
        for l in range(L):
            Rf = R[3 * a, l] * f[0, l] + R[3 * a + 1, l] * f[1, l] + R[3 * a + 2, l] * f[2, l]
            if a == 2:
                Rf = Rf + g
            st[a, l] = st[a, l] + st[3 + a, l] * dt
            st[3 + a, l] = st[3 + a, l] + Rf * dt
    _mat_mul_right(R, E, o)
    for s in range(S):
        for l in range(L):
            x = st[15 + s, l] * phi[s]
            if has_drift:
                x = x + drift[s]
            st[15 + s, l] = x


@njit
def _settle(S, n, st):
    """Pss formed from its lazy form, Psn = Pns^T filled; the lazy form restarted (ekf.c settle)."""
    d, qacc, P = st[15 + S:15 + 2 * S], st[15 + 2 * S:15 + 3 * S], st[15 + 3 * S:]
    for s in range(S):
        for t in range(S):
            for l in range(L):
                P[(9 + s) * n + 9 + t, l] *= d[s, l] * d[t, l]
        for l in range(L):
            P[(9 + s) * n + 9 + s, l] += qacc[s, l]
        for i in range(9):
            for l in range(L):
                P[(9 + s) * n + i, l] = P[i * n + 9 + s, l]
    for s in range(S):
        for l in range(L):
            d[s, l] = 1.0
            qacc[s, l] = 0.0


@njit
def _propagate(md, S, n, st, wm, fm, ws):
    """One IMU sample of the full filter on group state st (ekf.c propagate); ws: the work arrays."""
    dt, g, phi, q, c, drift, xq, chan, white, has_drift, has_cross = md
    JM, JR, JD, y, E2, E, e, sc = ws
    _nav_step(dt, g, c, chan, phi, drift, has_drift, S, st, wm, fm, JM, JR, JD, sc)
    d, qacc, P = st[15 + S:15 + 2 * S], st[15 + 2 * S:15 + 3 * S], st[15 + 3 * S:]
    # E2 (6 x 9): sensor products of the nav columns; E (6 x S): those of the sensor columns (ekf.c)
    _clear_empty_channels(chan, S, E2, 9, 9)
    for s in range(S):
        k = -dt * c[s]
        op = _opens(chan, s)
        r = chan[s] * 9
        for j in range(9):
            for l in range(L):
                E2[r + j, l] = (0.0 if op else E2[r + j, l]) + k * P[j * n + 9 + s, l]
    _clear_empty_channels(chan, S, E, S, S)
    for s in range(S):
        k = -dt * c[s]
        op = _opens(chan, s)
        r, ref = chan[s] * S, (9 + s) * n + 9
        for t in range(S):
            for l in range(L):
                E[r + t, l] = (0.0 if op else E[r + t, l]) + (k * d[s, l]) * P[ref + t, l]
    for j in range(9):
        _nav_rows(JM, JR, JD, dt, P, j, n, E2, j, 9, y)
        for i in range(9):
            for l in range(L):
                P[i * n + j, l] = y[i, l]
    for t in range(S):
        k = -dt * c[t]
        op = _opens(chan, t)
        for ch in range(6):
            for l in range(L):
                e[ch, l] = E[ch * S + t, l] * d[t, l]
        for l in range(L):
            e[chan[t], l] += k * qacc[t, l]
        _nav_rows(JM, JR, JD, dt, P, 9 + t, n, e, 0, 1, y)
        r = chan[t] * 9
        for i in range(9):
            for l in range(L):
                E2[r + i, l] = (0.0 if op else E2[r + i, l]) + k * y[i, l]
                P[i * n + 9 + t, l] = y[i, l] * phi[t]
    for j in range(9):
        _nav_rows(JM, JR, JD, dt, P, j * n, 1, E2, j, 9, y)
        for i in range(j + 1):
            for l in range(L):
                P[i * n + j, l] = y[i, l]
                P[j * n + i, l] = y[i, l]
    dt2 = dt * dt
    for a in range(3):
        for l in range(L):
            P[(6 + a) * n + 6 + a, l] += dt2 * white[a]
        for b in range(a, 3):
            for l in range(L):
                yy = (JR[3 * a, l] * JR[3 * b, l] * (dt2 * white[3]) + JR[3 * a + 1, l] * JR[3 * b + 1, l] * (dt2 * white[4])
                      + JR[3 * a + 2, l] * JR[3 * b + 2, l] * (dt2 * white[5]))
                P[(3 + a) * n + 3 + b, l] += yy
                if b != a:
                    P[(3 + b) * n + 3 + a, l] += yy
    if has_cross:
        for s in range(S):
            if xq[s] == 0.0:
                continue
            ch = chan[s]
            k = -dt * xq[s]
            for l in range(L):
                if ch < 3:
                    P[(6 + ch) * n + 9 + s, l] += k
                else:
                    for a in range(3):
                        P[(3 + a) * n + 9 + s, l] += JR[3 * a + ch - 3, l] * k
    settle_now = False
    for s in range(S):
        for l in range(L):
            d[s, l] *= phi[s]
            qacc[s, l] = qacc[s, l] * (phi[s] * phi[s]) + q[s]
        settle_now = settle_now or (d[s, 0] != 0.0 and abs(d[s, 0]) < MIN_DECAY)
    if settle_now:
        _settle(S, n, st)


@njit
def _update(md, hidx, hsign, rdiag, S, n, m, st, yv, W, Sm, Lc, z, sc):
    """Joseph-form update with the fix yv (m, L), feedback and reset (ekf.c update and apply_gain)."""
    _settle(S, n, st)
    P = st[15 + 3 * S:]
    PH, K, A, Pn, dx = W[0:n * m], W[n * m:2 * n * m], W[2 * n * m:3 * n * m], W[3 * n * m:3 * n * m + n * n], \
        W[3 * n * m + n * n:3 * n * m + n * n + n]
    for i in range(n):
        for r in range(m):
            for l in range(L):
                PH[i * m + r, l] = hsign[r] * P[i * n + hidx[r], l]
    for r in range(m):
        for qq in range(m):
            for l in range(L):
                Sm[r * m + qq, l] = hsign[r] * PH[hidx[r] * m + qq, l] + (rdiag[r] if r == qq else 0.0)
    for j in range(m):
        for l in range(L):
            dd = Sm[j * m + j, l]
            for k in range(j):
                dd = dd - Lc[j * m + k, l] * Lc[j * m + k, l]
            dd = math.sqrt(dd) if dd > 0.0 else np.nan
            Lc[j * m + j, l] = dd
            for i in range(j + 1, m):
                s = Sm[i * m + j, l]
                for k in range(j):
                    s = s - Lc[i * m + k, l] * Lc[j * m + k, l]
                Lc[i * m + j, l] = s / dd
    for i in range(n):
        for l in range(L):
            for r in range(m):
                s = PH[i * m + r, l]
                for k in range(r):
                    s = s - Lc[r * m + k, l] * z[k, l]
                z[r, l] = s / Lc[r * m + r, l]
            for r in range(m - 1, -1, -1):
                s = z[r, l]
                for k in range(r + 1, m):
                    s = s - Lc[k * m + r, l] * K[i * m + k, l]
                K[i * m + r, l] = s / Lc[r * m + r, l]
    for i in range(n):
        for r in range(m):
            for l in range(L):
                s = PH[i * m + r, l]
                for qq in range(m):
                    s = s - K[i * m + qq, l] * Sm[qq * m + r, l]
                A[i * m + r, l] = s
    for i in range(n):
        for j in range(n):
            for l in range(L):
                s = P[i * n + j, l]
                for r in range(m):
                    s = s - K[i * m + r, l] * PH[j * m + r, l] - A[i * m + r, l] * K[j * m + r, l]
                Pn[i * n + j, l] = s
    for i in range(n):
        for j in range(i, n):
            for l in range(L):
                v = 0.5 * (Pn[i * n + j, l] + Pn[j * n + i, l])
                P[i * n + j, l] = v
                P[j * n + i, l] = v
    # dx = K (y - h(nominal)), fed back into the nominal state
    for r in range(m):
        h = hidx[r]
        for l in range(L):
            z[r, l] = yv[r, l] - hsign[r] * st[h, l]  # p then v: rows 0..5 of the group state
    for i in range(n):
        for l in range(L):
            s = 0.0
            for r in range(m):
                s = s + K[i * m + r, l] * z[r, l]
            dx[i, l] = s
    for a in range(6):
        for l in range(L):
            st[a, l] = st[a, l] + dx[a, l]
    for s in range(S):
        for l in range(L):
            st[15 + s, l] = st[15 + s, l] + dx[9 + s, l]
    E, o = sc[12:21], sc[21:30]
    _so3_exp(dx, 6, E)
    _mat_mul_right(st[6:15], E, o)


@njit
def _cov_out(S, n, st, l, cov, var):
    """Output covariance (6, 6) of [p_hat - p, dtheta] and sensor variances (S,) of lane l (ekf.c cov_out)."""
    d, qacc, P = st[15 + S:15 + 2 * S], st[15 + 2 * S:15 + 3 * S], st[15 + 3 * S:]
    for s in range(S):
        var[s] = P[(9 + s) * n + 9 + s, l] * (d[s, l] * d[s, l]) + qacc[s, l]
    for a in range(6):
        for c in range(6):
            ia, ic = _OUT_IDX[a], _OUT_IDX[c]
            cov[a, c] = _OUT_SIGN[a] * _OUT_SIGN[c] * 0.5 * (P[ia * n + ic, l] + P[ic * n + ia, l])


@njit
def _run(md, hidx, hsign, rdiag, state, B, T, has_noise, gyro, accel, imu, fix_step, ytrue, ynoise, has_ynoise,
         out_step, e0, op, ov, oR, ox, ocov, ovar):
    S = md[2].shape[0]
    n, m = 9 + S, hidx.shape[0]
    ng = (B + L - 1) // L
    ws = (np.empty((9, L)), np.empty((9, L)), np.empty((9, L)), np.empty((9, L)), np.empty((54, L)),
          np.empty((max(6 * S, 1), L)), np.empty((6, L)), np.empty((30, L)))
    sc = ws[7]
    W = np.empty((3 * n * m + n * n + n, L))
    Sm, Lc, z = np.empty((m * m, L)), np.zeros((m * m, L)), np.empty((max(m, 1), L))
    wm, fm, yv = np.empty((3, L)), np.empty((3, L)), np.empty((max(m, 1), L))
    rb = np.empty(L, dtype=np.int64)
    nfix, nout = fix_step.shape[0], out_step.shape[0]
    for gi in range(ng):
        st = state[gi]
        b0 = gi * L
        nl = min(B - b0, L)
        for l in range(L):
            rb[l] = b0 + (l if l < nl else nl - 1)
        jf = 0
        je = 0
        for i in range(-1, T):
            if i >= 0:
                for a in range(3):
                    for l in range(L):
                        wm[a, l] = imu[i, a] + (gyro[rb[l], i, a] if has_noise else 0.0)
                        fm[a, l] = imu[i, 3 + a] + (accel[rb[l], i, a] if has_noise else 0.0)
                _propagate(md, S, n, st, wm, fm, ws)
            while jf < nfix and fix_step[jf] == i:
                for r in range(m):
                    for l in range(L):
                        yv[r, l] = ytrue[jf, r] + (ynoise[rb[l], jf, r] if has_ynoise else 0.0)
                _update(md, hidx, hsign, rdiag, S, n, m, st, yv, W, Sm, Lc, z, sc)
                jf += 1
            while je < nout and out_step[je] == i:
                for l in range(nl):
                    b = b0 + l
                    k = e0 + je
                    for a in range(3):
                        op[b, k, a] = st[a, l]
                        ov[b, k, a] = st[3 + a, l]
                    for a in range(9):
                        oR[b, k, a // 3, a % 3] = st[6 + a, l]
                    for s in range(S):
                        ox[b, k, s] = st[15 + s, l]
                    _cov_out(S, n, st, l, ocov[b, k], ovar[b, k])
                je += 1


def run(nf, state: np.ndarray, B: int, noise, imu: np.ndarray, fix_step: np.ndarray, ytrue: np.ndarray,
        ynoise: np.ndarray, out_step: np.ndarray, e0: int, outs: dict, model: int = 0) -> None:
    """`NativeFilter.run` (full filter) of the `NativeFilter` nf through this kernel: the same arguments, state
    (ng, stride, LANES) and outputs `outs` (B, E, ...) as the C kernel's."""
    a, k = nf._arrays, nf.models[model]
    md = (float(k.dt), float(k.g), a["phi"], a["q"], a["c"], a["drift"], a["xq"], a["chan"], a["white"],
          bool(k.has_drift), bool(k.has_cross))
    idx, sign, rdiag = nf._rows[model]
    if noise is None:
        gyro = accel = np.zeros((1, 1, 3))
    else:
        gyro, accel = (np.asarray(x.detach().cpu() if hasattr(x, "detach") else x, dtype=np.float64) for x in noise)
    m = len(idx)
    yn = np.asarray(ynoise, dtype=np.float64).reshape(-1, len(fix_step), m) if np.size(ynoise) else np.zeros((1, 1, 1))
    _run(md, idx, sign, rdiag, state, int(B), int(imu.shape[0]), noise is not None, gyro, accel,
         np.asarray(imu, dtype=np.float64).reshape(-1, 6), np.asarray(fix_step, dtype=np.int64),
         np.asarray(ytrue, dtype=np.float64).reshape(-1, m), yn, bool(np.size(ynoise)),
         np.asarray(out_step, dtype=np.int64), int(e0), outs["p"], outs["v"], outs["R"], outs["x"], outs["cov"],
         outs["var"])
