/*
 * rescale_shim.c - exposes the static inline rescale primitives of policy_rescale.h as plain
 * functions, for tests/test_rounding_props.py (ctypes). No generated header needed: the rounding
 * mode only selects policy_mbqm, and both variants are exported by name.
 *
 *   cc -std=c99 -O2 -fPIC -shared -I firmware_c -o librescale_shim.so firmware_c/fuzz/rescale_shim.c
 * Batch forms (_n) take n elements from each array: a (n,), b (n,) -> out (n,).
 */
#include <stddef.h>
#include <stdint.h>

#define POLICY_ROUNDING_SINGLE 0
#include "policy_rescale.h"

int32_t shim_srdhm(int32_t a, int32_t b);
int32_t shim_rdbpot(int32_t x, int32_t e);
int32_t shim_mbqm_double(int32_t x, int32_t m, int32_t e);
int32_t shim_mbqm_single(int32_t x, int32_t m, int32_t e);
int32_t shim_clamp_i32(int32_t v, int32_t lo, int32_t hi);
void shim_srdhm_n(const int32_t *a, const int32_t *b, int32_t *out, size_t n);
void shim_rdbpot_n(const int32_t *x, const int32_t *e, int32_t *out, size_t n);
void shim_mbqm_double_n(const int32_t *x, const int32_t *m, const int32_t *e, int32_t *out, size_t n);
void shim_mbqm_single_n(const int32_t *x, const int32_t *m, const int32_t *e, int32_t *out, size_t n);

int32_t shim_srdhm(int32_t a, int32_t b) { return policy_srdhm(a, b); }
int32_t shim_rdbpot(int32_t x, int32_t e) { return policy_rdbpot(x, e); }
int32_t shim_mbqm_double(int32_t x, int32_t m, int32_t e) { return policy_mbqm_double(x, m, e); }
int32_t shim_mbqm_single(int32_t x, int32_t m, int32_t e) { return policy_mbqm_single(x, m, e); }
int32_t shim_clamp_i32(int32_t v, int32_t lo, int32_t hi) { return policy_clamp_i32(v, lo, hi); }

void shim_srdhm_n(const int32_t *a, const int32_t *b, int32_t *out, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        out[i] = policy_srdhm(a[i], b[i]);
    }
}

void shim_rdbpot_n(const int32_t *x, const int32_t *e, int32_t *out, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        out[i] = policy_rdbpot(x[i], e[i]);
    }
}

void shim_mbqm_double_n(const int32_t *x, const int32_t *m, const int32_t *e, int32_t *out, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        out[i] = policy_mbqm_double(x[i], m[i], e[i]);
    }
}

void shim_mbqm_single_n(const int32_t *x, const int32_t *m, const int32_t *e, int32_t *out, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        out[i] = policy_mbqm_single(x[i], m[i], e[i]);
    }
}
