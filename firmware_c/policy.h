/*
 * policy.h - public C API of the navpolicy firmware (hand-written; stable).
 *
 * One decision: POLICY_N_INPUTS observations in (nav contract: the POLICY_N_SENSORS
 * sensors of the header's layout, POLICY_N_BEAMS ranges d1..dN, then phi the goal
 * bearing (POLICY_HAS_PHI) and the goal distance (POLICY_HAS_GOAL_DIST), then for a
 * short-memory model POLICY_N_PREV one-hot blocks of the previous actions; generic
 * contract, POLICY_KIND_GENERIC: a plain input vector, README "Generic contract"),
 * one action out (nav: 0 ahead, 1 left, 2 right; argmax of the model's outputs,
 * ties -> lowest index). The network itself
 * lives in the generated header policy_weights.h (make export), which this
 * header includes for the shape, dtype and contract-version constants.
 *
 * Raw (integer) units, used by the *_raw entries:
 *   obs[0..N_BEAMS-1]  ranges in px (1 px = 1 cm), valid [0, POLICY_D_MAX_PX] (paper: obs[0..16])
 *   obs[POLICY_PHI_INDEX]   phi in centidegrees (1/100 deg), valid (-18000, 18000] (paper: obs[17])
 *   obs[POLICY_GOAL_INDEX]  goal distance in px, valid [0, POLICY_GOAL_DIST_MAX_PX] (if the layout has it)
 *   obs[N_SENSORS + 3j + a]  (memory models, j < POLICY_N_PREV) 1 if a_{t-1-j} == a, else 0;
 *               an all-zero block = no previous action (the first decisions of an episode)
 * Float units, used by the *_f32 entries: ranges in px, phi in degrees, one-hots 0/1.
 * The step entries (policy_step_*) take the 18 sensors only and build the one-hot
 * blocks from a caller-held policy_memory_t: the same firmware loop serves both kinds.
 *
 * Bad input has a defined result and never causes UB (README "Bad input"):
 *   range < 0 or -inf -> 0;  range > d_max or +inf -> d_max;  range NaN -> 0
 *   phi outside (-180, 180] deg -> wrapped into it;  phi NaN or +-inf -> 0
 *   one-hot entry < 0 or NaN -> 0, > 1 -> 1 (a range with d_max 1; float: then rounded to 0/1)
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

/* Contract and input layout: the generated header defines them (a header without one of them gets
 * the paper default: a navigation policy, 17 beams, phi, no goal distance, memoryless). */
#ifndef POLICY_KIND_GENERIC
#define POLICY_KIND_GENERIC 0        /* 1: the generic contract (a plain input vector; README "Generic contract") */
#endif
#ifndef POLICY_N_PREV
#define POLICY_N_PREV 0              /* previous actions among the inputs (0: memoryless model) */
#endif
#if POLICY_KIND_GENERIC
#if POLICY_N_PREV != 0 || POLICY_N_SENSORS != POLICY_N_INPUTS
#error "a generic header has no memory inputs: POLICY_N_PREV 0 and POLICY_N_SENSORS == POLICY_N_INPUTS"
#endif
#else
#ifndef POLICY_HAS_PHI
#define POLICY_HAS_PHI 1             /* the goal bearing phi is an input (after the beams) */
#endif
#ifndef POLICY_HAS_GOAL_DIST
#define POLICY_HAS_GOAL_DIST 0       /* the goal distance (px) is an input (after phi) */
#endif
#ifndef POLICY_GOAL_DIST_MAX_PX
#define POLICY_GOAL_DIST_MAX_PX 2000 /* goal distance domain [0, POLICY_GOAL_DIST_MAX_PX] px */
#endif
#ifndef POLICY_N_SENSORS
#define POLICY_N_SENSORS 18          /* d1..d17, phi */
#endif
#ifndef POLICY_N_BEAMS
#define POLICY_N_BEAMS (POLICY_N_SENSORS - POLICY_HAS_PHI - POLICY_HAS_GOAL_DIST)
#endif
#if POLICY_N_BEAMS < 1 || POLICY_N_SENSORS != POLICY_N_BEAMS + POLICY_HAS_PHI + POLICY_HAS_GOAL_DIST
#error "the sensor inputs are the beams, phi (POLICY_HAS_PHI) and the goal distance (POLICY_HAS_GOAL_DIST)"
#endif
#if POLICY_N_PREV < 0 || POLICY_N_PREV > 4
#error "POLICY_N_PREV must be 0..4"
#endif
#if POLICY_N_PREV > 0 && POLICY_N_OUTPUTS != 3
#error "a short-memory model remembers its 3 actions: POLICY_N_OUTPUTS must be 3"
#endif
#if POLICY_N_INPUTS != POLICY_N_SENSORS + 3 * POLICY_N_PREV
#error "the nav contract has POLICY_N_SENSORS sensor inputs + 3 one-hot inputs per previous action"
#endif
#define POLICY_N_RANGES POLICY_N_BEAMS                     /* obs[0 .. N_BEAMS-1]: the ranges */
#define POLICY_PHI_INDEX POLICY_N_BEAMS                    /* obs index of phi (when POLICY_HAS_PHI) */
#define POLICY_GOAL_INDEX (POLICY_N_BEAMS + POLICY_HAS_PHI) /* obs index of goal_dist (when POLICY_HAS_GOAL_DIST) */
#endif

/* Raw-unit constants. */
#define POLICY_PHI_RAW_PER_DEG 100   /* phi raw unit: centidegrees */
#define POLICY_PHI_RAW_MAX 18000     /* phi raw domain: (-18000, 18000] */
#define POLICY_MEM_NONE 0xFF         /* policy_memory_t entry: no previous action */

#if !POLICY_KIND_GENERIC
#include "policy_shield.h"  /* the ahead shield (header-only, integer) of policy_step_shielded_* / _sample_* */
#include "policy_escape.h"  /* the stall escape (header-only, integer) of policy_step_escape_* */

/* Caller-held memory of the step API: prev[j] = a_{t-1-j} (0..2) or POLICY_MEM_NONE.
 * One per robot / episode; no global state (reentrant). Memoryless builds keep one byte (the
 * last action, not an input) so the same code compiles for both. Any other entry value counts as "none" and makes
 * the step return POLICY_OK_SANITIZED. */
typedef struct policy_memory {
    uint8_t prev[POLICY_N_PREV > 0 ? POLICY_N_PREV : 1];
} policy_memory_t;
#endif /* !POLICY_KIND_GENERIC */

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

/* --- step entries: the sensors + caller-held memory (memory models and memoryless alike; nav
 * contract only: a generic build (POLICY_KIND_GENERIC) has no memory, step, shield or scan API) -- */
#if !POLICY_KIND_GENERIC
/*
 * policy_step_*: builds obs = sensors (18) + the one-hot blocks of mem (POLICY_N_PREV x 3),
 * decides as policy_decide_* on it (argmax), then shifts the action into mem
 * (prev[j] <- prev[j-1], prev[0] <- action). Memoryless builds (POLICY_N_PREV 0): decides on the
 * sensors and records the action in prev[0] (not an input). NULL mem / sensors / action ->
 * POLICY_ERR_NULL, nothing written.
 * Extra stack: the obs vector (2 * POLICY_N_INPUTS bytes raw, 4 * POLICY_N_INPUTS float). */

/* Start of an episode: every entry POLICY_MEM_NONE (NULL: no-op). */
void policy_memory_reset(policy_memory_t *mem);
policy_status_t policy_step_raw(policy_memory_t *mem, const int16_t sensors[POLICY_N_SENSORS], uint8_t *action);
/* n independent robots: mem (n,), sensors (n, POLICY_N_SENSORS) row-major, actions (n,).
 * POLICY_OK_SANITIZED if any row was. n == 0 is a no-op returning POLICY_OK. */
policy_status_t policy_step_raw_batch(policy_memory_t *mem, const int16_t *sensors, size_t n, uint8_t *actions);

#if POLICY_N_OUTPUTS == 3
/* As policy_step_raw, with the ahead shield (policy_shield.h) between the network and the memory:
 * the network's action, except an "ahead" the shield finds not clear, which becomes the rotation
 * the network prefers (left if out[1] >= out[2], else right); that executed action is what mem
 * records. The ranges it checks are sensors[0..16] as given (clamped to [0, 4096] by the shield).
 * NULL shield -> POLICY_ERR_NULL. */
policy_status_t policy_step_shielded_raw(policy_memory_t *mem, const policy_shield_t *shield,
                                         const int16_t sensors[POLICY_N_SENSORS], uint8_t *action);

/* Stochastic step (3-output builds, as the shielded step): as policy_step_raw / _shielded_raw, but
 * the network's action is drawn from its softmax exactly as policy_sample_raw draws it on the full
 * vector (sensors + the one-hots of mem): one xorshift32 step of *rng_state (caller-held, nonzero;
 * one state per robot), the same integer softmax (float32 build: expf); probs_q16 (may be NULL)
 * receives its sampling probabilities. Then, with a shield (NULL = none), a drawn "ahead" the
 * shield finds not clear becomes the rotation the network prefers (left if out[1] >= out[2], else
 * right), as in the argmax step; that executed action is what *action receives and mem records.
 * Memoryless builds: the draw is on the sensors, mem only records the action. NULL mem / sensors /
 * rng_state / action -> POLICY_ERR_NULL, *rng_state == 0 -> POLICY_ERR_RNG_STATE; nothing written
 * in either case. Integer builds: integer arithmetic only on this path (as policy_sample_raw). */
policy_status_t policy_step_sample_raw(policy_memory_t *mem, const policy_shield_t *shield,
                                       const int16_t sensors[POLICY_N_SENSORS], uint32_t *rng_state,
                                       uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS]);

/* Escape step (3-output builds): the argmax step (policy_step_shielded_raw with a shield,
 * policy_step_raw with NULL), except inside a window of the stall escape (policy_escape.h:
 * `escape->span` decisions drawn as policy_step_sample_raw draws them, with state->rng, once
 * `escape->after` executed actions in a row were not "ahead"); then state advances
 * (policy_escape_next). One state per robot, reset with policy_escape_reset at the start of an
 * episode. NULL mem / escape / state / sensors / action -> POLICY_ERR_NULL, state->rng == 0 ->
 * POLICY_ERR_RNG_STATE; nothing written in either case. Integer arithmetic only on this path. */
policy_status_t policy_step_escape_raw(policy_memory_t *mem, const policy_shield_t *shield,
                                       const policy_escape_t *escape, policy_escape_state_t *state,
                                       const int16_t sensors[POLICY_N_SENSORS], uint8_t *action);
#endif
#endif /* !POLICY_KIND_GENERIC */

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
#if !POLICY_KIND_GENERIC
/* The step entries of the float units (as policy_step_raw; decides as policy_decide_f32). */
policy_status_t policy_step_f32(policy_memory_t *mem, const float sensors[POLICY_N_SENSORS], uint8_t *action);
policy_status_t policy_step_f32_batch(policy_memory_t *mem, const float *sensors, size_t n, uint8_t *actions);
#if POLICY_N_OUTPUTS == 3
/* As policy_step_f32 with the ahead shield (see policy_step_shielded_raw); the shield checks the
 * ranges as the float entry rounds them: NaN / < 0 -> 0, > d_max -> d_max, then (int)(x + 0.5f). */
policy_status_t policy_step_shielded_f32(policy_memory_t *mem, const policy_shield_t *shield,
                                         const float sensors[POLICY_N_SENSORS], uint8_t *action);
policy_status_t policy_step_shielded_f32_batch(policy_memory_t *mem, const policy_shield_t *shield,
                                               const float *sensors, size_t n, uint8_t *actions);
/* The stochastic step of the float units (as policy_step_sample_raw; the draw is policy_sample_f32's,
 * the shield's ranges those of policy_step_shielded_f32). */
policy_status_t policy_step_sample_f32(policy_memory_t *mem, const policy_shield_t *shield,
                                       const float sensors[POLICY_N_SENSORS], uint32_t *rng_state,
                                       uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS]);
/* n independent robots: mem (n,), sensors (n, POLICY_N_SENSORS), rng_states (n,) one state per robot
 * (each advanced by one step), actions (n,), probs_q16 (n, POLICY_N_OUTPUTS) or NULL; shield NULL or
 * one for all rows. Any rng_states[r] == 0 -> POLICY_ERR_RNG_STATE before any row is computed
 * (nothing written). POLICY_OK_SANITIZED if any row was. n == 0 is a no-op returning POLICY_OK. */
policy_status_t policy_step_sample_f32_batch(policy_memory_t *mem, const policy_shield_t *shield,
                                             const float *sensors, size_t n, uint32_t *rng_states,
                                             uint8_t *actions, uint32_t *probs_q16);
/* The escape step of the float units for n independent robots (as policy_step_escape_raw; the
 * argmax and the draws those of policy_step_shielded_f32 / policy_step_sample_f32): mem (n,),
 * states (n,), sensors (n, POLICY_N_SENSORS), actions (n,); shield NULL or one for all rows. Any
 * states[r].rng == 0 -> POLICY_ERR_RNG_STATE before any row is computed (nothing written).
 * POLICY_OK_SANITIZED if any row was. n == 0 is a no-op returning POLICY_OK. */
policy_status_t policy_step_escape_f32_batch(policy_memory_t *mem, const policy_shield_t *shield,
                                             const policy_escape_t *escape, policy_escape_state_t *states,
                                             const float *sensors, size_t n, uint8_t *actions);
#endif
#endif /* !POLICY_KIND_GENERIC */
#endif /* POLICY_NO_FLOAT_API */

#ifdef __cplusplus
}
#endif

#endif /* POLICY_H */
