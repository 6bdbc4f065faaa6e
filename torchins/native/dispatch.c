/* The exported kernels of an install-time build: each forwards to the variant of ekf.c and sampler.c built for
 * the best instruction-set level this CPU supports (x86-64-v4: AVX-512, v3: AVX2 and FMA, else the baseline),
 * chosen once when the library is loaded. A build made at run time (-march=native) compiles the kernels under
 * their own names and leaves this file empty (TINS_DISPATCH undefined). */
#ifdef TINS_DISPATCH
#include <stdlib.h>
#include <string.h>

#include "tins.h"

typedef int ekf_run_fn(const tins_model *, double *, int64_t, int64_t, const tins_noise *, const double *, int64_t,
                       const int64_t *, const double *, const double *, int64_t, const int64_t *, int64_t, int64_t,
                       double *, double *, double *, double *, double *, double *);
typedef int shared_run_fn(const tins_model *, double *, double *, int64_t, int64_t, const tins_noise *,
                          const double *, int64_t, const int64_t *, const double *, const double *, int64_t,
                          const int64_t *, int64_t, int64_t, double *, double *, double *, double *, double *,
                          double *);
typedef int64_t stride_fn(int64_t);
typedef int64_t lanes_fn(void);
typedef int normals_fn(int64_t, int64_t, int64_t, int64_t, int64_t, const uint64_t *, int64_t, int64_t, double *,
                       int64_t);
typedef void counter_fn(uint64_t, int64_t, int64_t, double *);
typedef int sample_fn(const tins_sampler *, int64_t, int64_t, int64_t, const uint64_t *, int64_t, double *, double *,
                      const double *, double *);
typedef int drawn_fn(const tins_sampler *, int64_t, int64_t, const double *, double *, double *, const double *,
                     double *);

typedef struct {
    ekf_run_fn *ekf_run;
    shared_run_fn *shared_run;
    stride_fn *stride;
    lanes_fn *lanes;
    normals_fn *normals;
    counter_fn *counter;
    sample_fn *sample;
    drawn_fn *drawn;
    const char *name;
} tins_kernels;

#define TINS_DECLARE(v)                                                                                            \
    extern ekf_run_fn tins_ekf_run_##v;                                                                            \
    extern shared_run_fn tins_ekf_shared_run_##v;                                                                  \
    extern stride_fn tins_ekf_stride_##v;                                                                          \
    extern lanes_fn tins_lanes_##v;                                                                                \
    extern normals_fn tins_normals_##v;                                                                            \
    extern counter_fn tins_counter_normals_##v;                                                                    \
    extern sample_fn tins_sample_##v;                                                                              \
    extern drawn_fn tins_sample_drawn_##v;
#define TINS_TABLE(v, label)                                                                                       \
    {tins_ekf_run_##v, tins_ekf_shared_run_##v, tins_ekf_stride_##v, tins_lanes_##v, tins_normals_##v,             \
     tins_counter_normals_##v, tins_sample_##v, tins_sample_drawn_##v, label}

TINS_DECLARE(base)
static const tins_kernels k_base = TINS_TABLE(base, "baseline");
#ifdef TINS_HAVE_V3
TINS_DECLARE(v3)
static const tins_kernels k_v3 = TINS_TABLE(v3, "x86-64-v3 (AVX2, FMA)");
#endif
#ifdef TINS_HAVE_V4
TINS_DECLARE(v4)
static const tins_kernels k_v4 = TINS_TABLE(v4, "x86-64-v4 (AVX-512)");
#endif

static const tins_kernels *k = &k_base;

#if defined(__x86_64__) && (defined(TINS_HAVE_V3) || defined(TINS_HAVE_V4))
/* the levels' features as GCC and Clang define them (-march=x86-64-v3 / -v4), OS support of the wide
 * registers included */
static int has_v3(void) {
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && __builtin_cpu_supports("bmi") &&
           __builtin_cpu_supports("bmi2") && __builtin_cpu_supports("avx") && __builtin_cpu_supports("sse4.2") &&
           __builtin_cpu_supports("popcnt");
}

static int has_v4(void) {
    return has_v3() && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
           __builtin_cpu_supports("avx512cd") && __builtin_cpu_supports("avx512dq") &&
           __builtin_cpu_supports("avx512vl");
}

/* TORCHINS_KERNEL_LEVEL=baseline keeps the baseline, so that its results can be compared on any machine */
__attribute__((constructor)) static void choose(void) {
    const char *want = getenv("TORCHINS_KERNEL_LEVEL");
    if (want && strcmp(want, "baseline") == 0) return;
    __builtin_cpu_init();
#ifdef TINS_HAVE_V4
    if (has_v4()) {
        k = &k_v4;
        return;
    }
#endif
#ifdef TINS_HAVE_V3
    if (has_v3()) k = &k_v3;
#endif
}
#endif

/* Name of the variant in use. */
const char *tins_variant(void) { return k->name; }

int tins_ekf_run(const tins_model *md, double *state, int64_t B, int64_t T, const tins_noise *noise, const double *imu,
                 int64_t nfix, const int64_t *fix_step, const double *ytrue, const double *ynoise, int64_t nout,
                 const int64_t *out_step, int64_t E, int64_t e0, double *op, double *ov, double *oR, double *ox,
                 double *ocov, double *ovar) {
    return k->ekf_run(md, state, B, T, noise, imu, nfix, fix_step, ytrue, ynoise, nout, out_step, E, e0, op, ov, oR,
                      ox, ocov, ovar);
}

int tins_ekf_shared_run(const tins_model *md, double *ref, double *state, int64_t B, int64_t T, const tins_noise *noise,
                        const double *imu, int64_t nfix, const int64_t *fix_step, const double *ytrue,
                        const double *ynoise, int64_t nout, const int64_t *out_step, int64_t E, int64_t e0,
                        double *op, double *ov, double *oR, double *ox, double *ocov, double *ovar) {
    return k->shared_run(md, ref, state, B, T, noise, imu, nfix, fix_step, ytrue, ynoise, nout, out_step, E, e0, op,
                         ov, oR, ox, ocov, ovar);
}

int64_t tins_ekf_stride(int64_t S) { return k->stride(S); }

int64_t tins_lanes(void) { return k->lanes(); }

int tins_normals(int64_t B, int64_t ch, int64_t block, int64_t t0, int64_t T, const uint64_t *keys, int64_t nb,
                 int64_t kstride, double *out, int64_t ostride) {
    return k->normals(B, ch, block, t0, T, keys, nb, kstride, out, ostride);
}

void tins_counter_normals(uint64_t key, int64_t j0, int64_t n, double *out) { k->counter(key, j0, n, out); }

int tins_sample(const tins_sampler *sp, int64_t B, int64_t t0, int64_t T, const uint64_t *keys, int64_t nb,
                double *rec, double *qn_prev, const double *rc, double *out) {
    return k->sample(sp, B, t0, T, keys, nb, rec, qn_prev, rc, out);
}

int tins_sample_drawn(const tins_sampler *sp, int64_t t0, int64_t T, const double *z, double *rec, double *qn_prev,
                      const double *rc, double *out) {
    return k->drawn(sp, t0, T, z, rec, qn_prev, rc, out);
}
#else
typedef int tins_dispatch_unused; /* (an empty file is not valid C) */
#endif
