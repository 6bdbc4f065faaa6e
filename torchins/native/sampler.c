/* Keyed standard normals and the per-sample recursions of torchins.processes, for the CPU.
 *
 * Normals. Each (seed, tag, replicate, time block) key (a 64-bit hash computed in Python) seeds its own
 * xoshiro256++ generator (state filled by splitmix64, as its authors recommend); the generator's 64-bit words
 * feed a 256-layer ziggurat (Marsaglia and Tsang, 2000): 8 bits choose the layer, 1 the sign and 52 the
 * magnitude, so no bit is used twice. The ziggurat is exact: rejection makes the draws standard normal, with
 * the tail beyond r sampled by Marsaglia's exponential method. A block's values are a fixed sequence, so any
 * prefix of it is the same whatever window asked for it.
 *
 * Sampler. Innovations are laid out (time, channel) per block, channels in the order of the Python plan
 * (`torchins.processes._Plan`); `tins_sample` draws them and adds every term of every axis, in term order, into
 * the output, carrying each replicate's recursion states from call to call, so chunked sampling equals
 * one-shot sampling bit for bit.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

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

static inline void rng_seed(tins_rng *g, uint64_t key) {
    for (int i = 0; i < 4; i++) g->s[i] = splitmix64(&key);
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

/* ---------------------------------------------------------------- ziggurat */
#define ZN 256
static const double ZR = 3.6541528853610088;  /* start of the tail */
static const double ZV = 4.92867323399e-3;    /* area of each layer */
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

static double zig_slow(tins_rng *g, int i, int neg, double x) {
    for (;;) {
        if (i == 0) { /* tail: x > r with density ~ exp(-x^2 / 2) */
            double a, b;
            do {
                a = -log(rng_unit(g)) / ZR;
                b = -log(rng_unit(g));
            } while (b + b < a * a);
            return neg ? -(ZR + a) : ZR + a;
        }
        if (zf[i] + rng_unit(g) * (zf[i - 1] - zf[i]) < exp(-0.5 * x * x)) return x;
        /* rejected: draw again */
        uint64_t r = rng_next(g);
        i = (int)(r & 0xff);
        neg = (int)((r >> 8) & 1);
        uint64_t u = r >> 12;
        x = u * zw[i];
        if (neg) x = -x;
        if (u < zk[i]) return x;
    }
}

static inline double zig_normal(tins_rng *g) {
    uint64_t r = rng_next(g);
    int i = (int)(r & 0xff);
    uint64_t u = r >> 12; /* 52 bits */
    double x = u * zw[i];
    if ((r >> 8) & 1) x = -x;
    if (u < zk[i]) return x;
    return zig_slow(g, i, (int)((r >> 8) & 1), x);
}

/* Rows [lo, hi) of the normal block of `key` (rows of `ch` values), written to out (hi - lo, ch) with row
 * stride `ostride`; rows before lo are drawn and dropped (the block is one sequence). */
static void block_rows(uint64_t key, int64_t ch, int64_t lo, int64_t hi, double *out, int64_t ostride) {
    tins_rng g;
    rng_seed(&g, key);
    for (int64_t i = 0; i < lo * ch; i++) (void)zig_normal(&g);
    for (int64_t t = lo; t < hi; t++) {
        double *o = out + (t - lo) * ostride;
        for (int64_t c = 0; c < ch; c++) o[c] = zig_normal(&g);
    }
}

/* Normals (B, T, ch) of samples [t0, t0 + T): keys (B, nb) of blocks t0 / block ... (t0 + T - 1) / block. */
void tins_normals(int64_t B, int64_t ch, int64_t block, int64_t t0, int64_t T, const uint64_t *keys, int64_t nb,
                  double *out) {
    int64_t b0 = t0 / block;
    for (int64_t r = 0; r < B; r++) {
        for (int64_t k = 0; k < nb; k++) {
            int64_t s = (b0 + k) * block;
            int64_t lo = t0 > s ? t0 - s : 0, hi = t0 + T < s + block ? t0 + T - s : block;
            if (hi > lo) block_rows(keys[r * nb + k], ch, lo, hi, out + (r * T + s + lo - t0) * ch, ch);
        }
    }
}

/* ---------------------------------------------------------------- sampler */
enum { K_REC = 0, K_WN = 1, K_QN = 2, K_DR = 3, K_RC = 4 };

typedef struct {
    int64_t n_axes, n_terms, n_innov, block;
    const int64_t *axis;  /* (n_terms,) output axis of each term, terms of an axis in their order */
    const int64_t *kind;  /* (n_terms,) K_* */
    const int64_t *slot;  /* (n_terms,) rec: recursion index and innovation channel; wn/qn: innovation channel;
                             qn: also its index in qn_prev via `slot2`; rc: index in rc */
    const int64_t *slot2; /* (n_terms,) qn: index in qn_prev */
    const double *a;      /* rec: phi; wn: sigma; qn: sqrt(q2); dr: omega */
    const double *b;      /* rec: sigma of the innovation */
} tins_sampler;

/* Add samples [t0, t0 + T) of replicates 0..B-1 into out (B, T, n_axes) (float64). keys (B, nb) name the
 * innovation blocks; states: rec (B, n_rec) recursions in units of their innovation sd, qn_prev (B, n_qn) the
 * previous QN normal, rc (B, n_rc) the constants; rec and qn_prev are advanced. scratch holds block * n_innov
 * values. */
void tins_sample(const tins_sampler *sp, int64_t B, int64_t t0, int64_t T, const uint64_t *keys, int64_t nb,
                 double *rec, int64_t n_rec, double *qn_prev, int64_t n_qn, const double *rc, int64_t n_rc,
                 double *out, double *scratch) {
    const int64_t C = sp->n_innov, A = sp->n_axes, bl = sp->block;
    const int64_t b0 = t0 / bl;
    for (int64_t r = 0; r < B; r++) {
        double *xr = rec + r * n_rec, *qp = qn_prev + r * n_qn;
        const double *cr = rc + r * n_rc;
        for (int64_t k = 0; k < nb; k++) {
            int64_t s = (b0 + k) * bl;
            int64_t lo = t0 > s ? t0 - s : 0, hi = t0 + T < s + bl ? t0 + T - s : bl;
            if (hi <= lo) continue;
            if (C) block_rows(keys[r * nb + k], C, lo, hi, scratch, C);
            for (int64_t t = lo; t < hi; t++) {
                const double *z = scratch + (t - lo) * C;
                double *o = out + (r * T + s + t - t0) * A;
                double step = (double)(s + t + 1);
                for (int64_t j = 0; j < sp->n_terms; j++) {
                    int64_t ax = sp->axis[j], sl = sp->slot[j];
                    double y;
                    switch (sp->kind[j]) {
                    case K_REC:
                        xr[sl] = sp->a[j] * xr[sl] + z[sl];
                        y = sp->b[j] * xr[sl];
                        break;
                    case K_WN:
                        y = sp->a[j] * z[sl];
                        break;
                    case K_QN: {
                        int64_t q = sp->slot2[j];
                        y = sp->a[j] * (z[sl] - qp[q]);
                        qp[q] = z[sl];
                        break;
                    }
                    case K_DR:
                        y = step * sp->a[j];
                        break;
                    default:
                        y = cr[sl];
                    }
                    o[ax] += y;
                }
            }
        }
    }
}
