/* Keyed standard normals and the per-sample recursions of torchins.processes, for the CPU.
 *
 * Normals. Each (seed, tag, replicate, time block) key (a 64-bit hash computed in Python) names a block: a
 * fixed sequence of standard normals. The sequence interleaves ZL = 8 sub-streams: value p of the block is the
 * (p / 8)-th draw of sub-stream p % 8. A draw is a 256-layer ziggurat (Marsaglia and Tsang, 2000), exact:
 * rejection makes the draws standard normal, with the tail beyond r sampled by Marsaglia's exponential method.
 * Its first 64-bit word (8 bits choose the layer, 1 the sign and 52 the magnitude, so no bit is used twice)
 * comes from the main generator of the sub-stream, and the words of its rare rejections and tails from the
 * sub-stream's slow-path generator. Both are xoshiro256++ generators whose states are splitmix64 words of the
 * sequence started at the key (as the generator's authors recommend for seeding): words 4j .. 4j + 3 for the
 * main generator of sub-stream j, 4 (8 + j) .. 4 (8 + j) + 3 for its slow-path generator.
 *
 * The 8 main generators advance in lockstep in one vector (GCC vector extensions: AVX-512 where the CPU has
 * it, narrower vectors or scalar code elsewhere): the fast path of the ziggurat (98.5 % of the draws) is a few
 * integer operations, two table lookups and one multiplication per lane. The draws whose candidate falls
 * outside its layer's rectangle are finished afterwards, in order, in scalar code on their sub-stream's
 * slow-path generator, so the main generators never wait. Each sub-stream's sequence is thus exactly that of
 * the scalar algorithm (`tins_normals_ref` computes it sub-stream by sub-stream), the values do not depend on
 * the vector width, and any window of a block equals the same window of the whole block.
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
#if defined(__AVX2__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

/* ---------------------------------------------------------------- xoshiro256++ */
typedef struct {
    uint64_t s[4];
} tins_rng;

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static inline uint64_t splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static inline uint64_t rng_next(tins_rng *g) {
    uint64_t *s = g->s;
    uint64_t r = rotl(s[0] + s[3], 23) + s[0];
    uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return r;
}

/* uniform in (0, 1] */
static inline double rng_unit(tins_rng *g) { return ((rng_next(g) >> 11) + 1) * 0x1.0p-53; }

#define ZL 8 /* sub-streams per block */

/* Sub-stream j of block `key`: splitmix64 is a counter generator, so its words 4j .. 4j + 3 are reached by
 * starting it 4j steps on. */
static void lane_seed(tins_rng *g, uint64_t key, int j) {
    uint64_t x = key + (uint64_t)(4 * j) * 0x9E3779B97F4A7C15ULL;
    for (int i = 0; i < 4; i++) g->s[i] = splitmix64(&x);
}

/* ---------------------------------------------------------------- ziggurat */
#define ZN 256
static const double ZR = 3.6541528853610088; /* start of the tail */
static const double ZV = 4.92867323399e-3;   /* area of each layer */
static uint64_t zk[ZN];
static double zw[ZN], zf[ZN];

__attribute__((constructor)) static void zig_tables(void) {
    const double m = 0x1.0p52;
    double dn = ZR, tn = dn;
    double q = ZV / exp(-0.5 * dn * dn);
    zk[0] = (uint64_t)((dn / q) * m);
    zk[1] = 0;
    zw[0] = q / m;
    zw[ZN - 1] = dn / m;
    zf[0] = 1.0;
    zf[ZN - 1] = exp(-0.5 * dn * dn);
    for (int i = ZN - 2; i >= 1; i--) {
        dn = sqrt(-2.0 * log(ZV / dn + exp(-0.5 * dn * dn)));
        zk[i + 1] = (uint64_t)((dn / tn) * m);
        tn = dn;
        zf[i] = exp(-0.5 * dn * dn);
        zw[i] = dn / m;
    }
}

/* The candidate of word r in its layer (sign applied) and whether it lies in the layer's rectangle. */
static inline double zig_candidate(uint64_t r, int *inside) {
    int i = (int)(r & 0xff);
    uint64_t u = r >> 12; /* 52 bits */
    double x = u * zw[i];
    *inside = u < zk[i];
    return (r >> 8) & 1 ? -x : x;
}

/* Finish a draw whose first candidate x (from word r) fell outside its rectangle. */
static double zig_slow(tins_rng *g, uint64_t r, double x) {
    for (;;) {
        int i = (int)(r & 0xff), inside;
        if (i == 0) { /* tail: x > r with density ~ exp(-x^2 / 2) */
            double a, b;
            do {
                a = -log(rng_unit(g)) / ZR;
                b = -log(rng_unit(g));
            } while (b + b < a * a);
            return (r >> 8) & 1 ? -(ZR + a) : ZR + a;
        }
        if (zf[i] + rng_unit(g) * (zf[i - 1] - zf[i]) < exp(-0.5 * x * x)) return x;
        /* rejected: draw again */
        r = rng_next(g);
        x = zig_candidate(r, &inside);
        if (inside) return x;
    }
}

/* ---------------------------------------------------------------- the 8 sub-streams in lockstep */
typedef uint64_t zvu __attribute__((vector_size(8 * ZL)));
typedef double zvd __attribute__((vector_size(8 * ZL)));

typedef struct {
    zvu s0, s1, s2, s3;   /* lane j: the main generator of sub-stream j (first word of each draw) */
    tins_rng slow[ZL];    /* lane j: its slow-path generator (words of the rare rejections and tails) */
} zig8;

static void zig8_seed(zig8 *g, uint64_t key) {
    for (int j = 0; j < ZL; j++) {
        tins_rng l;
        lane_seed(&l, key, j);
        g->s0[j] = l.s[0];
        g->s1[j] = l.s[1];
        g->s2[j] = l.s[2];
        g->s3[j] = l.s[3];
        lane_seed(&g->slow[j], key, ZL + j);
    }
}

static inline __attribute__((always_inline)) zvu vrotl(zvu x, int k) { return (x << k) | (x >> (64 - k)); }

/* w[l] = zw[ix[l]]; returns the bit mask of the lanes l whose u[l] < zk[ix[l]] (both below 2^52). */
static inline __attribute__((always_inline)) unsigned zig8_lookup(zvu ix, zvu u, zvd *w) {
#if defined(__AVX512F__) && ZL == 8
    __m512i i = (__m512i)ix;
    *w = (zvd)_mm512_i64gather_pd(i, zw, 8);
    return _mm512_cmplt_epu64_mask((__m512i)u, _mm512_i64gather_epi64(i, (const void *)zk, 8));
#elif defined(__AVX2__) && ZL == 8
    __m256i i[2], uh[2];
    __m256d wh[2];
    memcpy(i, &ix, sizeof i);
    memcpy(uh, &u, sizeof uh);
    unsigned m = 0;
    for (int h = 0; h < 2; h++) {
        wh[h] = _mm256_i64gather_pd(zw, i[h], 8);
        __m256i k = _mm256_i64gather_epi64((const long long *)zk, i[h], 8);
        m |= (unsigned)_mm256_movemask_pd(_mm256_castsi256_pd(_mm256_cmpgt_epi64(k, uh[h]))) << (4 * h);
    }
    memcpy(w, wh, sizeof wh);
    return m;
#else
    unsigned m = 0;
    for (int l = 0; l < ZL; l++) {
        (*w)[l] = zw[ix[l]];
        m |= (unsigned)(u[l] < zk[ix[l]]) << l;
    }
    return m;
#endif
}

#define ZBATCH 256 /* steps between two passes of the slow path */

/* The next n draws of every lane: out[8 m + j] = draw m of lane j (8 n values). The fast path runs for all
 * lanes in lockstep; the steps where some lane's candidate fell outside its rectangle are recorded and
 * finished afterwards, in order, each lane on its own slow-path generator, so the main generators never wait
 * for the slow path. */
static void zig8_fill(zig8 *restrict g, double *restrict out, int64_t n) {
    const zvu exp52 = (zvu){0} + 0x4330000000000000ULL; /* bits of 2^52 */
    zvu rr[ZBATCH];
    int64_t rm[ZBATCH];
    unsigned rout[ZBATCH];
    zvu s0 = g->s0, s1 = g->s1, s2 = g->s2, s3 = g->s3;
    for (int64_t m0 = 0; m0 < n; m0 += ZBATCH) {
        int64_t m1 = n - m0 < ZBATCH ? n : m0 + ZBATCH, nr = 0;
        for (int64_t m = m0; m < m1; m++) {
            zvu r = vrotl(s0 + s3, 23) + s0;
            zvu t = s1 << 17;
            s2 ^= s0;
            s3 ^= s1;
            s1 ^= s2;
            s0 ^= s3;
            s2 ^= t;
            s3 = vrotl(s3, 45);

            zvu u = r >> 12;
            zvd w;
            unsigned inside = zig8_lookup(r & 0xff, u, &w);
            /* u < 2^52 converts exactly through the bits of 2^52 + u, as the scalar path's (double)u */
            zvd x = ((zvd)(u | exp52) - 0x1.0p52) * w;
            x = (zvd)((zvu)x ^ ((r & 0x100) << 55));
            memcpy(out + ZL * m, &x, sizeof x);
            /* recorded always, kept where some lane was rejected: no branch to mispredict */
            rr[nr] = r;
            rm[nr] = m;
            rout[nr] = ~inside & ((1u << ZL) - 1);
            nr += rout[nr] != 0;
        }
        for (int64_t q = 0; q < nr; q++) {
            double *o = out + ZL * rm[q];
            for (unsigned b = rout[q]; b; b &= b - 1) {
                int l = __builtin_ctz(b);
                o[l] = zig_slow(&g->slow[l], rr[q][l], o[l]);
            }
        }
    }
    g->s0 = s0, g->s1 = s1, g->s2 = s2, g->s3 = s3;
}

#define ZCH 64 /* rows per chunk: a chunk starts at a multiple of 8 values whatever the channel count */

/* The values of the next chunk of `len` values (len <= ZCH * ch; rounded up to a multiple of 8) into buf. */
static void zig8_chunk(zig8 *g, int64_t len, double *buf) { zig8_fill(g, buf, (len + ZL - 1) / ZL); }

/* Draw and drop the first `rows` rows (a multiple of ZCH) of g's block, through buf. */
static void zig8_skip_rows(zig8 *g, int64_t rows, int64_t ch, double *buf) {
    for (int64_t r = 0; r < rows; r += ZCH) zig8_chunk(g, ZCH * ch, buf);
}

/* Rows [lo, hi) of the normal block of `key` (rows of `ch` values) into out (hi - lo, ch) with row stride
 * `ostride`; buf holds ZCH * ch values. */
static void block_rows(uint64_t key, int64_t ch, int64_t lo, int64_t hi, double *out, int64_t ostride,
                       double *buf) {
    zig8 g;
    zig8_seed(&g, key);
    int64_t c0 = lo - lo % ZCH;
    zig8_skip_rows(&g, c0, ch, buf);
    for (; c0 < hi; c0 += ZCH) {
        int64_t a = lo > c0 ? lo : c0, b = hi < c0 + ZCH ? hi : c0 + ZCH;
        if (a == c0 && b == c0 + ZCH && ostride == ch) { /* a whole chunk, in place */
            zig8_chunk(&g, ZCH * ch, out + (c0 - lo) * ch);
            continue;
        }
        zig8_chunk(&g, (b - c0) * ch, buf);
        for (int64_t t = a; t < b; t++) memcpy(out + (t - lo) * ostride, buf + (t - c0) * ch, ch * sizeof(double));
    }
}

/* Row range [lo, hi) of block k (first sample s) inside the window [t0, t0 + T). */
static inline int64_t window_rows(int64_t s, int64_t bl, int64_t t0, int64_t T, int64_t *lo, int64_t *hi) {
    *lo = t0 > s ? t0 - s : 0;
    *hi = t0 + T < s + bl ? t0 + T - s : bl;
    return *hi > *lo;
}

/* Normals of samples [t0, t0 + T): out (B, T, ch) with replicate stride `ostride` values (row stride ch);
 * keys (B, nb) with replicate stride `kstride`, of blocks t0 / block ... (t0 + T - 1) / block. */
int tins_normals(int64_t B, int64_t ch, int64_t block, int64_t t0, int64_t T, const uint64_t *keys, int64_t nb,
                 int64_t kstride, double *out, int64_t ostride) {
    double *buf = malloc((size_t)(ZCH * ch + ZL) * sizeof(double));
    if (!buf) return -1;
    int64_t b0 = t0 / block, lo, hi;
    for (int64_t r = 0; r < B; r++)
        for (int64_t k = 0; k < nb; k++) {
            int64_t s = (b0 + k) * block;
            if (window_rows(s, block, t0, T, &lo, &hi))
                block_rows(keys[r * kstride + k], ch, lo, hi, out + r * ostride + (s + lo - t0) * ch, ch, buf);
        }
    free(buf);
    return 0;
}

/* Values [0, n) of the block of `key` by the scalar generator, lane by lane: the definition of the sequence
 * that the vector code reproduces. */
void tins_normals_ref(uint64_t key, int64_t n, double *out) {
    for (int j = 0; j < ZL; j++) {
        tins_rng g, slow;
        lane_seed(&g, key, j);
        lane_seed(&slow, key, ZL + j);
        for (int64_t p = j; p < n; p += ZL) {
            int inside;
            uint64_t r = rng_next(&g);
            double x = zig_candidate(r, &inside);
            out[p] = inside ? x : zig_slow(&slow, r, x);
        }
    }
}

/* ---------------------------------------------------------------- sampler */
typedef struct {
    int64_t n_axes, n_innov, block, n_rec, n_qn, n_dr, n_rc;
    int64_t depth;        /* most terms of an axis */
    const int64_t *src;   /* (depth, n_axes) index in a row's values v (below) of term k of each axis; an axis
                             with fewer terms adds the -0.0 of slot n_innov + n_dr + n_rc (x + -0.0 = x) */
    const double *phi;    /* (n_rec,) recursion coefficient of recursion r (innovation channel r) */
    const double *sig;    /* (n_rec,) sd of its innovation */
    const double *scale;  /* (n_innov,) channels n_rec..: sigma (WN) or sqrt(q2) (QN) */
    const double *keep;   /* (n_innov,) 1 on QN channels (their previous normal is kept), 0 on WN channels */
    const int64_t *qslot; /* (n_innov,) QN channels: index in qn_prev */
    const double *omega;  /* (n_dr,) drift rates */
} tins_sampler;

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
            zig8 g;
            int64_t c0 = lo - lo % ZCH;
            if (C) {
                zig8_seed(&g, keys[r * nb + k]);
                zig8_skip_rows(&g, c0, C, buf);
            }
            for (; c0 < hi; c0 += ZCH) {
                int64_t a = lo > c0 ? lo : c0, b = hi < c0 + ZCH ? hi : c0 + ZCH;
                if (C) zig8_chunk(&g, (b - c0) * C, buf);
                recur(&f, sp, buf + (a - c0) * C, b - a, s + a, xr, qp, cr, out + (r * T + s + a - t0) * A, v);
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
