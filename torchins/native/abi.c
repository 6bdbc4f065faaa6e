/* The constants and struct layouts of tins.h, for the loader's check (torchins.native.abi), and the id of the
 * sources a build was made from. */
#include <stddef.h>

#include "tins.h"

#ifndef TINS_SOURCE_ID
#define TINS_SOURCE_ID "" /* builds made at run time are named after their sources instead */
#endif

#define TINS_SIZE(t) (int64_t) sizeof(t)
#define TINS_AT(t, f) (int64_t) offsetof(t, f)

/* Writes the first `cap` of the values below into out (in this order, which torchins.native.abi follows) and
 * returns how many there are. */
int64_t tins_abi(int64_t *out, int64_t cap) {
    const int64_t v[] = {
        TINS_ABI_VERSION, TINS_L, TINS_MAX_ROWS,
        TINS_SIZE(tins_model), TINS_AT(tins_model, S), TINS_AT(tins_model, n), TINS_AT(tins_model, m),
        TINS_AT(tins_model, has_drift), TINS_AT(tins_model, has_cross), TINS_AT(tins_model, dt),
        TINS_AT(tins_model, g), TINS_AT(tins_model, phi), TINS_AT(tins_model, q), TINS_AT(tins_model, c),
        TINS_AT(tins_model, drift), TINS_AT(tins_model, xq), TINS_AT(tins_model, chan), TINS_AT(tins_model, white),
        TINS_AT(tins_model, hidx), TINS_AT(tins_model, hsign), TINS_AT(tins_model, rdiag),
        TINS_SIZE(tins_noise), TINS_AT(tins_noise, gyro), TINS_AT(tins_noise, accel), TINS_AT(tins_noise, gyro_row),
        TINS_AT(tins_noise, accel_row),
        TINS_SIZE(tins_sampler), TINS_AT(tins_sampler, n_axes), TINS_AT(tins_sampler, n_innov),
        TINS_AT(tins_sampler, block), TINS_AT(tins_sampler, n_rec), TINS_AT(tins_sampler, n_qn),
        TINS_AT(tins_sampler, n_dr), TINS_AT(tins_sampler, n_rc), TINS_AT(tins_sampler, depth),
        TINS_AT(tins_sampler, src), TINS_AT(tins_sampler, phi), TINS_AT(tins_sampler, sig),
        TINS_AT(tins_sampler, scale), TINS_AT(tins_sampler, keep), TINS_AT(tins_sampler, qslot),
        TINS_AT(tins_sampler, omega),
    };
    const int64_t n = (int64_t)(sizeof(v) / sizeof(v[0]));
    for (int64_t i = 0; i < n && i < cap; i++) out[i] = v[i];
    return n;
}

/* SHA-256 prefix of the sources of an install-time build (empty for a build made at run time). */
const char *tins_source_id(void) { return TINS_SOURCE_ID; }
