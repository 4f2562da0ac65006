/*
 * policy.h - public C API of the navpolicy firmware (hand-written; stable).
 *
 * One decision: 18 observations (d1..d17 ranges, phi the goal bearing) in,
 * one action out (0 ahead, 1 left, 2 right; argmax of the model's outputs,
 * ties -> lowest index). The network itself lives in the generated header
 * policy_weights.h (make export), which this header includes for the shape,
 * dtype and contract-version constants.
 *
 * Raw (integer) units, used by the *_raw entries:
 *   obs[0..16]  ranges d1..d17 in px (1 px = 1 cm), valid [0, POLICY_D_MAX_PX]
 *   obs[17]     phi in centidegrees (1/100 deg), valid (-18000, 18000]
 * Float units, used by the *_f32 entries: ranges in px, phi in degrees.
 *
 * Bad input has a defined result and never causes UB (README "Bad input"):
 *   range < 0 or -inf -> 0;  range > d_max or +inf -> d_max;  range NaN -> 0
 *   phi outside (-180, 180] deg -> wrapped into it;  phi NaN or +-inf -> 0
 * and the call returns POLICY_OK_SANITIZED instead of POLICY_OK (the action
 * is still written: a decision is always made).
 *
 * Builds: the generated header selects one dtype (POLICY_DTYPE_INT8,
 * POLICY_DTYPE_INT16 or POLICY_DTYPE_FLOAT32). The integer builds contain no
 * floating point in policy.c and the kernels; the float entries live in
 * policy_f32.c, which integer-only firmware may leave out of the link.
 *
 * All functions are reentrant: no heap, no global mutable state, scratch on
 * the stack (POLICY_SCRATCH_BYTES, stated in policy_weights.h).
 */
#ifndef POLICY_H
#define POLICY_H

#include <stddef.h>
#include <stdint.h>

#include "policy_weights.h" /* generated: shapes, dtype, rounding, contract version, weights */

/* The arithmetic contract this API and its kernels implement. */
#define POLICY_API_CONTRACT_VERSION 2

#if !defined(POLICY_CONTRACT_VERSION)
#error "policy_weights.h defines no POLICY_CONTRACT_VERSION: regenerate it with `make export`"
#elif POLICY_CONTRACT_VERSION != POLICY_API_CONTRACT_VERSION
#error "policy_weights.h was generated for another contract version than policy.h: run `make export`"
#endif

/* Raw-unit constants. */
#define POLICY_PHI_RAW_PER_DEG 100   /* phi raw unit: centidegrees */
#define POLICY_PHI_RAW_MAX 18000     /* phi raw domain: (-18000, 18000] */
#define POLICY_N_RANGES (POLICY_N_INPUTS - 1)

/* Status of every call. Negative-free; POLICY_OK is 0. */
typedef enum policy_status {
    POLICY_OK = 0,            /* decision made; every input was inside its domain */
    POLICY_OK_SANITIZED = 1,  /* decision made after clamping/wrapping out-of-domain input */
    POLICY_ERR_NULL = 2,      /* a required pointer argument was NULL; nothing written */
    POLICY_ERR_RNG_STATE = 3, /* *rng_state was 0 (a fixed point of xorshift32); nothing written */
    POLICY_STATUS_COUNT       /* number of statuses (not a status) */
} policy_status_t;

/* The last layer's raw outputs: int32 accumulators in the integer builds
 * (real logit = out * POLICY_OUT_SCALE, one scale for all outputs, so the
 * argmax over them is the decision), float logits in the float32 build. */
#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
typedef float policy_out_t;
#else
typedef int32_t policy_out_t;
#endif

#ifdef __cplusplus
extern "C" {
#endif

/* A static string naming the status ("POLICY_OK", ...); "POLICY_STATUS_UNKNOWN" for others. */
const char *policy_status_str(policy_status_t status);

/* --- integer entries (raw units; see above) ------------------------------------- */

/* obs (POLICY_N_INPUTS,) raw units -> *action in [0, POLICY_N_OUTPUTS). */
policy_status_t policy_decide_raw(const int16_t obs[POLICY_N_INPUTS], uint8_t *action);

/* As policy_decide_raw, and out (POLICY_N_OUTPUTS,) receives the last layer's raw outputs.
 * action or out may be NULL (not both). */
policy_status_t policy_forward_raw(const int16_t obs[POLICY_N_INPUTS], uint8_t *action,
                                   policy_out_t out[POLICY_N_OUTPUTS]);

/* Batch: obs (n, POLICY_N_INPUTS) row-major -> actions (n,), out (n, POLICY_N_OUTPUTS) or NULL.
 * Returns POLICY_OK_SANITIZED if any row was sanitized. n == 0 is a no-op returning POLICY_OK. */
policy_status_t policy_forward_raw_batch(const int16_t *obs, size_t n, uint8_t *actions,
                                         policy_out_t *out);
policy_status_t policy_decide_raw_batch(const int16_t *obs, size_t n, uint8_t *actions);

/* Stochastic decision: samples the action from the model's softmax.
 * rng_state: caller-held xorshift32 state (nonzero; advanced by exactly one step per call).
 * Integer builds use the integer softmax of the README (exp tables, Q16 weights;
 * |p - softmax(logits)| <= 2e-4 per action); the emulator mirrors it bit for bit.
 * probs_q16 (POLICY_N_OUTPUTS,) may be NULL; else receives the sampling probabilities
 * in units of 2^-16 (they sum to 65536 +- POLICY_N_OUTPUTS). */
policy_status_t policy_sample_raw(const int16_t obs[POLICY_N_INPUTS], uint32_t *rng_state,
                                  uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS]);

/* --- float entries (policy_f32.c; px and degrees) ---------------------------------
 * Integer-only firmware may define POLICY_NO_FLOAT_API and leave policy_f32.c out: then no
 * float type appears anywhere in the build. */
#if !defined(POLICY_NO_FLOAT_API)

/* Safe conversion float obs -> raw units (the bad-input rules above, then round half
 * away from zero to px / centidegrees). Integer builds decide on exactly this raw vector. */
policy_status_t policy_raw_from_f32(const float obs[POLICY_N_INPUTS], int16_t raw[POLICY_N_INPUTS]);

policy_status_t policy_decide_f32(const float obs[POLICY_N_INPUTS], uint8_t *action);
policy_status_t policy_forward_f32(const float obs[POLICY_N_INPUTS], uint8_t *action,
                                   policy_out_t out[POLICY_N_OUTPUTS]);
policy_status_t policy_forward_f32_batch(const float *obs, size_t n, uint8_t *actions,
                                         policy_out_t *out);
policy_status_t policy_decide_f32_batch(const float *obs, size_t n, uint8_t *actions);
policy_status_t policy_sample_f32(const float obs[POLICY_N_INPUTS], uint32_t *rng_state,
                                  uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS]);
#endif /* POLICY_NO_FLOAT_API */

#ifdef __cplusplus
}
#endif

#endif /* POLICY_H */
