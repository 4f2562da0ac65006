/*
 * policy_rescale.h - the integer rescale primitives (hand-written; mirrored name for name by
 * export/emulator.py: srdhm, rdbpot, mbqm_double, mbqm_single, mbqm).
 *
 * The rounding mode is a compile-time choice made by the generated header:
 *   POLICY_ROUNDING_SINGLE 0  double rounding (TFLite Micro / CMSIS-NN default)
 *   POLICY_ROUNDING_SINGLE 1  single rounding (TFLite's newer default)
 * Assumes two's complement int32/int64 and arithmetic right shift of negative values
 * (true for gcc and clang on every target we build; checked below where the preprocessor can).
 */
#ifndef POLICY_RESCALE_H
#define POLICY_RESCALE_H

#include <stdint.h>

#ifndef POLICY_ROUNDING_SINGLE
#error "POLICY_ROUNDING_SINGLE is not defined: include policy_weights.h (make export) first"
#endif
#if (-1 >> 1) != -1
#error "policy_rescale.h needs arithmetic right shifts of negative values"
#endif

/* Saturating rounding doubling high multiply: round(a * b / 2^31), ties up (toward +inf);
 * a == b == INT32_MIN (the only overflow) -> INT32_MAX. */
static inline int32_t policy_srdhm(int32_t a, int32_t b)
{
    if (a == INT32_MIN && b == INT32_MIN) {
        return INT32_MAX;
    }
    return (int32_t)(((int64_t)a * b + ((int64_t)1 << 30)) >> 31);
}

/* Rounding divide by 2^e, 0 <= e <= 31, ties away from zero. */
static inline int32_t policy_rdbpot(int32_t x, int32_t e)
{
    const int32_t mask = (int32_t)((1u << e) - 1u);
    const int32_t rem = x & mask;
    const int32_t thr = (mask >> 1) + (x < 0);
    return (x >> e) + (rem > thr);
}

/* x * m * 2^(e - 31), double rounding. The generator proves |x| * 2^max(e,0) < 2^31. */
static inline int32_t policy_mbqm_double(int32_t x, int32_t m, int32_t e)
{
    const int32_t left = e > 0 ? e : 0;
    const int32_t right = e > 0 ? 0 : -e;
    return policy_rdbpot(policy_srdhm(x * (int32_t)(1 << left), m), right);
}

/* x * m * 2^(e - 31), single rounding (ties toward +inf). The generator proves e <= 30 and
 * that the result fits int32. */
static inline int32_t policy_mbqm_single(int32_t x, int32_t m, int32_t e)
{
    return (int32_t)(((int64_t)x * m + ((int64_t)1 << (30 - e))) >> (31 - e));
}

/* The one rescale used everywhere (input quantization, requantization, softmax). */
static inline int32_t policy_mbqm(int32_t x, int32_t m, int32_t e)
{
#if POLICY_ROUNDING_SINGLE
    return policy_mbqm_single(x, m, e);
#else
    return policy_mbqm_double(x, m, e);
#endif
}

/* The stored layer multiplier m16 -> M = m16 * 2^16 (contract v2). */
static inline int32_t policy_mult(int16_t m16)
{
    return (int32_t)m16 * 65536;
}

static inline int32_t policy_clamp_i32(int32_t v, int32_t lo, int32_t hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

#endif /* POLICY_RESCALE_H */
