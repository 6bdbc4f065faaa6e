/* Error-state EKF of torchins.ekf.ErrorStateEKF, replicate by replicate, TINS_L replicates per SIMD group.
 *
 * Same model, same equations and same order of operations per step as the torch filter (see torchins/ekf.py):
 * corrected readings, forward-Euler mechanisation, P' = F P F^T + Q through the nav rows G = [F P]_nav, then
 * at GNSS epochs the Joseph update with a Cholesky factor, feedback and reset. Differences from torch are
 * rounding only: Exp uses a degree-20 series below 1 rad (exact to double precision there), dRt = Exp(w dt)^T
 * is taken analytically, and products are fused multiply-adds where the compiler chooses.
 *
 * Layout: one group holds TINS_L replicates as the lanes of every quantity (a vd), so each group is an
 * independent, fully vectorised filter; a replicate's results do not depend on its lane or its group.
 * Group state (vd units): p[3] v[3] R[9] x[S] d[S] qacc[S] P[n*n], n = 9 + S. As in the torch filter the
 * sensor block is kept lazily: every sensor state's transition is diagonal (phi_s), so between two updates
 * Pss = D Pss_ref D + diag(qacc), D = diag(d), with d' = d phi and qacc' = qacc phi^2 + q (the same in every
 * lane) stepped instead of Pss itself. P's nav rows [Pnn | Pns] are current, its sensor block holds Pss_ref,
 * and its block Psn below the nav rows is filled only when P is made full (`settle`, at updates); P is full
 * and symmetric at the start of a run (d = 1, qacc = 0).
 */
#if defined(__GNUC__) && !defined(__clang__)
/* -std=c11 turns contraction off in GCC; fused multiply-adds are both faster and more accurate */
#pragma GCC optimize("fp-contract=fast")
#endif
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "tins.h"

typedef double vd __attribute__((vector_size(8 * TINS_L), aligned(8)));

static inline vd splat(double a) {
    vd r;
    for (int l = 0; l < TINS_L; l++) r[l] = a;
    return r;
}

/* Exp(u) (rotation matrix, row major) of rotation vectors u; series of sin(t)/t and (1 - cos t)/t^2 in t^2
 * below t = 1, libm beyond. */
static void so3_exp(const vd u[3], vd E[9]) {
    static const double A[11] = {1.0, -1.0 / 6, 1.0 / 120, -1.0 / 5040, 1.0 / 362880, -1.0 / 39916800,
                                 1.0 / 6227020800.0, -1.0 / 1307674368000.0, 1.0 / 355687428096000.0,
                                 -1.0 / 121645100408832000.0, 1.0 / 51090942171709440000.0};
    static const double Bc[11] = {0.5, -1.0 / 24, 1.0 / 720, -1.0 / 40320, 1.0 / 3628800, -1.0 / 479001600,
                                  1.0 / 87178291200.0, -1.0 / 20922789888000.0, 1.0 / 6402373705728000.0,
                                  -1.0 / 2432902008176640000.0, 1.0 / 1124000727777607680000.0};
    vd t2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
    vd a = splat(A[10]), b = splat(Bc[10]);
    for (int k = 9; k >= 0; k--) {
        a = a * t2 + A[k];
        b = b * t2 + Bc[k];
    }
    for (int l = 0; l < TINS_L; l++) {
        if (!(t2[l] < 1.0)) {
            double t = sqrt(t2[l]);
            a[l] = sin(t) / t;
            b[l] = (1.0 - cos(t)) / t2[l];
        }
    }
    vd d = 1.0 - b * t2;
    E[0] = d + b * u[0] * u[0];
    E[4] = d + b * u[1] * u[1];
    E[8] = d + b * u[2] * u[2];
    vd b01 = b * u[0] * u[1], b02 = b * u[0] * u[2], b12 = b * u[1] * u[2];
    E[1] = b01 - a * u[2];
    E[3] = b01 + a * u[2];
    E[2] = b02 + a * u[1];
    E[6] = b02 - a * u[1];
    E[5] = b12 - a * u[0];
    E[7] = b12 + a * u[0];
}

/* R <- R E */
static inline void mat_mul_right(vd R[9], const vd E[9]) {
    vd o[9];
    for (int i = 0; i < 3; i++)
        for (int k = 0; k < 3; k++) o[3 * i + k] = R[3 * i] * E[k] + R[3 * i + 1] * E[3 + k] + R[3 * i + 2] * E[6 + k];
    memcpy(R, o, sizeof(o));
}

typedef struct {
    vd M[9];   /* -dt R [f]x */
    vd R[9];   /* attitude at the start of the step */
    vd D[9];   /* Exp(w dt)^T */
} tins_jac;

/* e[c] = sum of c_j v[j stride] over the states j of channel c (the state space numbers its states channel by
 * channel), accumulated in one register per channel. */
static inline void channel_sums(const tins_model *md, const vd *v, int64_t stride, vd e[6]) {
    int64_t j = 0;
    for (int c = 0; c < 6; c++) {
        vd acc = splat(0.0);
        for (; j < md->S && md->chan[j] == c; j++) acc += md->c[j] * v[j * stride];
        e[c] = acc;
    }
}

/* Whether state s is the first of its channel (states are numbered channel by channel): sums over a channel's
 * states are written, not accumulated, there, so that sum buffers need no clearing. */
static inline int opens_channel(const tins_model *md, int64_t s) { return s == 0 || md->chan[s - 1] != md->chan[s]; }

/* Rows c (es apart, w wide) of E set to zero for the channels that have no sensor state. */
static void clear_empty_channels(const tins_model *md, vd *E, int64_t es, int64_t w) {
    int64_t s = 0;
    for (int c = 0; c < 6; c++) {
        if (s < md->S && md->chan[s] == c) {
            while (s < md->S && md->chan[s] == c) s++;
            continue;
        }
        for (int64_t j = 0; j < w; j++) E[c * es + j] = splat(0.0);
    }
}

/* E (6, 9), E[9 c + j] = sum of (-dt c_s) P[j n + 9 + s] over the states s of channel c: the sensor products
 * (-dt C) Psn of the nav columns j, from Pns = Psn^T, state by state so that each state's coefficient is loaded
 * once and the 9 accumulations are independent. */
static void nav_column_products(const tins_model *md, const vd *P, vd *E) {
    const int64_t n = md->n;
    clear_empty_channels(md, E, 9, 9);
    for (int64_t s = 0; s < md->S; s++) {
        const double k = -md->dt * md->c[s];
        const int open = opens_channel(md, s);
        vd *e = E + md->chan[s] * 9;
        for (int j = 0; j < 9; j++) e[j] = (open ? splat(0.0) : e[j]) + k * P[j * n + 9 + s];
    }
}

/* E (6, S) = (-dt C) D Pss_ref, E[c S + t] for sensor column t: the part of the sensor products of the sensor
 * columns, (-dt C) Pss = ((-dt C) D Pss_ref) D + (-dt C) diag(qacc), that needs a sum (Pss_ref is symmetric,
 * so its rows stand for its columns and every read is contiguous). */
static void sensor_products(const tins_model *md, const vd *P, const vd *d, vd *E) {
    const int64_t S = md->S, n = md->n;
    clear_empty_channels(md, E, S, S);
    for (int64_t s = 0; s < S; s++) {
        const vd kd = (-md->dt * md->c[s]) * d[s];
        const int open = opens_channel(md, s);
        const vd *ref = P + (9 + s) * n + 9;
        vd *e = E + md->chan[s] * S;
        for (int64_t t = 0; t < S; t++) e[t] = (open ? splat(0.0) : e[t]) + kd * ref[t];
    }
}

/* y = [F v]_nav (9) for a column v of a symmetric product, from its nav entries v[i stride] (i < 9) and its
 * sensor products e[c es] = [(-dt C) v_s]_c. */
static inline void nav_rows(const tins_jac *J, double dt, const vd *v, int64_t stride, const vd *e, int64_t es,
                            vd *y, int64_t ystride) {
    vd vp[3], vv[3], vt[3], eg[3], ea[3];
    for (int a = 0; a < 3; a++) {
        vp[a] = v[a * stride];
        vv[a] = v[(3 + a) * stride];
        vt[a] = v[(6 + a) * stride];
        eg[a] = e[a * es];
        ea[a] = e[(3 + a) * es];
    }
    for (int a = 0; a < 3; a++) {
        y[a * ystride] = vp[a] + dt * vv[a];
        y[(3 + a) * ystride] = vv[a] + J->M[3 * a] * vt[0] + J->M[3 * a + 1] * vt[1] + J->M[3 * a + 2] * vt[2] +
                               J->R[3 * a] * ea[0] + J->R[3 * a + 1] * ea[1] + J->R[3 * a + 2] * ea[2];
        y[(6 + a) * ystride] = J->D[3 * a] * vt[0] + J->D[3 * a + 1] * vt[1] + J->D[3 * a + 2] * vt[2] + eg[a];
    }
}

/* Nominal part of one IMU sample: corrected readings from measured gyro wm (rad/s) and accel fm (m/s^2),
 * forward-Euler mechanisation of p, v, R and the sensor-state prediction; fills J (the Jacobian pieces at the
 * start of the step) unless it is NULL. */
static void nav_step(const tins_model *md, vd *p, vd *v, vd *R, vd *x, const vd wm[3], const vd fm[3], tins_jac *J) {
    const int64_t S = md->S;
    const double dt = md->dt;
    vd e[6];
    channel_sums(md, x, 1, e);
    vd f[3], u[3];
    for (int a = 0; a < 3; a++) {
        u[a] = (wm[a] - e[a]) * dt;
        f[a] = fm[a] - e[3 + a];
    }
    vd E[9];
    so3_exp(u, E);
    if (J) {
        memcpy(J->R, R, sizeof(J->R));
        for (int i = 0; i < 3; i++) { /* row i of M = -dt (r_i x f) */
            const vd *r = R + 3 * i;
            J->M[3 * i] = -dt * (r[1] * f[2] - r[2] * f[1]);
            J->M[3 * i + 1] = -dt * (r[2] * f[0] - r[0] * f[2]);
            J->M[3 * i + 2] = -dt * (r[0] * f[1] - r[1] * f[0]);
        }
        for (int i = 0; i < 3; i++)
            for (int k = 0; k < 3; k++) J->D[3 * i + k] = E[3 * k + i];
    }
    for (int a = 0; a < 3; a++) {
        vd Rf = R[3 * a] * f[0] + R[3 * a + 1] * f[1] + R[3 * a + 2] * f[2];
        if (a == 2) Rf = Rf + md->g;
        p[a] = p[a] + v[a] * dt;
        v[a] = v[a] + Rf * dt;
    }
    mat_mul_right(R, E);
    for (int64_t s = 0; s < S; s++) {
        x[s] = x[s] * md->phi[s];
        if (md->has_drift) x[s] = x[s] + md->drift[s];
    }
}

typedef struct { /* the parts of one group's state (see the layout above) */
    vd *p, *v, *R, *x, *d, *qacc, *P;
} tins_group;

static tins_group group_view(const tins_model *md, vd *st) {
    const int64_t S = md->S;
    tins_group g = {st, st + 3, st + 6, st + 15, st + 15 + S, st + 15 + 2 * S, st + 15 + 3 * S};
    return g;
}

/* Pss formed from its lazy form into P's sensor block and Psn = Pns^T below the nav rows, so that P is full and
 * symmetric; d = 1 and qacc = 0 restart the lazy form from it. */
static void settle(const tins_model *md, const tins_group *g) {
    const int64_t S = md->S, n = md->n;
    vd *P = g->P;
    for (int64_t s = 0; s < S; s++) {
        for (int64_t t = 0; t < S; t++) P[(9 + s) * n + 9 + t] *= g->d[s] * g->d[t];
        P[(9 + s) * n + 9 + s] += g->qacc[s];
        for (int i = 0; i < 9; i++) P[(9 + s) * n + i] = P[i * n + 9 + s];
    }
    for (int64_t s = 0; s < S; s++) {
        g->d[s] = splat(1.0);
        g->qacc[s] = splat(0.0);
    }
}

/* Below this decay Pss is formed and the lazy form restarted: products d_s d_t Pss_ref of smaller decays could
 * reach the subnormal range, where arithmetic is slow (a decay of exactly 0, phi = 0, is harmless). */
#define TINS_MIN_DECAY 1e-100

/* One IMU sample of the full filter: nominal step and P' = F P F^T + Q; scratch E (6 S). */
static void propagate(const tins_model *md, const tins_group *g, const vd wm[3], const vd fm[3], vd *E) {
    const int64_t S = md->S, n = md->n;
    const double dt = md->dt;
    vd *P = g->P;
    tins_jac J;
    nav_step(md, g->p, g->v, g->R, g->x, wm, fm, &J);
    /* covariance: G = [G1 | G2] = nav rows of F P (9 x n), column by column, written in place of P's nav rows;
     * the nav columns first, from their sensor products (-dt C) Psn = (-dt C) Pns^T in E2, then the sensor
     * columns, from E (6, S), reading the old Pns that only they overwrite. G2 is written as
     * Pns' = G2 Phi (+ Qns below), and E2 then becomes (-dt C) G2^T, the sensor products of the rows of G (its
     * rows of channels without states stay zero) */
    vd y[9], E2[54];
    nav_column_products(md, P, E2);
    sensor_products(md, P, g->d, E);
    for (int64_t j = 0; j < 9; j++) {
        nav_rows(&J, dt, P + j, n, E2 + j, 9, y, 1);
        for (int i = 0; i < 9; i++) P[i * n + j] = y[i];
    }
    for (int64_t t = 0; t < S; t++) {
        const double k = -dt * md->c[t];
        const int open = opens_channel(md, t);
        vd e[6]; /* (-dt C) Pss column t: E's scaled by d_t, plus (-dt c_t) qacc_t in its channel */
        for (int c = 0; c < 6; c++) e[c] = E[c * S + t] * g->d[t];
        e[md->chan[t]] += k * g->qacc[t];
        nav_rows(&J, dt, P + 9 + t, n, e, 1, y, 1);
        vd *e2 = E2 + md->chan[t] * 9;
        for (int i = 0; i < 9; i++) {
            e2[i] = (open ? splat(0.0) : e2[i]) + k * y[i];
            P[i * n + 9 + t] = y[i] * md->phi[t];
        }
    }
    /* nav block of F P F^T = rows of F applied to the rows of G: row j gives column j, whose upper part (rows
     * i <= j) is kept for both triangles; in place, since it overwrites only row j itself and rows done */
    for (int j = 0; j < 9; j++) {
        nav_rows(&J, dt, P + j * n, 1, E2 + j, 9, y, 1);
        for (int i = 0; i <= j; i++) P[i * n + j] = P[j * n + i] = y[i];
    }
    /* process noise of the nav block: dt^2 R diag(white_a) R^T on dv, dt^2 white_g on dtheta */
    const double dt2 = dt * dt;
    for (int a = 0; a < 3; a++) {
        P[(6 + a) * n + 6 + a] += dt2 * md->white[a];
        for (int b = a; b < 3; b++) {
            vd y = J.R[3 * a] * J.R[3 * b] * (dt2 * md->white[3]) + J.R[3 * a + 1] * J.R[3 * b + 1] * (dt2 * md->white[4]) +
                   J.R[3 * a + 2] * J.R[3 * b + 2] * (dt2 * md->white[5]);
            P[(3 + a) * n + 3 + b] += y;
            if (b != a) P[(3 + b) * n + 3 + a] += y;
        }
    }
    if (md->has_cross) { /* Cov of the white noise driving dv/dtheta with the innovation of (QN) states */
        for (int64_t s = 0; s < S; s++) {
            if (md->xq[s] == 0.0) continue;
            int64_t ch = md->chan[s];
            double k = -dt * md->xq[s];
            if (ch < 3) {
                P[(6 + ch) * n + 9 + s] += splat(k);
            } else {
                for (int a = 0; a < 3; a++) P[(3 + a) * n + 9 + s] += J.R[3 * a + ch - 3] * k;
            }
        }
    }
    /* the sensor block steps its lazy form (d and qacc are the same in every lane: lane 0 decides) */
    int settle_now = 0;
    for (int64_t s = 0; s < S; s++) {
        g->d[s] *= md->phi[s];
        g->qacc[s] = g->qacc[s] * (md->phi[s] * md->phi[s]) + md->q[s];
        settle_now |= g->d[s][0] != 0.0 && fabs(g->d[s][0]) < TINS_MIN_DECAY;
    }
    if (settle_now) settle(md, g);
}

/* Innovations y - h(nominal) (m). */
static void innovation(const tins_model *md, const vd *p, const vd *v, const vd *y, vd *innov) {
    for (int64_t r = 0; r < md->m; r++) {
        int64_t h = md->hidx[r];
        innov[r] = y[r] - md->hsign[r] * (h < 3 ? p[h] : v[h - 3]);
    }
}

/* Feedback of the estimated error dx (n) into the nominal state; the error state is reset to zero. */
static void feedback(const tins_model *md, vd *p, vd *v, vd *R, vd *x, const vd *dx) {
    for (int a = 0; a < 3; a++) {
        p[a] = p[a] + dx[a];
        v[a] = v[a] + dx[3 + a];
    }
    for (int64_t s = 0; s < md->S; s++) x[s] = x[s] + dx[9 + s];
    vd E[9];
    so3_exp(dx + 6, E);
    mat_mul_right(R, E);
}

/* dx = K (y - h(nominal)) (K: n x m) into scratch dx (n), fed back into the nominal state. */
static void apply_gain(const tins_model *md, vd *p, vd *v, vd *R, vd *x, const vd *K, const vd *y, vd *dx) {
    const int64_t n = md->n, m = md->m;
    vd innov[TINS_MAX_ROWS];
    innovation(md, p, v, y, innov);
    for (int64_t i = 0; i < n; i++) {
        vd s = splat(0.0);
        for (int64_t r = 0; r < m; r++) s = s + K[i * m + r] * innov[r];
        dx[i] = s;
    }
    feedback(md, p, v, R, x, dx);
}

/* Joseph-form update with y (m) and the model's H, Rm on the full P; feedback into the nominal state; scratch
 * W (3 n m + n n + n). The gain of lane 0 goes to Kout (n, m) unless it is NULL. */
static void update(const tins_model *md, const tins_group *g, const vd *y, vd *W, double *Kout) {
    const int64_t n = md->n, m = md->m;
    vd *P = g->P;
    settle(md, g);
    vd *PH = W, *K = W + n * m, *A = W + 2 * n * m, *Pn = W + 3 * n * m; /* (n m), (n m), (n m), (n n) */
    vd *dx = W + 3 * n * m + n * n;                                       /* (n) */
    vd Sm[64], Lc[64];
    for (int64_t i = 0; i < n; i++)
        for (int64_t r = 0; r < m; r++) PH[i * m + r] = md->hsign[r] * P[i * n + md->hidx[r]];
    for (int64_t r = 0; r < m; r++)
        for (int64_t q = 0; q < m; q++) {
            Sm[r * m + q] = md->hsign[r] * PH[md->hidx[r] * m + q];
            if (r == q) Sm[r * m + q] = Sm[r * m + q] + md->rdiag[r];
        }
    /* Cholesky Sm = Lc Lc^T; a non-positive pivot gives NaN in that lane only, which the caller reports */
    for (int64_t j = 0; j < m; j++) {
        vd d = Sm[j * m + j];
        for (int64_t k = 0; k < j; k++) d = d - Lc[j * m + k] * Lc[j * m + k];
        for (int l = 0; l < TINS_L; l++) d[l] = d[l] > 0.0 ? sqrt(d[l]) : NAN;
        Lc[j * m + j] = d;
        for (int64_t i = j + 1; i < m; i++) {
            vd s = Sm[i * m + j];
            for (int64_t k = 0; k < j; k++) s = s - Lc[i * m + k] * Lc[j * m + k];
            Lc[i * m + j] = s / d;
        }
    }
    /* K = PH Sm^-1, row by row: Sm k = ph */
    for (int64_t i = 0; i < n; i++) {
        vd z[TINS_MAX_ROWS];
        for (int64_t r = 0; r < m; r++) {
            vd s = PH[i * m + r];
            for (int64_t k = 0; k < r; k++) s = s - Lc[r * m + k] * z[k];
            z[r] = s / Lc[r * m + r];
        }
        for (int64_t r = m - 1; r >= 0; r--) {
            vd s = z[r];
            for (int64_t k = r + 1; k < m; k++) s = s - Lc[k * m + r] * K[i * m + k];
            K[i * m + r] = s / Lc[r * m + r];
        }
    }
    /* A = PH - K Sm;  P <- sym(P - K PH^T - A K^T) */
    for (int64_t i = 0; i < n; i++)
        for (int64_t r = 0; r < m; r++) {
            vd s = PH[i * m + r];
            for (int64_t q = 0; q < m; q++) s = s - K[i * m + q] * Sm[q * m + r];
            A[i * m + r] = s;
        }
    for (int64_t i = 0; i < n; i++)
        for (int64_t j = 0; j < n; j++) {
            vd s = P[i * n + j];
            for (int64_t r = 0; r < m; r++) s = s - K[i * m + r] * PH[j * m + r] - A[i * m + r] * K[j * m + r];
            Pn[i * n + j] = s;
        }
    for (int64_t i = 0; i < n; i++)
        for (int64_t j = i; j < n; j++) P[i * n + j] = P[j * n + i] = 0.5 * (Pn[i * n + j] + Pn[j * n + i]);
    if (Kout)
        for (int64_t i = 0; i < n * m; i++) Kout[i] = K[i][0];
    apply_gain(md, g->p, g->v, g->R, g->x, K, y, dx);
}

static const int OUT_IDX[6] = {0, 1, 2, 6, 7, 8};
static const double OUT_SIGN[6] = {-1.0, -1.0, -1.0, 1.0, 1.0, 1.0};

/* Output covariance (36) of [p_hat - p, dtheta] and sensor variances (S) of lane l of group g. */
static void cov_out(const tins_model *md, const tins_group *g, int l, double *cov, double *var) {
    const int64_t n = md->n;
    const vd *P = g->P;
    for (int64_t s = 0; s < md->S; s++)
        var[s] = P[(9 + s) * n + 9 + s][l] * (g->d[s][l] * g->d[s][l]) + g->qacc[s][l];
    for (int a = 0; a < 6; a++)
        for (int c = 0; c < 6; c++) {
            int ia = OUT_IDX[a], ic = OUT_IDX[c];
            cov[6 * a + c] = OUT_SIGN[a] * OUT_SIGN[c] * 0.5 * (P[ia * n + ic][l] + P[ic * n + ia][l]);
        }
}

/* Measured gyro w (rad/s) and accel f (m/s^2) of sample i for the replicates rb of the lanes: the noise-free
 * reading im (6) plus each replicate's noise (none when noise is NULL). Each vector is assembled in registers
 * and stored whole (lane by lane stores would stall the vector loads that read them back). */
static inline void imu_sample(const tins_noise *noise, const double *im, const int64_t rb[TINS_L], int64_t i,
                              vd w[3], vd f[3]) {
    for (int a = 0; a < 3; a++) {
        if (!noise) {
            w[a] = splat(im[a]);
            f[a] = splat(im[3 + a]);
            continue;
        }
        vd ng, na;
        for (int l = 0; l < TINS_L; l++) {
            ng[l] = noise->gyro[rb[l] * noise->gyro_row + 3 * i + a];
            na[l] = noise->accel[rb[l] * noise->accel_row + 3 * i + a];
        }
        w[a] = im[a] + ng;
        f[a] = im[3 + a] + na;
    }
}

typedef struct { /* outputs (B, E, .) and where this call writes them */
    int64_t E, e0;
    double *p, *v, *R, *x, *cov, *var;
} tins_out;

/* Lane states of group g at output epoch e0 + je; the covariance outputs from its P, or copied from shared
 * (36 + S) values. */
static void record(const tins_model *md, const tins_out *o, int64_t je, int64_t b0, int64_t nl, const tins_group *g,
                   const double *shared) {
    const int64_t S = md->S;
    for (int64_t l = 0; l < nl; l++) {
        int64_t k = (b0 + l) * o->E + o->e0 + je;
        for (int a = 0; a < 3; a++) {
            o->p[k * 3 + a] = g->p[a][l];
            o->v[k * 3 + a] = g->v[a][l];
        }
        for (int i = 0; i < 9; i++) o->R[k * 9 + i] = g->R[i][l];
        for (int64_t s = 0; s < S; s++) o->x[k * S + s] = g->x[s][l];
        if (shared) {
            memcpy(o->cov + k * 36, shared, 36 * sizeof(double));
            memcpy(o->var + k * S, shared + 36, S * sizeof(double));
        } else {
            cov_out(md, g, (int)l, o->cov + k * 36, o->var + k * S);
        }
    }
}

/* Group stride in vd units. */
int64_t tins_ekf_stride(int64_t S) { return 15 + 3 * S + (9 + S) * (9 + S); }

int64_t tins_lanes(void) { return TINS_L; }

/* The time loop of one group. Step i propagates with IMU sample i (the noise, NULL for none, plus the
 * noise-free imu (T, 6)); then the fixes with fix_step == i are applied (y = ytrue (nfix, m) + ynoise
 * (B, nfix, m), NULL for none); then the outputs with out_step == i are recorded. Step -1 entries act before the
 * first propagation. Full filter when gains is NULL (its gains are stored in Kout (nfix, n, m) and its output
 * covariances in cov_store (nout, 36 + S) when those are not NULL); else the nominal states only, corrected with
 * the given gains (nfix, n, m), the output covariances copied from `shared` (nout, 36 + S). */
static void run_group(const tins_model *md, vd *st, int64_t b0, int64_t nl, int64_t T,
                      const tins_noise *noise, const double *imu, int64_t nfix, const int64_t *fix_step,
                      const double *ytrue, const double *ynoise, int64_t nout, const int64_t *out_step,
                      const tins_out *o, vd *W, const double *gains, double *Kout, const double *shared,
                      double *cov_store) {
    const int64_t S = md->S, n = md->n, m = md->m, ns = 36 + S;
    const tins_group g = group_view(md, st);
    int64_t rb[TINS_L];
    for (int l = 0; l < TINS_L; l++) rb[l] = b0 + (l < nl ? l : nl - 1);
    int64_t jf = 0, je = 0;
    vd y[TINS_MAX_ROWS];
    for (int64_t i = -1; i < T; i++) {
        if (i >= 0) {
            vd w[3], f[3];
            imu_sample(noise, imu + 6 * i, rb, i, w, f);
            if (gains)
                nav_step(md, g.p, g.v, g.R, g.x, w, f, NULL);
            else
                propagate(md, &g, w, f, W);
        }
        for (; jf < nfix && fix_step[jf] == i; jf++) {
            for (int64_t r = 0; r < m; r++)
                for (int l = 0; l < TINS_L; l++)
                    y[r][l] = ytrue[jf * m + r] + (ynoise ? ynoise[(rb[l] * nfix + jf) * m + r] : 0.0);
            if (!gains) {
                update(md, &g, y, W, Kout ? Kout + jf * n * m : NULL);
                continue;
            }
            const double *K = gains + jf * n * m;
            for (int64_t k = 0; k < n * m; k++) W[n + k] = splat(K[k]);
            apply_gain(md, g.p, g.v, g.R, g.x, W + n, y, W);
        }
        for (; je < nout && out_step[je] == i; je++) {
            if (cov_store) {
                cov_out(md, &g, 0, cov_store + je * ns, cov_store + je * ns + 36);
                continue;
            }
            record(md, o, je, b0, nl, &g, shared ? shared + je * ns : NULL);
        }
    }
}

/* Scratch of one group step: the update's (3 n m + n n + n), which also holds propagate's (6 S). */
static vd *scratch(const tins_model *md) {
    int64_t n = md->n, m = md->m, k = 3 * n * m + n * n + n;
    return aligned_alloc(64, sizeof(vd) * k); /* whole cache lines: no vector load straddles two */
}

/* Full filter for B replicates (ceil(B / L) groups in `state`), steps 0..T-1; see run_group. Returns 0, or -1
 * when scratch memory could not be allocated. */
int tins_ekf_run(const tins_model *md, double *state, int64_t B, int64_t T, const tins_noise *noise, const double *imu,
                 int64_t nfix, const int64_t *fix_step, const double *ytrue, const double *ynoise, int64_t nout,
                 const int64_t *out_step, int64_t E, int64_t e0, double *op, double *ov, double *oR, double *ox,
                 double *ocov, double *ovar) {
    const int64_t stride = tins_ekf_stride(md->S), ng = (B + TINS_L - 1) / TINS_L;
    tins_out o = {E, e0, op, ov, oR, ox, ocov, ovar};
    vd *W = scratch(md);
    if (!W) return -1;
    for (int64_t g = 0; g < ng; g++) {
        int64_t b0 = g * TINS_L, nl = B - b0 < TINS_L ? B - b0 : TINS_L;
        run_group(md, (vd *)state + g * stride, b0, nl, T, noise, imu, nfix, fix_step, ytrue, ynoise, nout,
                  out_step, &o, W, NULL, NULL, NULL, NULL);
    }
    free(W);
    return 0;
}

/* Shared-gain mode: the reference group `ref` (every lane the noise-free replicate started on the truth, fed
 * noise-free fixes) runs the full filter; its gains correct the nominal states of every replicate in `state`,
 * and its covariance is every replicate's. Same arguments as tins_ekf_run otherwise. */
int tins_ekf_shared_run(const tins_model *md, double *ref, double *state, int64_t B, int64_t T, const tins_noise *noise,
                        const double *imu, int64_t nfix, const int64_t *fix_step, const double *ytrue,
                        const double *ynoise, int64_t nout, const int64_t *out_step, int64_t E, int64_t e0,
                        double *op, double *ov, double *oR, double *ox, double *ocov, double *ovar) {
    const int64_t stride = tins_ekf_stride(md->S), ng = (B + TINS_L - 1) / TINS_L;
    const int64_t n = md->n, m = md->m;
    tins_out o = {E, e0, op, ov, oR, ox, ocov, ovar};
    vd *W = scratch(md);
    double *K = malloc(sizeof(double) * (nfix * n * m + 1));
    double *C = malloc(sizeof(double) * (nout * (36 + md->S) + 1));
    int rc = -1;
    if (W && K && C) {
        run_group(md, (vd *)ref, 0, 1, T, NULL, imu, nfix, fix_step, ytrue, NULL, nout, out_step, &o, W, NULL, K,
                  NULL, C);
        for (int64_t g = 0; g < ng; g++) {
            int64_t b0 = g * TINS_L, nl = B - b0 < TINS_L ? B - b0 : TINS_L;
            run_group(md, (vd *)state + g * stride, b0, nl, T, noise, imu, nfix, fix_step, ytrue, ynoise, nout,
                      out_step, &o, W, K, NULL, C, NULL);
        }
        rc = 0;
    }
    free(W);
    free(K);
    free(C);
    return rc;
}
