/* What the C kernels and their Python callers (torchins.native) share: the lane count, the measurement-row
 * limit and the argument structs. `tins_abi` (abi.c) reports each of them, and the loader compares them with
 * the Python side before the first call, so a change here without the matching change there is refused by
 * name instead of read as garbage.
 *
 * The install-time build compiles ekf.c and sampler.c once per instruction-set level with TINS_VARIANT set
 * (base, v3, v4); the names below then carry that suffix and dispatch.c exports the plain names, forwarding
 * to the best variant this CPU runs. */
#ifndef TINS_H
#define TINS_H
#include <stdint.h>

#define TINS_ABI_VERSION 1
#define TINS_L 8        /* replicates per SIMD group of the filter */
#define TINS_MAX_ROWS 8 /* measurement rows per fix */

typedef struct {
    int64_t S, n, m, has_drift, has_cross;
    double dt, g;
    const double *phi, *q, *c, *drift, *xq; /* (S,): transition, innovation variance, coefficient, drift,
                                                Cov(eta_j, w of its channel) */
    const int64_t *chan;                      /* (S,) channel 0..5 of each state */
    const double *white;                      /* (6,) white-noise variance per channel */
    const int64_t *hidx;                      /* (m,) measured error-state row (< 6) */
    const double *hsign, *rdiag;              /* (m,) sign of h and measurement noise variance */
} tins_model;

typedef struct { /* IMU noise: sample t of replicate b, axis a at gyro[b * gyro_row + 3 t + a] (accel alike) */
    const double *gyro, *accel;
    int64_t gyro_row, accel_row;
} tins_noise;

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

#ifdef TINS_VARIANT
#define TINS_CAT2(a, b) a##_##b
#define TINS_CAT(a, b) TINS_CAT2(a, b)
#define tins_ekf_run TINS_CAT(tins_ekf_run, TINS_VARIANT)
#define tins_ekf_shared_run TINS_CAT(tins_ekf_shared_run, TINS_VARIANT)
#define tins_ekf_stride TINS_CAT(tins_ekf_stride, TINS_VARIANT)
#define tins_lanes TINS_CAT(tins_lanes, TINS_VARIANT)
#define tins_normals TINS_CAT(tins_normals, TINS_VARIANT)
#define tins_counter_normals TINS_CAT(tins_counter_normals, TINS_VARIANT)
#define tins_sample TINS_CAT(tins_sample, TINS_VARIANT)
#define tins_sample_drawn TINS_CAT(tins_sample_drawn, TINS_VARIANT)
#endif

#endif
