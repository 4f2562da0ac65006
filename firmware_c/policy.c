/*
 * policy.c - the navpolicy decision: sanitize -> quantize input -> layers -> argmax / sample.
 *
 * Includes the generated policy_weights.h (make export) for the network; see policy.h for the
 * API and README.md for the arithmetic contract. Integer builds: integer arithmetic only (no
 * float type appears in this file's integer code path). No heap, no stdio, no global mutable
 * state: all scratch lives on the stack (POLICY_SCRATCH_BYTES).
 */
#include "policy_kernels.h"
#include "policy_rescale.h"

#define POLICY_WEIGHTS_DATA
#include "policy_weights.h"

/* (policy.h checks POLICY_N_INPUTS == POLICY_N_SENSORS + 3 * POLICY_N_PREV) */

static const char *const policy_status_names[POLICY_STATUS_COUNT] = {
    [POLICY_OK] = "POLICY_OK",
    [POLICY_OK_SANITIZED] = "POLICY_OK_SANITIZED",
    [POLICY_ERR_NULL] = "POLICY_ERR_NULL",
    [POLICY_ERR_RNG_STATE] = "POLICY_ERR_RNG_STATE",
};

const char *policy_status_str(policy_status_t status)
{
    if ((unsigned)status >= (unsigned)POLICY_STATUS_COUNT || policy_status_names[status] == 0) {
        return "POLICY_STATUS_UNKNOWN";
    }
    return policy_status_names[status];
}

uint8_t policy_argmax(const policy_out_t out[POLICY_N_OUTPUTS])
{
    uint8_t best = 0;
    for (uint8_t o = 1; o < POLICY_N_OUTPUTS; o++) {
        if (out[o] > out[best]) {
            best = o;
        }
    }
    return best;
}

/* One xorshift32 step (shifts 13, 17, 5); the state is also the draw. */
static uint32_t policy_xorshift32(uint32_t *state)
{
    uint32_t x = *state;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    *state = x;
    return x;
}

#if POLICY_KIND_GENERIC
/* Generic contract: each raw input clamped to its calibrated raw domain [raw_lo, raw_hi]. */
static const int16_t policy_in_raw_lo[POLICY_N_INPUTS] = POLICY_IN_RAW_LO_INIT;
static const int16_t policy_in_raw_hi[POLICY_N_INPUTS] = POLICY_IN_RAW_HI_INIT;

static int policy_sanitize_raw(const int16_t in[POLICY_N_INPUTS], int32_t out[POLICY_N_INPUTS])
{
    int changed = 0;
    for (int i = 0; i < POLICY_N_INPUTS; i++) {
        const int32_t v = in[i];
        out[i] = policy_clamp_i32(v, policy_in_raw_lo[i], policy_in_raw_hi[i]);
        changed |= out[i] != v;
    }
    return changed;
}
#else
/* Integer entry sanitization: ranges clamped to [0, d_max] px, phi wrapped once into
 * (-18000, 18000] cdeg (one wrap covers all of int16), the goal distance clamped to
 * [0, POLICY_GOAL_DIST_MAX_PX] px, memory one-hots clamped to [0, 1].
 * Returns 1 if anything changed. */
static int policy_sanitize_raw(const int16_t in[POLICY_N_INPUTS], int32_t out[POLICY_N_INPUTS])
{
    int changed = 0;
    for (int i = 0; i < POLICY_N_RANGES; i++) {
        const int32_t d = in[i];
        out[i] = policy_clamp_i32(d, 0, POLICY_D_MAX_PX);
        changed |= out[i] != d;
    }
#if POLICY_HAS_PHI
    int32_t phi = in[POLICY_PHI_INDEX];
    if (phi > POLICY_PHI_RAW_MAX) {
        phi -= 2 * POLICY_PHI_RAW_MAX;
        changed = 1;
    } else if (phi <= -POLICY_PHI_RAW_MAX) {
        phi += 2 * POLICY_PHI_RAW_MAX;
        changed = 1;
    }
    out[POLICY_PHI_INDEX] = phi;
#endif
#if POLICY_HAS_GOAL_DIST
    {
        const int32_t g = in[POLICY_GOAL_INDEX];
        out[POLICY_GOAL_INDEX] = policy_clamp_i32(g, 0, POLICY_GOAL_DIST_MAX_PX);
        changed |= out[POLICY_GOAL_INDEX] != g;
    }
#endif
    for (int i = POLICY_N_SENSORS; i < POLICY_N_INPUTS; i++) {
        const int32_t m = in[i];
        out[i] = policy_clamp_i32(m, 0, 1);
        changed |= out[i] != m;
    }
    return changed;
}
#endif /* POLICY_KIND_GENERIC */

/* ------------------------------------------------------------------------------------------ */
#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
#include <math.h>

void policy_net_f32(const float x[POLICY_N_INPUTS], float out[POLICY_N_OUTPUTS])
{
    float buf[2][POLICY_MAX_WIDTH];
    const float *cur = x;
    for (int k = 0; k < POLICY_N_LAYERS; k++) {
        float *dst = k == POLICY_N_LAYERS - 1 ? out : buf[k & 1];
        policy_fc_f32(&policy_layers[k], cur, dst);
        cur = dst;
    }
}

#if POLICY_TILE_ROWS > 1
void policy_net_f32_batch(const float *x, int32_t nr, float *out)
{
    policy_net_f32_rows(policy_layers, POLICY_N_LAYERS, x, POLICY_N_INPUTS, nr, out, POLICY_N_OUTPUTS);
}
#endif

/* raw (sanitized here) -> the float inputs (px, degrees, px, one-hots; generic: raw / 2^p, exact).
 * Returns 1 if anything changed. */
#if POLICY_KIND_GENERIC
static const float policy_in_scale[POLICY_N_INPUTS] = POLICY_IN_SCALE_INIT;
#endif
static int policy_float_from_raw(const int16_t obs[POLICY_N_INPUTS], float x[POLICY_N_INPUTS])
{
    int32_t raw[POLICY_N_INPUTS];
    const int changed = policy_sanitize_raw(obs, raw);
#if POLICY_KIND_GENERIC
    for (int i = 0; i < POLICY_N_INPUTS; i++) {
        x[i] = (float)raw[i] / policy_in_scale[i]; /* = x - center: what the first layer takes */
    }
#else
    for (int i = 0; i < POLICY_N_INPUTS; i++) {
        x[i] = (float)raw[i];
    }
#if POLICY_HAS_PHI
    x[POLICY_PHI_INDEX] = (float)raw[POLICY_PHI_INDEX] / (float)POLICY_PHI_RAW_PER_DEG;
#endif
#endif
    return changed;
}

/* One row. At -Os through policy_net_f32 (the layers' buffers in its own frame: the smaller image
 * and stack). Otherwise the layer loop of policy_net_f32 is here, in one frame in which raw[] shares
 * the buffers' stack slot (Cortex-M3 -O2: 56 B of code and 88 B of stack less than the call). */
static int policy_forward_one(const int16_t obs[POLICY_N_INPUTS], policy_out_t out[POLICY_N_OUTPUTS])
{
    float x[POLICY_N_INPUTS];
    const int changed = policy_float_from_raw(obs, x);
#if defined(__OPTIMIZE_SIZE__)
    policy_net_f32(x, out);
#else
    float buf[2][POLICY_MAX_WIDTH];
    const float *cur = x;
    for (int k = 0; k < POLICY_N_LAYERS; k++) {
        float *dst = k == POLICY_N_LAYERS - 1 ? out : buf[k & 1];
        policy_fc_f32(&policy_layers[k], cur, dst);
        cur = dst;
    }
#endif
    return changed;
}

#if POLICY_TILE_ROWS > 1
/* nr (1..POLICY_F32_CHUNK) rows through policy_net_f32_batch; nonzero if any row was sanitized. */
static int policy_forward_rows_f32(const int16_t *obs, int32_t nr, policy_out_t *out)
{
    float x[POLICY_F32_CHUNK * POLICY_N_INPUTS];
    int changed = 0;
    for (int32_t r = 0; r < nr; r++) {
        changed |= policy_float_from_raw(obs + r * POLICY_N_INPUTS, x + r * POLICY_N_INPUTS);
    }
    policy_net_f32_batch(x, nr, out);
    return changed;
}
#endif

/* float softmax + one xorshift32 draw: t = u * sum with u = (draw >> 8) / 2^24; e and sum for the
 * probabilities of policy_sample_out. */
static uint8_t policy_sample_pick(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t draw, float e[POLICY_N_OUTPUTS],
                                  float *sum_out)
{
    float sum = 0.0f;
    const policy_out_t mx = out[policy_argmax(out)];
    for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
        e[o] = expf(out[o] - mx);
        sum += e[o];
    }
    *sum_out = sum;
    const float t = (float)(draw >> 8) * (1.0f / 16777216.0f) * sum;
    uint8_t action = POLICY_N_OUTPUTS - 1;
    float cum = 0.0f;
    for (uint8_t o = 0; o < POLICY_N_OUTPUTS; o++) {
        cum += e[o];
        if (t < cum) {
            action = o;
            break;
        }
    }
    return action;
}

/* The draw alone (policy_sample_draw: no probabilities, no division). */
static uint8_t policy_sample_only(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t draw)
{
    float e[POLICY_N_OUTPUTS], sum;
    return policy_sample_pick(out, draw, e, &sum);
}

static uint8_t policy_sample_out(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t draw,
                                 uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    float e[POLICY_N_OUTPUTS], sum;
    const uint8_t action = policy_sample_pick(out, draw, e, &sum);
    if (probs_q16) {
        for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
            probs_q16[o] = (uint32_t)(e[o] / sum * 65536.0f + 0.5f);
        }
    }
    return action;
}

/* ------------------------------------------------------------------------------------------ */
#else /* integer builds */

#if defined(POLICY_DTYPE_INT8) && POLICY_DTYPE_INT8 && POLICY_FIRST_W16
typedef int8_t policy_act_t;
#define POLICY_FC_FIRST policy_fc_w16_s8
#define POLICY_FC_ACC_FIRST policy_fc_acc_w16
#define POLICY_FC policy_fc_s8
#define POLICY_FC_ACC policy_fc_acc_s8
#elif defined(POLICY_DTYPE_INT8) && POLICY_DTYPE_INT8
typedef int8_t policy_act_t;
#define POLICY_FC_FIRST policy_fc_s16_s8
#define POLICY_FC_ACC_FIRST policy_fc_acc_s16
#define POLICY_FC policy_fc_s8
#define POLICY_FC_ACC policy_fc_acc_s8
#elif defined(POLICY_DTYPE_INT16) && POLICY_DTYPE_INT16 && POLICY_FIRST_W16
typedef int16_t policy_act_t;
#define POLICY_FC_FIRST policy_fc_w16_s16
#define POLICY_FC_ACC_FIRST policy_fc_acc_w16
#define POLICY_FC policy_fc_s16
#define POLICY_FC_ACC policy_fc_acc_s16
#elif defined(POLICY_DTYPE_INT16) && POLICY_DTYPE_INT16
typedef int16_t policy_act_t;
#define POLICY_FC_FIRST policy_fc_s16
#define POLICY_FC_ACC_FIRST policy_fc_acc_s16
#define POLICY_FC policy_fc_s16
#define POLICY_FC_ACC policy_fc_acc_s16
#else
#error "policy_weights.h selects no dtype"
#endif

/* raw (sanitized) -> q_in[i] = clamp(raw[i] * 2^k[i], -32768, 32767): int16 in every integer build.
 * The contract's z + mbqm(raw, 2^30, k + 1) with z = 0, exactly (both roundings; export/codegen.py
 * input_shifts checks that the model has this form). */
static void policy_quantize_input(const int32_t raw[POLICY_N_INPUTS], int16_t q[POLICY_N_INPUTS])
{
    for (int i = 0; i < POLICY_N_INPUTS; i++) {
        q[i] = (int16_t)policy_clamp_i32(raw[i] * (int32_t)(1 << policy_in_shift[i]), -32768, 32767);
    }
}

#if POLICY_TILE_ROWS == 1
/* Layer 0: int16 in (POLICY_FC_FIRST); layers 1..L-2: POLICY_FC; last: int32 accumulators out.
 * The reference path: one row, the one-kernel-per-file kernels (what Cortex-M runs; on a host,
 * -DPOLICY_TILE_ROWS=1 builds it). */
static int policy_forward_one(const int16_t obs[POLICY_N_INPUTS], policy_out_t out[POLICY_N_OUTPUTS])
{
    int32_t raw[POLICY_N_INPUTS];
    int16_t qin[POLICY_N_INPUTS];
    const int changed = policy_sanitize_raw(obs, raw);
    policy_quantize_input(raw, qin);
#if POLICY_N_LAYERS == 1
    POLICY_FC_ACC_FIRST(&policy_layers[0], qin, out);
#else
    policy_act_t buf[2][POLICY_MAX_WIDTH];
    POLICY_FC_FIRST(&policy_layers[0], qin, buf[0]);
    const policy_act_t *cur = buf[0];
    for (int k = 1; k < POLICY_N_LAYERS - 1; k++) {
        policy_act_t *dst = buf[k & 1];
        POLICY_FC(&policy_layers[k], cur, dst);
        cur = dst;
    }
    POLICY_FC_ACC(&policy_layers[POLICY_N_LAYERS - 1], cur, out);
#endif
    return changed;
}

#else
#if POLICY_TILE_SIMD
#include "policy_prep_avx2.h"
#endif

/* nr rows of obs sanitized and quantized into q (nr, ldq): on the SIMD paths eight inputs at a time
 * (policy_prep_avx2.h), else row by row. Returns 1 if any row was sanitized. */
static int policy_prep_rows(const int16_t *obs, int32_t nr, int16_t *q, int32_t ldq)
{
#if POLICY_TILE_SIMD
    if (policy_simd_path() >= POLICY_SIMD_AVX2) {
        return policy_prep_rows_avx2(obs, nr, q, ldq);
    }
#endif
    int changed = 0;
    for (int32_t r = 0; r < nr; r++) {
        int32_t raw[POLICY_N_INPUTS];
        changed |= policy_sanitize_raw(obs + r * POLICY_N_INPUTS, raw);
        policy_quantize_input(raw, q + r * ldq);
    }
    return changed;
}

/* The host path: nr (1..POLICY_TILE_ROWS) rows per pass over each layer's weights
 * (policy_fc_tile.c, the same integers as the POLICY_TILE_ROWS == 1 reference path); out (nr, POLICY_N_OUTPUTS).
 * Returns nonzero if any row was sanitized. */
static int policy_forward_rows(const int16_t *obs, int32_t nr, policy_out_t *out)
{
    int16_t buf[2][POLICY_TILE_ROWS * POLICY_TILE_LD];
    const int changed = policy_prep_rows(obs, nr, buf[0], POLICY_TILE_LD);
    for (int32_t r = 0; r < nr; r++) {
        for (int32_t i = POLICY_N_INPUTS; i < (POLICY_N_INPUTS + 15) / 16 * 16; i++) {
            buf[0][r * POLICY_TILE_LD + i] = 0; /* padding: the kernels read inputs in chunks of 16 */
        }
    }
    const int16_t *cur = buf[0];
    for (int k = 0; k < POLICY_N_LAYERS - 1; k++) {
        int16_t *dst = buf[(k + 1) & 1];
        policy_fc_tile(&policy_layers[k], cur, POLICY_TILE_LD, nr, dst, POLICY_TILE_LD);
        cur = dst;
    }
    policy_fc_tile_acc(&policy_layers[POLICY_N_LAYERS - 1], cur, POLICY_TILE_LD, nr, out, POLICY_N_OUTPUTS);
    return changed;
}

/* One row: the one-row SIMD kernel on packed weights when it runs (policy_net_one), else a tile of
 * one row. */
static int policy_forward_one(const int16_t obs[POLICY_N_INPUTS], policy_out_t out[POLICY_N_OUTPUTS])
{
    int16_t q[POLICY_N_INPUTS];
    const int changed = policy_prep_rows(obs, 1, q, POLICY_N_INPUTS);
    if (policy_net_one(policy_layers, POLICY_N_LAYERS, q, out)) {
        return changed;
    }
    return policy_forward_rows(obs, 1, out);
}

/* The wide path (policy_net_wide, AVX-512): nr (1..POLICY_WIDE_ROWS) rows, sanitized and quantized
 * here, the network there. Only called when policy_net_wide(..., NULL, 0) says it runs. */
#define POLICY_WIDE_LDQ ((POLICY_N_INPUTS + 1) / 2 * 2)
static int policy_forward_rows_wide(const int16_t *obs, int32_t nr, policy_out_t *out)
{
    int16_t q[POLICY_WIDE_ROWS * POLICY_WIDE_LDQ];
    const int changed = policy_prep_rows(obs, nr, q, POLICY_WIDE_LDQ);
    for (int32_t r = 0; r < nr; r++) {
        for (int32_t i = POLICY_N_INPUTS; i < POLICY_WIDE_LDQ; i++) {
            q[r * POLICY_WIDE_LDQ + i] = 0;
        }
    }
    (void)policy_net_wide(policy_layers, POLICY_N_LAYERS, q, POLICY_WIDE_LDQ, nr, out, POLICY_N_OUTPUTS);
    return changed;
}

/* The packed path (policy_net_packed_rows): nr (1..POLICY_WIDE_ROWS) rows, sanitized and quantized
 * here; falls back to the wide / tile path if the packed weights are not there. */
static int policy_forward_rows_packed(const int16_t *obs, int32_t nr, policy_out_t *out)
{
    int16_t q[POLICY_WIDE_ROWS * POLICY_N_INPUTS];
    int changed = policy_prep_rows(obs, nr, q, POLICY_N_INPUTS);
    if (policy_net_packed_rows(policy_layers, POLICY_N_LAYERS, q, POLICY_N_INPUTS, nr, out, POLICY_N_OUTPUTS)) {
        return changed;
    }
    if (policy_net_wide(policy_layers, POLICY_N_LAYERS, 0, 0, 0, 0, 0)) {
        return policy_forward_rows_wide(obs, nr, out);
    }
    for (int32_t r0 = 0; r0 < nr; r0 += POLICY_TILE_ROWS) { /* the path was switched to scalar meanwhile */
        const int32_t k = nr - r0 < POLICY_TILE_ROWS ? nr - r0 : POLICY_TILE_ROWS;
        changed = policy_forward_rows(obs + r0 * POLICY_N_INPUTS, k, out + r0 * POLICY_N_OUTPUTS) ? 1 : changed;
    }
    return changed;
}
#endif /* POLICY_TILE_ROWS */

/* Integer softmax weights in Q16 (the maximum gets exactly 65536):
 *   diff = max - acc[o] (int64);  diff >= DCAP (16 nats) -> 0;
 *   x = clamp(mbqm(diff, SM_M, SM_E), 0, 65535)  (Q12 nats);
 *   w = (exp_hi[x >> 8] * exp_lo[x & 255] + 2^43) >> 44   (Q30 * Q30 -> Q16) */
static void policy_softmax_q16(const int32_t acc[POLICY_N_OUTPUTS], uint32_t w[POLICY_N_OUTPUTS])
{
    const int32_t mx = acc[policy_argmax(acc)];
    for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
        const int64_t diff = (int64_t)mx - acc[o];
        if (diff >= POLICY_SM_DCAP) {
            w[o] = 0;
            continue;
        }
        const int32_t x = policy_clamp_i32(policy_mbqm((int32_t)diff, POLICY_SM_M, POLICY_SM_E), 0, 65535);
        const uint64_t prod = (uint64_t)policy_exp_hi[x >> 8] * policy_exp_lo[x & 255];
        w[o] = (uint32_t)((prod + ((uint64_t)1 << 43)) >> 44);
    }
}

/* t = (draw * sum) >> 32 in [0, sum); action = first o with t < cumsum(w)[o]; w and sum for the
 * probabilities of policy_sample_out. */
static uint8_t policy_sample_pick(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t draw,
                                  uint32_t w[POLICY_N_OUTPUTS], uint64_t *sum_out)
{
    uint64_t sum = 0;
    policy_softmax_q16(out, w);
    for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
        sum += w[o];
    }
    *sum_out = sum;
    const uint64_t t = ((uint64_t)draw * sum) >> 32;
    uint8_t action = POLICY_N_OUTPUTS - 1;
    uint64_t cum = 0;
    for (uint8_t o = 0; o < POLICY_N_OUTPUTS; o++) {
        cum += w[o];
        if (t < cum) {
            action = o;
            break;
        }
    }
    return action;
}

/* The draw alone (policy_sample_draw: no probabilities, so no 64-bit division, which is a libgcc
 * call on Cortex-M). */
static uint8_t policy_sample_only(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t draw)
{
    uint32_t w[POLICY_N_OUTPUTS];
    uint64_t sum;
    return policy_sample_pick(out, draw, w, &sum);
}

static uint8_t policy_sample_out(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t draw,
                                 uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    uint32_t w[POLICY_N_OUTPUTS];
    uint64_t sum;
    const uint8_t action = policy_sample_pick(out, draw, w, &sum);
    if (probs_q16) {
        for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
            probs_q16[o] = (uint32_t)(((uint64_t)w[o] * 65536u + sum / 2u) / sum);
        }
    }
    return action;
}
#endif /* dtype */

/* ------------------------------------------------------------------------------------------ */

policy_status_t policy_forward_raw(const int16_t obs[POLICY_N_INPUTS], uint8_t *action,
                                   policy_out_t out[POLICY_N_OUTPUTS])
{
    policy_out_t tmp[POLICY_N_OUTPUTS];
    if (!obs || (!action && !out)) {
        return POLICY_ERR_NULL;
    }
    policy_out_t *dst = out ? out : tmp;
    const int changed = policy_forward_one(obs, dst);
    if (action) {
        *action = policy_argmax(dst);
    }
    return changed ? POLICY_OK_SANITIZED : POLICY_OK;
}

policy_status_t policy_decide_raw(const int16_t obs[POLICY_N_INPUTS], uint8_t *action)
{
    if (!action) {
        return POLICY_ERR_NULL;
    }
    return policy_forward_raw(obs, action, 0);
}

#if POLICY_TILE_ROWS > 1
/* The batch entry in chunks of `chunk` rows (at most POLICY_CHUNK_MAX) through `rows` (the tile or
 * the wide path; float32: policy_forward_rows_f32): outputs into out, or a scratch chunk when out is
 * NULL; argmax into actions. */
#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
#define POLICY_CHUNK_MAX POLICY_F32_CHUNK
#else
#define POLICY_CHUNK_MAX (POLICY_WIDE_ROWS > POLICY_TILE_ROWS ? POLICY_WIDE_ROWS : POLICY_TILE_ROWS)
#endif
static policy_status_t policy_forward_chunks(const int16_t *obs, size_t n, uint8_t *actions, policy_out_t *out,
                                             size_t chunk, int (*rows)(const int16_t *, int32_t, policy_out_t *))
{
    policy_status_t st = POLICY_OK;
    for (size_t r0 = 0; r0 < n; r0 += chunk) {
        const int32_t nr = (int32_t)(n - r0 < chunk ? n - r0 : chunk);
        policy_out_t tmp[POLICY_CHUNK_MAX * POLICY_N_OUTPUTS];
        policy_out_t *dst = out ? out + r0 * POLICY_N_OUTPUTS : tmp;
        if (rows(obs + r0 * POLICY_N_INPUTS, nr, dst)) {
            st = POLICY_OK_SANITIZED;
        }
        if (actions) {
            for (int32_t r = 0; r < nr; r++) {
                actions[r0 + (size_t)r] = policy_argmax(dst + r * POLICY_N_OUTPUTS);
            }
        }
    }
    return st;
}
#endif

policy_status_t policy_forward_raw_batch(const int16_t *obs, size_t n, uint8_t *actions,
                                         policy_out_t *out)
{
    if (n == 0) {
        return POLICY_OK;
    }
    if (!obs || (!actions && !out)) {
        return POLICY_ERR_NULL;
    }
#if POLICY_TILE_ROWS > 1 && defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
    return policy_forward_chunks(obs, n, actions, out, POLICY_F32_CHUNK, policy_forward_rows_f32);
#elif POLICY_TILE_ROWS > 1
    if (policy_net_packed_rows(policy_layers, POLICY_N_LAYERS, 0, 0, 0, 0, 0)) {
        return policy_forward_chunks(obs, n, actions, out, POLICY_WIDE_ROWS, policy_forward_rows_packed);
    }
    if (n >= POLICY_TILE_ROWS && policy_net_wide(policy_layers, POLICY_N_LAYERS, 0, 0, 0, 0, 0)) {
        return policy_forward_chunks(obs, n, actions, out, POLICY_WIDE_ROWS, policy_forward_rows_wide);
    }
    return policy_forward_chunks(obs, n, actions, out, POLICY_TILE_ROWS, policy_forward_rows);
#else
    policy_status_t st = POLICY_OK;
    for (size_t r = 0; r < n; r++) {
        const policy_status_t s = policy_forward_raw(obs + r * POLICY_N_INPUTS, actions ? actions + r : 0,
                                                     out ? out + r * POLICY_N_OUTPUTS : 0);
        if (s != POLICY_OK) {
            st = s;
        }
    }
    return st;
#endif
}

policy_status_t policy_decide_raw_batch(const int16_t *obs, size_t n, uint8_t *actions)
{
    if (n > 0 && !actions) {
        return POLICY_ERR_NULL;
    }
    return policy_forward_raw_batch(obs, n, actions, 0);
}

/* The stochastic head on computed outputs (policy_kernels.h): one xorshift32 step, then the build's
 * softmax draw. Every stochastic entry (policy_sample_*, policy_step_sample_*) goes through it. */
uint8_t policy_sample_head(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t *rng_state,
                           uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    return policy_sample_out(out, policy_xorshift32(rng_state), probs_q16);
}

uint8_t policy_sample_draw(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t *rng_state)
{
    return policy_sample_only(out, policy_xorshift32(rng_state));
}

policy_status_t policy_sample_raw(const int16_t obs[POLICY_N_INPUTS], uint32_t *rng_state,
                                  uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    policy_out_t out[POLICY_N_OUTPUTS];
    if (!obs || !rng_state || !action) {
        return POLICY_ERR_NULL;
    }
    if (*rng_state == 0) {
        return POLICY_ERR_RNG_STATE;
    }
    const int changed = policy_forward_one(obs, out);
    *action = policy_sample_head(out, rng_state, probs_q16);
    return changed ? POLICY_OK_SANITIZED : POLICY_OK;
}

/* --- step API (nav contract only) --------------------------------------------------------- */
#if !POLICY_KIND_GENERIC

void policy_memory_reset(policy_memory_t *mem)
{
    if (!mem) {
        return;
    }
    for (size_t j = 0; j < sizeof mem->prev; j++) {
        mem->prev[j] = (uint8_t)POLICY_MEM_NONE;
    }
}

#if POLICY_N_PREV > 0
/* For policy_f32.c too: the one-hot blocks of mem (3 * POLICY_N_PREV entries 0/1) and the shift.
 * Returns 1 if an entry was neither an action (0..2) nor POLICY_MEM_NONE (taken as none). */
int policy_memory_onehot(const policy_memory_t *mem, uint8_t onehot[3 * POLICY_N_PREV]);
void policy_memory_push(policy_memory_t *mem, uint8_t action);

int policy_memory_onehot(const policy_memory_t *mem, uint8_t onehot[3 * POLICY_N_PREV])
{
    int bad = 0;
    for (int j = 0; j < POLICY_N_PREV; j++) {
        const uint8_t a = mem->prev[j];
        for (int o = 0; o < 3; o++) {
            onehot[3 * j + o] = (uint8_t)(a == o);
        }
        bad |= a >= 3 && a != POLICY_MEM_NONE;
    }
    return bad;
}

void policy_memory_push(policy_memory_t *mem, uint8_t action)
{
    for (int j = POLICY_N_PREV - 1; j > 0; j--) {
        mem->prev[j] = mem->prev[j - 1];
    }
    mem->prev[0] = action;
}
#endif

/* The first half of a raw step: sensors + the one-hots of mem -> the network's outputs and argmax
 * (a memory entry that is neither an action nor POLICY_MEM_NONE makes it POLICY_OK_SANITIZED). */
static policy_status_t policy_step_raw_forward(const policy_memory_t *mem, const int16_t sensors[POLICY_N_SENSORS],
                                               uint8_t *a, policy_out_t out[POLICY_N_OUTPUTS])
{
    int16_t obs[POLICY_N_INPUTS];
    for (int i = 0; i < POLICY_N_SENSORS; i++) {
        obs[i] = sensors[i];
    }
#if POLICY_N_PREV > 0
    uint8_t onehot[3 * POLICY_N_PREV];
    const int bad = policy_memory_onehot(mem, onehot);
    for (int i = 0; i < 3 * POLICY_N_PREV; i++) {
        obs[POLICY_N_SENSORS + i] = onehot[i];
    }
    const policy_status_t st = policy_forward_raw(obs, a, out);
    return bad ? POLICY_OK_SANITIZED : st;
#else
    (void)mem;
    return policy_forward_raw(obs, a, out);
#endif
}

/* The second half of every step (raw and float, argmax and drawn): with a shield (3-output models)
 * the ahead shield on action a, given the ranges in px and the network's preference out[1] >= out[2];
 * the executed action goes into mem and is returned. Kept apart from the draw so that the argmax
 * entries never reference the sampling head (a decide/step-only link drops its exp tables). */
uint8_t policy_step_commit(policy_memory_t *mem, const policy_shield_t *shield,
                           const int16_t *ranges, uint8_t a,
                           const policy_out_t out[POLICY_N_OUTPUTS])
{
#if POLICY_N_OUTPUTS == 3
    if (shield) {
        a = policy_shield_apply(shield, ranges, a, out[1] >= out[2]);
    }
#else
    (void)shield;
    (void)ranges;
    (void)out;
#endif
#if POLICY_N_PREV > 0
    policy_memory_push(mem, a);
#else
    mem->prev[0] = a; /* the last action, recorded (not an input of a memoryless model) */
#endif
    return a;
}

/* One argmax step of the raw entries (shield may be NULL). Pointers are checked by the callers. */
static policy_status_t policy_step_raw_one(policy_memory_t *mem, const policy_shield_t *shield,
                                           const int16_t sensors[POLICY_N_SENSORS], uint8_t *action)
{
    uint8_t a = 0;
    policy_out_t out[POLICY_N_OUTPUTS];
    const policy_status_t st = policy_step_raw_forward(mem, sensors, &a, out);
    *action = policy_step_commit(mem, shield, sensors, a, out);
    return st;
}

policy_status_t policy_step_raw(policy_memory_t *mem, const int16_t sensors[POLICY_N_SENSORS], uint8_t *action)
{
    if (!mem || !sensors || !action) {
        return POLICY_ERR_NULL;
    }
    return policy_step_raw_one(mem, 0, sensors, action);
}

policy_status_t policy_step_raw_batch(policy_memory_t *mem, const int16_t *sensors, size_t n, uint8_t *actions)
{
    policy_status_t st = POLICY_OK;
    if (n == 0) {
        return POLICY_OK;
    }
    if (!mem || !sensors || !actions) {
        return POLICY_ERR_NULL;
    }
    for (size_t r = 0; r < n; r++) {
        const policy_status_t s = policy_step_raw_one(mem + r, 0, sensors + r * POLICY_N_SENSORS, actions + r);
        if (s != POLICY_OK) {
            st = s;
        }
    }
    return st;
}

#if POLICY_N_OUTPUTS == 3
policy_status_t policy_step_shielded_raw(policy_memory_t *mem, const policy_shield_t *shield,
                                         const int16_t sensors[POLICY_N_SENSORS], uint8_t *action)
{
    if (!mem || !shield || !sensors || !action) {
        return POLICY_ERR_NULL;
    }
    return policy_step_raw_one(mem, shield, sensors, action);
}

policy_status_t policy_step_sample_args(const policy_memory_t *mem, const void *sensors, const uint32_t *rng_state,
                                        const uint8_t *action)
{
    if (!mem || !sensors || !rng_state || !action) {
        return POLICY_ERR_NULL;
    }
    return *rng_state == 0 ? POLICY_ERR_RNG_STATE : POLICY_OK;
}

policy_status_t policy_step_sample_raw(policy_memory_t *mem, const policy_shield_t *shield,
                                       const int16_t sensors[POLICY_N_SENSORS], uint32_t *rng_state,
                                       uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    const policy_status_t e = policy_step_sample_args(mem, sensors, rng_state, action);
    if (e != POLICY_OK) {
        return e;
    }
    uint8_t a = 0;
    policy_out_t out[POLICY_N_OUTPUTS];
    const policy_status_t st = policy_step_raw_forward(mem, sensors, &a, out);
    a = policy_sample_head(out, rng_state, probs_q16);
    *action = policy_step_commit(mem, shield, sensors, a, out);
    return st;
}

policy_status_t policy_step_escape_raw(policy_memory_t *mem, const policy_shield_t *shield,
                                       const policy_escape_t *escape, policy_escape_state_t *state,
                                       const int16_t sensors[POLICY_N_SENSORS], uint8_t *action)
{
    if (!escape || !state) {
        return POLICY_ERR_NULL;
    }
    const policy_status_t e = policy_step_sample_args(mem, sensors, &state->rng, action);
    if (e != POLICY_OK) {
        return e;
    }
    uint8_t a = 0;
    policy_out_t out[POLICY_N_OUTPUTS];
    const policy_status_t st = policy_step_raw_forward(mem, sensors, &a, out);
    const int drew = state->left != 0;
    if (drew) {
        a = policy_sample_draw(out, &state->rng);
    }
    *action = policy_step_commit(mem, shield, sensors, a, out);
    policy_escape_next(escape, state, drew, *action);
    return st;
}
#endif
#endif /* !POLICY_KIND_GENERIC */
