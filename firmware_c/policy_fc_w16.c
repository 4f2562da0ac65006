/*
 * policy_fc_w16.c - fully connected layer with int16 weights and int16 inputs: the first layer
 * of a build generated with int16 first-layer weights (POLICY_FIRST_W16, the int16 default).
 *
 *   acc[o] = bias[o] + sum_i w16[o,i] * x[i]          int32: the generator proves
 *                                                     |bias| + sum_i |w16[o,i]| * max|x_i| < 2^31
 *                                                     with the raw input domain (x = raw px / cdeg)
 *   y[o]   = clamp(z_out + mbqm(acc[o], acc[o] >= 0 ? m_pos/e_pos : m_neg/e_neg), QMIN, QMAX)
 * Rounding: policy_mbqm (policy_rescale.h, through policy_mbqm16). Layout: w16 (n_out, n_in) row-major.
 */
#include "policy_kernels.h"
#include "policy_rescale.h"

#if defined(__ARM_FEATURE_DSP) && __ARM_FEATURE_DSP && !defined(POLICY_NO_DSP)
#define POLICY_DOT_DSP 1
#include <arm_acle.h>
#include <string.h>
#else
#define POLICY_DOT_DSP 0
#endif

#if POLICY_DOT_DSP
/* Cortex-M4/M7/M33 (DSP extension): int16 pairs of w and x as words, one SMLAD per two products.
 * Every partial sum is inside the proven bound: bit-identical to the loop below. */
static int32_t policy_dot_w16(const int16_t *w, const int16_t *x, int32_t n, int32_t acc)
{
    int32_t i = 0;
    for (; i + 2 <= n; i += 2) {
        int32_t wv, xv;
        memcpy(&wv, w + i, 4);
        memcpy(&xv, x + i, 4);
        acc = __smlad(wv, xv, acc);
    }
    for (; i < n; i++) {
        acc += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc;
}
#else
/* Unrolled by 4; every partial sum is bounded by |bias| + sum_i |w_i x_i| (the proven bound). */
static int32_t policy_dot_w16(const int16_t *w, const int16_t *x, int32_t n, int32_t acc)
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
#endif /* POLICY_DOT_DSP */

/* the clamps: one SSAT on Cortex-M3 and up */
#if defined(__ARM_FEATURE_SAT) && __ARM_FEATURE_SAT
#define POLICY_W16_SAT(v, bits, lo, hi) __builtin_arm_ssat((v), (bits))
#else
#define POLICY_W16_SAT(v, bits, lo, hi) policy_clamp_i32((v), (lo), (hi))
#endif

static int32_t policy_requant_one(const policy_fc_q_params_t *p, int32_t o, int32_t acc)
{
    const int neg = acc < 0;
    return p->z_out + policy_mbqm16(acc, neg ? p->m_neg[o] : p->m_pos[o], neg ? p->e_neg[o] : p->e_pos[o]);
}

void policy_fc_w16_s8(const policy_fc_q_params_t *p, const int16_t *x, int8_t *y)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        const int32_t acc = policy_dot_w16(p->w16 + o * p->n_in, x, p->n_in, p->bias[o]);
        y[o] = (int8_t)POLICY_W16_SAT(policy_requant_one(p, o, acc), 8, -128, 127);
    }
}

void policy_fc_w16_s16(const policy_fc_q_params_t *p, const int16_t *x, int16_t *y)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        const int32_t acc = policy_dot_w16(p->w16 + o * p->n_in, x, p->n_in, p->bias[o]);
        y[o] = (int16_t)POLICY_W16_SAT(policy_requant_one(p, o, acc), 16, -32768, 32767);
    }
}

void policy_fc_acc_w16(const policy_fc_q_params_t *p, const int16_t *x, int32_t *acc)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        acc[o] = policy_dot_w16(p->w16 + o * p->n_in, x, p->n_in, p->bias[o]);
    }
}
