/*
 * policy_fc_s8.c - fully connected layer, int8 activations, int8 per-channel weights.
 *
 *   acc[o] = bias[o] + sum_i w[o,i] * x[i]            int32 (no overflow: bound proven by the generator)
 *   y[o]   = clamp(z_out + mbqm(acc[o], acc[o] >= 0 ? m_pos[o], e_pos[o] : m_neg[o], e_neg[o]),
 *                  -128, 127)                          fused ReLU / LeakyReLU / PReLU / linear
 * Rounding: policy_mbqm (policy_rescale.h), the mode named in policy_weights.h.
 * Layout: w (n_out, n_in) row-major; x (n_in,); y (n_out,). x and y must not alias.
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
/* Cortex-M4/M7/M33 (DSP extension): two 16-bit multiply-accumulates per SMLAD. Four int8 of w
 * and of x are read as one word each (memcpy: one LDR, unaligned allowed there); SXTB16 widens
 * bytes 0, 2 and (rotated by 8) bytes 1, 3 into int16 pairs, and the pairs of w and x match:
 * acc += w0 x0 + w2 x2, then w1 x1 + w3 x3. The same integer sum in another order; every partial
 * sum is inside the proven bound (so SMLAD never overflows and the result is bit-identical). */
static int32_t policy_dot_s8(const int8_t *w, const int8_t *x, int32_t n, int32_t acc)
{
    int32_t i = 0;
    for (; i + 4 <= n; i += 4) {
        int32_t wv, xv;
        memcpy(&wv, w + i, 4);
        memcpy(&xv, x + i, 4);
        const int32_t w13 = (int32_t)(((uint32_t)wv >> 8) | ((uint32_t)wv << 24));
        const int32_t x13 = (int32_t)(((uint32_t)xv >> 8) | ((uint32_t)xv << 24));
        acc = __smlad(__sxtb16(wv), __sxtb16(xv), acc);
        acc = __smlad(__sxtb16(w13), __sxtb16(x13), acc);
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
static int32_t policy_dot_s8(const int8_t *restrict w, const int8_t *restrict x, int32_t n, int32_t acc)
{
    int32_t s = 0;
    for (int32_t i = 0; i < n; i++) {
        s += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc + s;
}
#else
/* Unrolled by 4; every partial sum is bounded by |bias| + sum_i |w_i x_i| (the proven bound). */
static int32_t policy_dot_s8(const int8_t *w, const int8_t *x, int32_t n, int32_t acc)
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

void policy_fc_s8(const policy_fc_q_params_t *p, const int8_t *x, int8_t *y)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        const int32_t acc = policy_dot_s8(p->w + o * p->n_in, x, p->n_in, p->bias[o]);
        const int32_t v = acc >= 0 ? policy_mbqm(acc, policy_mult(p->m_pos[o]), p->e_pos[o])
                                   : policy_mbqm(acc, policy_mult(p->m_neg[o]), p->e_neg[o]);
        y[o] = (int8_t)policy_clamp_i32(p->z_out + v, -128, 127);
    }
}

void policy_fc_acc_s8(const policy_fc_q_params_t *p, const int8_t *x, int32_t *acc)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        acc[o] = policy_dot_s8(p->w + o * p->n_in, x, p->n_in, p->bias[o]);
    }
}
