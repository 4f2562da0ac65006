/*
 * policy_fc_f32.c - fully connected layer, float32 (the float32 build only).
 *
 *   y[o] = bias[o] + sum_i w[o,i] * x[i]  (float32, summed in index order);  y[o] < 0 -> alpha[o] * y[o]
 * Layout: w (n_out, n_in) row-major; x (n_in,); y (n_out,). x and y must not alias.
 */
#include "policy_kernels.h"

#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
void policy_fc_f32(const policy_fc_f32_params_t *p, const float *x, float *y)
{
    for (int32_t o = 0; o < p->n_out; o++) {
        const float *w = p->w + o * p->n_in;
        float acc = p->bias[o];
        for (int32_t i = 0; i < p->n_in; i++) {
            acc += w[i] * x[i];
        }
        y[o] = acc < 0.0f ? p->alpha[o] * acc : acc;
    }
}
#else
typedef int policy_fc_f32_unused_t; /* ISO C forbids an empty translation unit */
#endif
