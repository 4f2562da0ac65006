/*
 * policy_fc_s16.c - fully connected layer, int16 activations (symmetric, z = 0), int8 weights.
 *
 *   acc[o] = bias[o] + sum_i w[o,i] * x[i]            int32 (|acc| <= |bias| + 32768 sum|w|,
 *                                                     proven < 2^31 by the generator)
 *   y[o]   = clamp(mbqm(acc[o], acc[o] >= 0 ? m_pos/e_pos : m_neg/e_neg), -32768, 32767)
 * Rounding: policy_mbqm (policy_rescale.h, through policy_mbqm16). Layout as policy_fc_s8.c.
 * policy_fc_s16_s8 is the first layer of the int8 build: int16 inputs (the exactly scaled raw
 * observations), int8 outputs with zero point z_out, clamp [-128, 127].
 *
 * The layer loop and the dot products (per core) are policy_fc_q_rows_* in policy_fc_s8.c, shared
 * with the int8-activation kernels.
 */
#include "policy_kernels.h"

void policy_fc_s16(const policy_fc_q_params_t *p, const int16_t *x, int16_t *y)
{
    policy_fc_q_rows_s16(p, x, y);
}

void policy_fc_acc_s16(const policy_fc_q_params_t *p, const int16_t *x, int32_t *acc)
{
    policy_fc_q_rows_acc(p, x, acc, 1);
}

void policy_fc_s16_s8(const policy_fc_q_params_t *p, const int16_t *x, int8_t *y)
{
    policy_fc_q_rows_s8(p, x, y, 1);
}
