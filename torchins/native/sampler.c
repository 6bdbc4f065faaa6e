/* Keyed standard normals and the per-sample recursions of torchins.processes, for the CPU.
 *
 * Normals. Each (seed, tag, replicate, time block) key (a 64-bit hash computed in Python) names a block: a
 * fixed sequence of standard normals, value j of the block a function of (key, j) alone (counter-based), the
 * definition of `torchins.rng` on every device: u = ((mix64(key + (j + 1) gamma) >> 11) + 1/2) 2^-53, with
 * mix64 and gamma those of SplitMix64, and the normal is ndtri(u), the inverse normal CDF (Cephes' algorithm,
 * as torch.special.ndtri computes it). Any window of a block is computed directly, in any order.
 *
 * Sampler. Innovations are laid out (time, channel) per block, channels in the order of the Python plan
 * (`torchins.processes._Plan`), recursive channels first; `tins_sample` draws them chunk by chunk (ZCH rows,
 * in the L1 cache) and adds every term of every axis, in term order, into the output, carrying each
 * replicate's recursion states from call to call, so chunked sampling equals one-shot sampling bit for bit.
 * `tins_sample_drawn` does the same from normals drawn beforehand (by other threads).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "tins.h"
#if defined(__AVX2__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

/* ---------------------------------------------------------------- counter-based normals */
#define TINS_GAMMA 0x9E3779B97F4A7C15ULL
#define ZL 8   /* lanes of the recursions' vectors */
#define ZCH 64 /* rows per chunk of drawn normals (in the L1 cache) */
typedef double zvd __attribute__((vector_size(8 * ZL)));

static inline uint64_t mix64(uint64_t x) { /* SplitMix64's output function */
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
    return x ^ (x >> 31);
}

static inline double polevl(double x, const double *A, int len) {
    double r = 0.0;
    for (int i = 0; i <= len; i++) r = r * x + A[i];
    return r;
}

/* Cephes' ndtri coefficients: P0/Q0 the central branch, P1/Q1 and P2/Q2 the tail for x < 8 and x >= 8. */
static const double NDTRI_P0[5] = {-5.99633501014107895267E1, 9.80010754185999661536E1, -5.66762857469070293439E1,
                                   1.39312609387279679503E1, -1.23916583867381258016E0};
static const double NDTRI_Q0[9] = {1.0, 1.95448858338141759834E0, 4.67627912898881538453E0, 8.63602421390890590575E1,
                                   -2.25462687854119370527E2, 2.00260212380060660359E2, -8.20372256168333339912E1,
                                   1.59056225126211695515E1, -1.18331621121330003142E0};
static const double NDTRI_P1[9] = {4.05544892305962419923E0, 3.15251094599893866154E1, 5.71628192246421288162E1,
                                   4.40805073893200834700E1, 1.46849561928858024014E1, 2.18663306850790267539E0,
                                   -1.40256079171354495875E-1, -3.50424626827848203418E-2, -8.57456785154685413611E-4};
static const double NDTRI_Q1[9] = {1.0, 1.57799883256466749731E1, 4.53907635128879210584E1, 4.13172038254672030440E1,
                                   1.50425385692907503408E1, 2.50464946208309415979E0, -1.42182922854787788574E-1,
                                   -3.80806407691578277194E-2, -9.33259480895457427372E-4};
static const double NDTRI_P2[9] = {3.23774891776946035970E0, 6.91522889068984211695E0, 3.93881025292474443415E0,
                                   1.33303460815807542389E0, 2.01485389549179081538E-1, 1.23716634817820021358E-2,
                                   3.01581553508235416007E-4, 2.65806974686737550832E-6, 6.23974539184983293730E-9};
static const double NDTRI_Q2[9] = {1.0, 6.02427039364742014255E0, 3.67983563856160859403E0, 1.37702099489081330271E0,
                                   2.16236993594496635890E-1, 1.34204006088543189037E-2, 3.28014464682127739104E-4,
                                   2.89247864745380683936E-6, 6.79019408009981274425E-9};

/* Inverse of the standard normal CDF at y in (0, 1): Cephes ndtri, the operations of torch's calc_ndtri. */
static double ndtri(double y0) {
    static const double s2pi = 2.50662827463100050242E0;
    int code = 1;
    double y = y0;
    if (y > 1.0 - 0.13533528323661269189) { /* exp(-2) */
        y = 1.0 - y;
        code = 0;
    }
    if (y > 0.13533528323661269189) {
        y = y - 0.5;
        const double y2 = y * y;
        const double x = y + y * (y2 * polevl(y2, NDTRI_P0, 4) / polevl(y2, NDTRI_Q0, 8));
        return x * s2pi;
    }
    const double x = sqrt(-2.0 * log(y));
    const double x0 = x - log(x) / x;
    const double z = 1.0 / x;
    const double x1 = x < 8.0 ? z * polevl(z, NDTRI_P1, 8) / polevl(z, NDTRI_Q1, 8)
                              : z * polevl(z, NDTRI_P2, 8) / polevl(z, NDTRI_Q2, 8);
    return code ? -(x0 - x1) : x0 - x1;
}

/* Value j of the block of `key` (header). The uniform is never 0 or 1, so the normal is finite (|z| < 8.3). */
static inline double counter_uniform(uint64_t key, uint64_t j) {
    /* x >> 11 < 2^53: the signed conversion is exact and, unlike the unsigned one, a vector instruction */
    return ((double)(int64_t)(mix64(key + (j + 1) * TINS_GAMMA) >> 11) + 0.5) * 0x1.0p-53;
}

#define NCH 256 /* values per pass of fill_normals (its scratch stays in the L1 cache) */

/* Values j0 .. j0 + n - 1 of the block of `key` into out (n): ndtri of their uniforms, the same operations on
 * the same values as `ndtri`, so the same bits, but arranged in passes over NCH values that the compiler
 * vectorises, with no branch on a value: the central branch for every value, then the tail values (about 27%)
 * compacted and taken through libm's log in dense loops. A scalar ndtri branches at random and runs 2-3x
 * slower. The x >= 8 branch (y < e^-32, probability about 1e-14) is redone by `ndtri`. */
static void fill_normals(uint64_t key, uint64_t j0, int64_t n, double *restrict out) {
    static const double e2 = 0.13533528323661269189, s2pi = 2.50662827463100050242E0;
    double a[NCH], w[NCH], lw[NCH];
    int32_t flip[NCH], tail[NCH];
    for (int64_t base = 0; base < n; base += NCH) {
        const int m = n - base < NCH ? (int)(n - base) : NCH;
        double *restrict o = out + base;
        for (int i = 0; i < m; i++) { /* ndtri's y, flipped to the lower half above 1 - e^-2 */
            const double y = counter_uniform(key, j0 + (uint64_t)(base + i));
            flip[i] = y > 1.0 - e2;
            a[i] = flip[i] ? 1.0 - y : y;
        }
        for (int i = 0; i < m; i++) { /* central branch, kept where a > e^-2 */
            const double c = a[i] - 0.5, c2 = c * c;
            o[i] = (c + c * (c2 * polevl(c2, NDTRI_P0, 4) / polevl(c2, NDTRI_Q0, 8))) * s2pi;
        }
        int k = 0;
        for (int i = 0; i < m; i++) {
            tail[k] = i;
            k += a[i] <= e2;
        }
        for (int t = 0; t < k; t++) w[t] = log(a[tail[t]]);
        for (int t = 0; t < k; t++) w[t] = sqrt(-2.0 * w[t]);
        for (int t = 0; t < k; t++) lw[t] = log(w[t]);
        int rare = 0;
        for (int t = 0; t < k; t++) {
            const double x = w[t], z = 1.0 / x;
            lw[t] = (x - lw[t] / x) - z * polevl(z, NDTRI_P1, 8) / polevl(z, NDTRI_Q1, 8);
            rare |= !(x < 8.0);
        }
        for (int t = 0; t < k; t++) o[tail[t]] = flip[tail[t]] ? lw[t] : -lw[t];
        if (rare)
            for (int t = 0; t < k; t++)
                if (!(w[t] < 8.0)) o[tail[t]] = ndtri(counter_uniform(key, j0 + (uint64_t)(base + tail[t])));
    }
}

/* Rows [lo, hi) of the normal block of `key` (rows of `ch` values) into out (hi - lo, ch), contiguous. */
static void block_rows(uint64_t key, int64_t ch, int64_t lo, int64_t hi, double *out) {
    fill_normals(key, (uint64_t)(lo * ch), (hi - lo) * ch, out);
}

/* Row range [lo, hi) of block k (first sample s) inside the window [t0, t0 + T). */
static inline int64_t window_rows(int64_t s, int64_t bl, int64_t t0, int64_t T, int64_t *lo, int64_t *hi) {
    *lo = t0 > s ? t0 - s : 0;
    *hi = t0 + T < s + bl ? t0 + T - s : bl;
    return *hi > *lo;
}

/* Normals of samples [t0, t0 + T): out (B, T, ch) with replicate stride `ostride` values (row stride ch);
 * keys (B, nb) with replicate stride `kstride`, of blocks t0 / block ... (t0 + T - 1) / block. Returns 0. */
int tins_normals(int64_t B, int64_t ch, int64_t block, int64_t t0, int64_t T, const uint64_t *keys, int64_t nb,
                 int64_t kstride, double *out, int64_t ostride) {
    int64_t b0 = t0 / block, lo, hi;
    for (int64_t r = 0; r < B; r++)
        for (int64_t k = 0; k < nb; k++) {
            int64_t s = (b0 + k) * block;
            if (window_rows(s, block, t0, T, &lo, &hi))
                block_rows(keys[r * kstride + k], ch, lo, hi, out + r * ostride + (s + lo - t0) * ch);
        }
    return 0;
}

/* Values j0 .. j0 + n - 1 of the block of `key` into out (n): the generator itself, for tests. */
void tins_counter_normals(uint64_t key, int64_t j0, int64_t n, double *out) {
    fill_normals(key, (uint64_t)j0, n, out);
}

/* ---------------------------------------------------------------- sampler */
#define RG 4     /* rows summed side by side: independent chains of additions */
#define NG_MAX 2 /* recursions held in registers: up to NG_MAX vectors of 8 */
#define ZPAD (8 * NG_MAX) /* readable values after the last row of z */

/* Values per row in the scratch v: channels, DR terms, RC terms, the -0.0 slot, vector padding. */
static inline int64_t row_values(const tins_sampler *sp) { return sp->n_innov + sp->n_dr + sp->n_rc + 1 + ZPAD; }

/* The term values v (n, row_values) of rows [0, n) (samples t_abs .. t_abs + n - 1) of one replicate: z (n,
 * n_innov) its normals, followed by ZPAD readable values; xr (n_rec,) the recursions in units of their
 * innovation sd, qp (n_qn,) the previous QN normals (both advanced), cr (n_rc,) the RC constants. A row's
 * values are [b x_t (x_t = phi x_{t-1} + z_t) on recursive channels, sigma z_t (WN) or s (z_t - z_{t-1}) (QN)
 * on the others, omega (t + 1) of each DR, c of each RC, -0.0].
 * ng > 0: the n_rec <= 8 ng recursions stay in ng vector registers; wide: the n_innov - n_rec <= 8 other
 * channels are computed in one vector. Their lanes past the channels compute on padding, with zero
 * coefficients, and are overwritten or unused. */
static inline __attribute__((always_inline)) void values_impl(const tins_sampler *restrict sp,
                                                              const double *restrict z, int64_t n,
                                                              int64_t t_abs, double *restrict xr,
                                                              double *restrict qp, const double *restrict cr,
                                                              double *restrict v, const int ng, const int wide) {
    const int64_t C = sp->n_innov, R = sp->n_rec, D = sp->n_dr, nv = row_values(sp), O = C - R;
    const double *restrict phi = sp->phi, *restrict sig = sp->sig, *restrict scale = sp->scale;
    const double *restrict keep = sp->keep, *restrict omega = sp->omega;
    const int64_t *restrict qslot = sp->qslot;
    /* other channel R + c: its previous normal (QN) or 0 (WN: z - 0 = z exactly) */
    double prev[O > 0 ? O : 1];
    for (int64_t c = 0; c < O; c++) prev[c] = keep[R + c] != 0 ? qp[qslot[R + c]] : 0.0;
    zvd xg[NG_MAX], pg[NG_MAX], sg[NG_MAX], po, so, ko;
    for (int g = 0; g < ng; g++)
        for (int l = 0; l < ZL; l++) {
            int64_t r = ZL * g + l;
            xg[g][l] = r < R ? xr[r] : 0.0;
            pg[g][l] = r < R ? phi[r] : 0.0;
            sg[g][l] = r < R ? sig[r] : 0.0;
        }
    if (wide)
        for (int l = 0; l < ZL; l++) {
            po[l] = l < O ? prev[l] : 0.0;
            so[l] = l < O ? scale[R + l] : 0.0;
            ko[l] = l < O ? keep[R + l] : 0.0;
        }
    for (int64_t t = 0; t < n; t++) {
        const double *zt = z + t * C;
        double *vt = v + t * nv;
        zvd zz;
        if (ng) {
            for (int g = 0; g < ng; g++) {
                memcpy(&zz, zt + ZL * g, sizeof zz);
                xg[g] = pg[g] * xg[g] + zz;
                zz = sg[g] * xg[g];
                memcpy(vt + ZL * g, &zz, sizeof zz);
            }
        } else {
            for (int64_t r = 0; r < R; r++) { /* independent recursions, side by side */
                double x = phi[r] * xr[r] + zt[r];
                xr[r] = x;
                vt[r] = sig[r] * x;
            }
        }
        if (wide) {
            memcpy(&zz, zt + R, sizeof zz);
            zvd y = so * (zz - po);
            po = ko * zz;
            memcpy(vt + R, &y, sizeof y);
        } else {
            for (int64_t c = 0; c < O; c++) {
                vt[R + c] = scale[R + c] * (zt[R + c] - prev[c]);
                prev[c] = keep[R + c] * zt[R + c];
            }
        }
        for (int64_t d = 0; d < D; d++) vt[C + d] = (double)(t_abs + t + 1) * omega[d];
        for (int64_t k = 0; k < sp->n_rc; k++) vt[C + D + k] = cr[k];
        vt[C + D + sp->n_rc] = -0.0;
    }
    for (int g = 0; g < ng; g++)
        for (int l = 0; l < ZL && ZL * g + l < R; l++) xr[ZL * g + l] = xg[g][l];
    if (wide)
        for (int l = 0; l < ZL && l < O; l++) prev[l] = po[l];
    for (int64_t c = 0; c < O; c++)
        if (keep[R + c] != 0) qp[qslot[R + c]] = prev[c];
}

/* Add the rows' terms into o (n, n_axes), each output its terms in their order; A3 > 0: n_axes == A3. */
static inline __attribute__((always_inline)) void sum_impl(const tins_sampler *restrict sp,
                                                           const double *restrict v, int64_t n,
                                                           double *restrict o, const int A3) {
    const int64_t A = A3 ? A3 : sp->n_axes, nv = row_values(sp), K = sp->depth;
    const int64_t *restrict src = sp->src;
    int64_t t = 0;
    if (A3) /* RG rows x A3 axes of independent chains, in registers */
        for (; t + RG <= n; t += RG) {
            double acc[A3 > 0 ? A3 : 1][RG];
            double *ot = o + t * A;
            const double *vr[RG]; /* row pointers: one addressing mode per load */
            for (int i = 0; i < RG; i++) vr[i] = v + (t + i) * nv;
            for (int a = 0; a < A3; a++)
                for (int i = 0; i < RG; i++) acc[a][i] = ot[i * A + a];
            for (int64_t k = 0; k < K; k++)
                for (int a = 0; a < A3; a++) {
                    const int64_t s = src[k * A + a];
                    for (int i = 0; i < RG; i++) acc[a][i] += vr[i][s];
                }
            for (int a = 0; a < A3; a++)
                for (int i = 0; i < RG; i++) ot[i * A + a] = acc[a][i];
        }
    for (; t < n; t++)
        for (int64_t a = 0; a < A; a++) {
            double acc = o[t * A + a];
            for (int64_t k = 0; k < K; k++) acc += v[t * nv + src[k * A + a]];
            o[t * A + a] = acc;
        }
}

#define VALUES(name, ng, wide)                                                                                 \
    static void name(const tins_sampler *sp, const double *z, int64_t n, int64_t t_abs, double *xr,          \
                     double *qp, const double *cr, double *v) {                                                 \
        values_impl(sp, z, n, t_abs, xr, qp, cr, v, ng, wide);                                                  \
    }
VALUES(values_00, 0, 0)
VALUES(values_01, 0, 1)
VALUES(values_10, 1, 0)
VALUES(values_11, 1, 1)
VALUES(values_20, 2, 0)
VALUES(values_21, 2, 1)
/* scalar code: packing the scattered values into vectors costs more than it saves */
#define SUM(name, a3)                                                                                          \
    __attribute__((optimize("no-tree-slp-vectorize", "no-tree-loop-vectorize"))) static void name(             \
        const tins_sampler *sp, const double *v, int64_t n, double *o) {                                        \
        sum_impl(sp, v, n, o, a3);                                                                              \
    }
SUM(sum_any, 0)
SUM(sum_1, 1)
SUM(sum_3, 3)

typedef struct {
    void (*values)(const tins_sampler *, const double *, int64_t, int64_t, double *, double *, const double *,
                   double *);
    void (*sum)(const tins_sampler *, const double *, int64_t, double *);
} recur_fns;

/* The variants for the sampler's channel and axis counts. */
static recur_fns recur_for(const tins_sampler *sp) {
    static void (*const values[3][2])(const tins_sampler *, const double *, int64_t, int64_t, double *, double *,
                                      const double *, double *) = {
        {values_00, values_01}, {values_10, values_11}, {values_20, values_21}};
    int64_t R = sp->n_rec, O = sp->n_innov - sp->n_rec;
    int ng = R == 0 || R > ZL * NG_MAX ? 0 : (int)((R + ZL - 1) / ZL);
    recur_fns f = {values[ng][O > 0 && O <= ZL], sp->n_axes == 3 ? sum_3 : sp->n_axes == 1 ? sum_1 : sum_any};
    return f;
}

/* Add rows [0, n <= ZCH) of one replicate into o (n, n_axes) (see values_impl; v holds ZCH rows). */
static inline void recur(const recur_fns *f, const tins_sampler *sp, const double *z, int64_t n, int64_t t_abs,
                         double *xr, double *qp, const double *cr, double *o, double *v) {
    f->values(sp, z, n, t_abs, xr, qp, cr, v);
    f->sum(sp, v, n, o);
}

/* Add samples [t0, t0 + T) of replicates 0..B-1 into out (B, T, n_axes) (float64). keys (B, nb) name the
 * innovation blocks; states: rec (B, n_rec) recursions in units of their innovation sd, qn_prev (B, n_qn) the
 * previous QN normal, rc (B, n_rc) the constants; rec and qn_prev are advanced. Returns 0, or -1 when out of
 * memory. */
int tins_sample(const tins_sampler *sp, int64_t B, int64_t t0, int64_t T, const uint64_t *keys, int64_t nb,
                double *rec, double *qn_prev, const double *rc, double *out) {
    const int64_t C = sp->n_innov, A = sp->n_axes, bl = sp->block, R = sp->n_rec;
    const int64_t b0 = t0 / bl;
    double *buf = calloc((size_t)(ZCH * C + ZPAD + ZCH * row_values(sp)), sizeof(double));
    if (!buf) return -1;
    double *v = buf + ZCH * C + ZPAD;
    const recur_fns f = recur_for(sp);
    int64_t lo, hi;
    for (int64_t r = 0; r < B; r++) {
        double *xr = rec + r * R, *qp = qn_prev + r * sp->n_qn;
        const double *cr = rc + r * sp->n_rc;
        for (int64_t k = 0; k < nb; k++) {
            int64_t s = (b0 + k) * bl;
            if (!window_rows(s, bl, t0, T, &lo, &hi)) continue;
            for (int64_t a = lo; a < hi; a += ZCH) {
                int64_t b = hi < a + ZCH ? hi : a + ZCH;
                block_rows(keys[r * nb + k], C, a, b, buf);
                recur(&f, sp, buf, b - a, s + a, xr, qp, cr, out + (r * T + s + a - t0) * A, v);
            }
        }
    }
    free(buf);
    return 0;
}

/* tins_sample for one replicate from its normals z (T, n_innov) of samples [t0, t0 + T), drawn beforehand
 * (`tins_normals`); z is not modified. */
int tins_sample_drawn(const tins_sampler *sp, int64_t t0, int64_t T, const double *z, double *rec,
                      double *qn_prev, const double *rc, double *out) {
    const int64_t C = sp->n_innov;
    double *buf = calloc((size_t)(ZCH * C + ZPAD + ZCH * row_values(sp)), sizeof(double));
    if (!buf) return -1;
    double *v = buf + ZCH * C + ZPAD;
    const recur_fns f = recur_for(sp);
    for (int64_t a = 0; a < T; a += ZCH) { /* through the padded chunk buffer (recur reads past the last row) */
        int64_t n = T - a < ZCH ? T - a : ZCH;
        memcpy(buf, z + a * C, (size_t)(n * C) * sizeof(double));
        recur(&f, sp, buf, n, t0 + a, rec, qn_prev, rc, out + a * sp->n_axes, v);
    }
    free(buf);
    return 0;
}
