/*
 * policy_fc_s16.c - fully connected layer, int16 activations (symmetric, z = 0), int8 weights.
 *
 *   acc[o] = bias[o] + sum_i w[o,i] * x[i]            int32 (|acc| <= |bias| + 32768 sum|w|,
 *                                                     proven < 2^31 by the generator)
 *   y[o]   = clamp(mbqm(acc[o], acc[o] >= 0 ? m_pos/e_pos : m_neg/e_neg), -32768, 32767)
 * Rounding: policy_mbqm (policy_rescale.h). Layout as policy_fc_s8.c.
 * policy_fc_s16_s8 is the first layer of the int8 build: int16 inputs (the exactly scaled raw
 * observations), int8 outputs with zero point z_out, clamp [-128, 127].
 */
#include "policy_kernels.h"
#include "policy_rescale.h"

#if defined(__ARM_FEATURE_DSP) && __ARM_FEATURE_DSP && !defined(POLICY_NO_DSP) && !defined(POLICY_FAST_DOT)
#define POLICY_DOT_DSP 1
#include <arm_acle.h>
#include <string.h>
#else
#define POLICY_DOT_DSP 0
#endif

#if POLICY_DOT_DSP
/* Cortex-M4/M7/M33 (DSP extension): four int8 weights as one word, SXTB16 -> (w0, w2) and
 * (rotated by 8) (w1, w3); the int16 inputs as two words (x0, x1), (x2, x3), repacked to
 * (x0, x2) and (x1, x3) (PKHBT/PKHTB), two SMLAD. The same integer sum in another order, inside
 * the proven bound: bit-identical. */
static int32_t policy_dot_s16(const int8_t *w, const int16_t *x, int32_t n, int32_t acc)
{
    int32_t i = 0;
    for (; i + 4 <= n; i += 4) {
        int32_t wv;
        uint32_t x01, x23;
        memcpy(&wv, w + i, 4);
        memcpy(&x01, x + i, 4);
        memcpy(&x23, x + i + 2, 4);
        const int32_t w13 = (int32_t)(((uint32_t)wv >> 8) | ((uint32_t)wv << 24));
        const int32_t x02 = (int32_t)((x01 & 0xFFFFu) | (x23 << 16));
        const int32_t x13 = (int32_t)((x23 & 0xFFFF0000u) | (x01 >> 16));
        acc = __smlad(__sxtb16(wv), x02, acc);
        acc = __smlad(__sxtb16(w13), x13, acc);
    }
    for (; i < n; i++) {
        acc += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc;
}
#elif defined(POLICY_FAST_DOT)
/* Host builds only (make policy_bench: build/bench/policy_bench_<dtype>_fast): one plain reduction
 * with restrict, which gcc/clang turn into a widening multiply-add (pmaddwd) at -O3. The same
 * integer sum in another order:
 * every partial sum is bounded by |bias| + sum_i |w_i x_i| (the proven int32 bound), so the result
 * is identical to the reference loop below (tests/test_bench.py, make bench check it). */
static int32_t policy_dot_s16(const int8_t *restrict w, const int16_t *restrict x, int32_t n, int32_t acc)
{
    int32_t s = 0;
    for (int32_t i = 0; i < n; i++) {
        s += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc + s;
}
#else
/* Unrolled by 4; every partial sum is bounded by |bias| + sum_i |w_i x_i| (the proven bound). */
static int32_t policy_dot_s16(const int8_t *w, const int16_t *x, int32_t n, int32_t acc)
{
    int32_t i = 0;
    for (; i + 4 <= n; i += 4) {
        acc += (int32_t)w[i] * (int32_t)x[i] + (int32_t)w[i + 1] * (int32_t)x[i + 1] +
               (int32_t)w[i + 2] * (int32_t)x[i + 2] + (int32_t)w[i + 3] * (int32_t)x[i + 3];
    }
    for (; i < n; i++) {
        acc += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc;
}
#endif /* POLICY_FAST_DOT */

void policy_fc_s16(const policy_fc_q_params_t *p, const int16_t *x, int16_t *y)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        const int32_t acc = policy_dot_s16(p->w + o * p->n_in, x, p->n_in, p->bias[o]);
        const int32_t v = acc >= 0 ? policy_mbqm(acc, policy_mult(p->m_pos[o]), p->e_pos[o])
                                   : policy_mbqm(acc, policy_mult(p->m_neg[o]), p->e_neg[o]);
        y[o] = (int16_t)policy_clamp_i32(p->z_out + v, -32768, 32767);
    }
}

void policy_fc_acc_s16(const policy_fc_q_params_t *p, const int16_t *x, int32_t *acc)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        acc[o] = policy_dot_s16(p->w + o * p->n_in, x, p->n_in, p->bias[o]);
    }
}

void policy_fc_s16_s8(const policy_fc_q_params_t *p, const int16_t *x, int8_t *y)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        const int32_t acc = policy_dot_s16(p->w + o * p->n_in, x, p->n_in, p->bias[o]);
        const int32_t v = acc >= 0 ? policy_mbqm(acc, policy_mult(p->m_pos[o]), p->e_pos[o])
                                   : policy_mbqm(acc, policy_mult(p->m_neg[o]), p->e_neg[o]);
        y[o] = (int8_t)policy_clamp_i32(p->z_out + v, -128, 127);
    }
}
