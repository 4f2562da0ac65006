/*
 * policy_f32.c - the float entries (px and degrees in). Optional in integer-only firmware:
 * leave this file out of the link and no floating point remains.
 *
 * Bad input (policy.h): range NaN or < 0 -> 0, > d_max (+inf) -> d_max; phi NaN/inf -> 0,
 * phi outside (-180, 180] -> fmodf wrap; memory one-hots NaN or < 0 -> 0, > 1 -> 1. Integer
 * builds then round half away from zero to px / centidegrees / 0-1 (float32 arithmetic, mirrored by export/emulator.py raw_from_f32) and
 * decide on that raw vector; the float32 build decides on the sanitized floats directly.
 * Needs IEEE float semantics: do not build with -ffast-math.
 */
#include <math.h>

#include "policy_kernels.h"

/* A generic model's inputs are taken relative to their centre: raw = (x - center) * 2^p, and the
 * float32 build feeds x - center to its first layer (the centre folded into the bias: no cancellation
 * against a large input offset; export/README.md "Generic contract"). */
#if POLICY_KIND_GENERIC
static const float policy_in_center[POLICY_N_INPUTS] = POLICY_IN_CENTER_INIT;
#endif
#if POLICY_KIND_GENERIC && defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
static void policy_center_f32(float x[POLICY_N_INPUTS])
{
    for (int i = 0; i < POLICY_N_INPUTS; i++) {
        x[i] -= policy_in_center[i];
    }
}
#else
#define policy_center_f32(x) ((void)0)
#endif

#if POLICY_KIND_GENERIC
/* Generic contract: NaN -> clamp(0, lo, hi), then clamp to [lo, hi] (so -inf -> lo, +inf -> hi);
 * raw = round half away from zero of (x - center) * 2^p (float32; the product by a power of two is exact). */
static const float policy_in_lo[POLICY_N_INPUTS] = POLICY_IN_LO_INIT;
static const float policy_in_hi[POLICY_N_INPUTS] = POLICY_IN_HI_INIT;
static const float policy_in_scale[POLICY_N_INPUTS] = POLICY_IN_SCALE_INIT;

static int policy_sanitize_f32(const float in[POLICY_N_INPUTS], float out[POLICY_N_INPUTS])
{
    int changed = 0;
    for (int i = 0; i < POLICY_N_INPUTS; i++) {
        float v = in[i];
        if (v != v) { /* NaN */
            v = 0.0f < policy_in_lo[i] ? policy_in_lo[i] : (0.0f > policy_in_hi[i] ? policy_in_hi[i] : 0.0f);
            changed = 1;
        } else if (v < policy_in_lo[i]) {
            v = policy_in_lo[i];
            changed = 1;
        } else if (v > policy_in_hi[i]) {
            v = policy_in_hi[i];
            changed = 1;
        }
        out[i] = v;
    }
    return changed;
}

policy_status_t policy_raw_from_f32(const float obs[POLICY_N_INPUTS], int16_t raw[POLICY_N_INPUTS])
{
    float x[POLICY_N_INPUTS];
    if (!obs || !raw) {
        return POLICY_ERR_NULL;
    }
    const int changed = policy_sanitize_f32(obs, x);
    for (int i = 0; i < POLICY_N_INPUTS; i++) {
        const float d = x[i] - policy_in_center[i];
        const float c = d * policy_in_scale[i]; /* |c| <= 1024 */
        int32_t r;
        if (c >= 0.0f) {
            const float t = c + 0.5f;
            r = (int32_t)t;
        } else {
            const float t = -c + 0.5f;
            r = -(int32_t)t;
        }
        raw[i] = (int16_t)r;
    }
    return changed ? POLICY_OK_SANITIZED : POLICY_OK;
}
#else
/* Sanitize one float observation in place (no rounding). Returns 1 if anything changed. */
static int policy_sanitize_f32(const float in[POLICY_N_INPUTS], float out[POLICY_N_INPUTS])
{
    int changed = 0;
    const float dmax = (float)POLICY_D_MAX_PX;
    for (int i = 0; i < POLICY_N_RANGES; i++) {
        const float d = in[i];
        if (!(d >= 0.0f)) { /* negative, -inf or NaN */
            out[i] = 0.0f;
            changed = 1;
        } else if (d > dmax) {
            out[i] = dmax;
            changed = 1;
        } else {
            out[i] = d;
        }
    }
#if POLICY_HAS_PHI
    float p = in[POLICY_PHI_INDEX];
    if (!(p - p == 0.0f)) { /* NaN or +-inf */
        p = 0.0f;
        changed = 1;
    } else if (p > 180.0f || p <= -180.0f) {
        p = fmodf(p, 360.0f);
        if (p > 180.0f) {
            p -= 360.0f;
        }
        if (p <= -180.0f) {
            p += 360.0f;
        }
        changed = 1;
    }
    out[POLICY_PHI_INDEX] = p;
#endif
#if POLICY_HAS_GOAL_DIST
    {
        const float g = in[POLICY_GOAL_INDEX];
        const float gmax = (float)POLICY_GOAL_DIST_MAX_PX;
        if (!(g >= 0.0f)) { /* negative, -inf or NaN */
            out[POLICY_GOAL_INDEX] = 0.0f;
            changed = 1;
        } else if (g > gmax) {
            out[POLICY_GOAL_INDEX] = gmax;
            changed = 1;
        } else {
            out[POLICY_GOAL_INDEX] = g;
        }
    }
#endif
    for (int i = POLICY_N_SENSORS; i < POLICY_N_INPUTS; i++) { /* memory one-hots: a "range" of max 1 */
        const float m = in[i];
        if (!(m >= 0.0f)) {
            out[i] = 0.0f;
            changed = 1;
        } else if (m > 1.0f) {
            out[i] = 1.0f;
            changed = 1;
        } else {
            out[i] = m;
        }
    }
    return changed;
}

policy_status_t policy_raw_from_f32(const float obs[POLICY_N_INPUTS], int16_t raw[POLICY_N_INPUTS])
{
    float x[POLICY_N_INPUTS];
    if (!obs || !raw) {
        return POLICY_ERR_NULL;
    }
    const int changed = policy_sanitize_f32(obs, x);
    for (int i = 0; i < POLICY_N_RANGES; i++) {
        const float t = x[i] + 0.5f; /* in [0.5, d_max + 0.5]: truncation is round half up */
        raw[i] = (int16_t)t;
    }
#if POLICY_HAS_PHI
    const float c = x[POLICY_PHI_INDEX] * (float)POLICY_PHI_RAW_PER_DEG;
    int32_t r;
    if (c >= 0.0f) {
        const float t = c + 0.5f;
        r = (int32_t)t;
    } else {
        const float t = -c + 0.5f;
        r = -(int32_t)t;
    }
    if (r <= -POLICY_PHI_RAW_MAX) {
        r += 2 * POLICY_PHI_RAW_MAX; /* -180.00 deg after rounding is +180.00 */
    }
    raw[POLICY_PHI_INDEX] = (int16_t)r;
#endif
#if POLICY_HAS_GOAL_DIST
    {
        const float t = x[POLICY_GOAL_INDEX] + 0.5f; /* in [0.5, max + 0.5]: truncation is round half up */
        raw[POLICY_GOAL_INDEX] = (int16_t)t;
    }
#endif
    for (int i = POLICY_N_SENSORS; i < POLICY_N_INPUTS; i++) {
        const float t = x[i] + 0.5f; /* in [0.5, 1.5]: 0 or 1 */
        raw[i] = (int16_t)t;
    }
    return changed ? POLICY_OK_SANITIZED : POLICY_OK;
}
#endif /* POLICY_KIND_GENERIC */

#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
policy_status_t policy_forward_f32(const float obs[POLICY_N_INPUTS], uint8_t *action,
                                   policy_out_t out[POLICY_N_OUTPUTS])
{
    float x[POLICY_N_INPUTS];
    float tmp[POLICY_N_OUTPUTS];
    if (!obs || (!action && !out)) {
        return POLICY_ERR_NULL;
    }
    float *dst = out ? out : tmp;
    const int changed = policy_sanitize_f32(obs, x);
    policy_center_f32(x);
    policy_net_f32(x, dst);
    if (action) {
        *action = policy_argmax(dst);
    }
    return changed ? POLICY_OK_SANITIZED : POLICY_OK;
}

policy_status_t policy_sample_f32(const float obs[POLICY_N_INPUTS], uint32_t *rng_state,
                                  uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    float out[POLICY_N_OUTPUTS];
    if (!obs || !rng_state || !action) {
        return POLICY_ERR_NULL;
    }
    if (*rng_state == 0) {
        return POLICY_ERR_RNG_STATE;
    }
    const policy_status_t st = policy_forward_f32(obs, 0, out);
    *action = policy_sample_head(out, rng_state, probs_q16);
    return st;
}
#else
policy_status_t policy_forward_f32(const float obs[POLICY_N_INPUTS], uint8_t *action,
                                   policy_out_t out[POLICY_N_OUTPUTS])
{
    int16_t raw[POLICY_N_INPUTS];
    if (!obs || (!action && !out)) {
        return POLICY_ERR_NULL;
    }
    const policy_status_t s1 = policy_raw_from_f32(obs, raw);
    const policy_status_t s2 = policy_forward_raw(raw, action, out);
    return s2 != POLICY_OK ? s2 : s1;
}

policy_status_t policy_sample_f32(const float obs[POLICY_N_INPUTS], uint32_t *rng_state,
                                  uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    int16_t raw[POLICY_N_INPUTS];
    if (!obs || !rng_state || !action) {
        return POLICY_ERR_NULL;
    }
    const policy_status_t s1 = policy_raw_from_f32(obs, raw);
    const policy_status_t s2 = policy_sample_raw(raw, rng_state, action, probs_q16);
    return s2 != POLICY_OK ? s2 : s1;
}
#endif

policy_status_t policy_decide_f32(const float obs[POLICY_N_INPUTS], uint8_t *action)
{
    if (!action) {
        return POLICY_ERR_NULL;
    }
    return policy_forward_f32(obs, action, 0);
}

policy_status_t policy_forward_f32_batch(const float *obs, size_t n, uint8_t *actions, policy_out_t *out)
{
    policy_status_t st = POLICY_OK;
    if (n == 0) {
        return POLICY_OK;
    }
    if (!obs || (!actions && !out)) {
        return POLICY_ERR_NULL;
    }
#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32 && POLICY_TILE_ROWS > 1
    /* float32 build on a host: chunks of rows sanitized, then the network on the chunk at once
     * (policy_net_f32_batch: the same floats as row by row) */
    for (size_t r0 = 0; r0 < n; r0 += POLICY_F32_CHUNK) {
        const int32_t nr = (int32_t)(n - r0 < POLICY_F32_CHUNK ? n - r0 : POLICY_F32_CHUNK);
        float x[POLICY_F32_CHUNK * POLICY_N_INPUTS];
        float tmp[POLICY_F32_CHUNK * POLICY_N_OUTPUTS];
        float *dst = out ? out + r0 * POLICY_N_OUTPUTS : tmp;
        for (int32_t r = 0; r < nr; r++) {
            if (policy_sanitize_f32(obs + (r0 + (size_t)r) * POLICY_N_INPUTS, x + r * POLICY_N_INPUTS)) {
                st = POLICY_OK_SANITIZED;
            }
            policy_center_f32(x + r * POLICY_N_INPUTS);
        }
        policy_net_f32_batch(x, nr, dst);
        if (actions) {
            for (int32_t r = 0; r < nr; r++) {
                actions[r0 + (size_t)r] = policy_argmax(dst + r * POLICY_N_OUTPUTS);
            }
        }
    }
    return st;
#endif
    for (size_t r = 0; r < n; r++) {
        const policy_status_t s = policy_forward_f32(obs + r * POLICY_N_INPUTS, actions ? actions + r : 0,
                                                     out ? out + r * POLICY_N_OUTPUTS : 0);
        if (s != POLICY_OK) {
            st = s;
        }
    }
    return st;
}

policy_status_t policy_decide_f32_batch(const float *obs, size_t n, uint8_t *actions)
{
    if (n > 0 && !actions) {
        return POLICY_ERR_NULL;
    }
    return policy_forward_f32_batch(obs, n, actions, 0);
}

/* Step entries (policy.h; nav contract only): the sensors (floats) + the one-hot blocks of mem -> policy_decide_f32. */
#if !POLICY_KIND_GENERIC
#if POLICY_N_PREV > 0
int policy_memory_onehot(const policy_memory_t *mem, uint8_t onehot[3 * POLICY_N_PREV]);
void policy_memory_push(policy_memory_t *mem, uint8_t action);
#endif

/* The first half of a float step (as policy_step_raw_forward in policy.c): sensors + the one-hots
 * of mem -> the network's outputs and argmax. */
static policy_status_t policy_step_f32_forward(const policy_memory_t *mem, const float sensors[POLICY_N_SENSORS],
                                               uint8_t *a, policy_out_t out[POLICY_N_OUTPUTS])
{
    float obs[POLICY_N_INPUTS];
    for (int i = 0; i < POLICY_N_SENSORS; i++) {
        obs[i] = sensors[i];
    }
#if POLICY_N_PREV > 0
    uint8_t onehot[3 * POLICY_N_PREV];
    const int bad = policy_memory_onehot(mem, onehot);
    for (int i = 0; i < 3 * POLICY_N_PREV; i++) {
        obs[POLICY_N_SENSORS + i] = onehot[i] ? 1.0f : 0.0f;
    }
    const policy_status_t st = policy_forward_f32(obs, a, out);
    return bad ? POLICY_OK_SANITIZED : st;
#else
    (void)mem;
    return policy_forward_f32(obs, a, out);
#endif
}

/* The second half: policy_step_commit, the shield checking the ranges as the float entry rounds
 * them (NaN / < 0 -> 0, > d_max -> d_max, (int)(x + 0.5f)). */
static uint8_t policy_step_f32_commit(policy_memory_t *mem, const policy_shield_t *shield,
                                      const float sensors[POLICY_N_SENSORS], uint8_t a,
                                      const policy_out_t out[POLICY_N_OUTPUTS])
{
    int16_t ranges[POLICY_N_RANGES];
    if (shield) {
        for (int i = 0; i < POLICY_N_RANGES; i++) {
            float x = sensors[i];
            if (!(x >= 0.0f)) { /* NaN or negative */
                x = 0.0f;
            } else if (x > (float)POLICY_D_MAX_PX) {
                x = (float)POLICY_D_MAX_PX;
            }
            ranges[i] = (int16_t)(x + 0.5f); /* in [0.5, d_max + 0.5]: truncation rounds half up */
        }
    }
    return policy_step_commit(mem, shield, ranges, a, out);
}

/* One argmax float step (shield may be NULL). Pointers are checked by the callers. */
static policy_status_t policy_step_f32_one(policy_memory_t *mem, const policy_shield_t *shield,
                                           const float sensors[POLICY_N_SENSORS], uint8_t *action)
{
    uint8_t a = 0;
    policy_out_t out[POLICY_N_OUTPUTS];
    const policy_status_t st = policy_step_f32_forward(mem, sensors, &a, out);
    *action = policy_step_f32_commit(mem, shield, sensors, a, out);
    return st;
}

#if POLICY_N_OUTPUTS == 3
/* One drawn float step: the action as policy_sample_f32 draws it (rng_state nonzero, checked by the
 * callers; probs_q16 may be NULL). */
static policy_status_t policy_step_f32_draw(policy_memory_t *mem, const policy_shield_t *shield,
                                            const float sensors[POLICY_N_SENSORS], uint32_t *rng_state,
                                            uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    uint8_t a = 0;
    policy_out_t out[POLICY_N_OUTPUTS];
    const policy_status_t st = policy_step_f32_forward(mem, sensors, &a, out);
    a = policy_sample_head(out, rng_state, probs_q16);
    *action = policy_step_f32_commit(mem, shield, sensors, a, out);
    return st;
}
#endif

/* n argmax rows. */
static policy_status_t policy_step_f32_rows(policy_memory_t *mem, const policy_shield_t *shield, const float *sensors,
                                            size_t n, uint8_t *actions)
{
    policy_status_t st = POLICY_OK;
    for (size_t r = 0; r < n; r++) {
        const policy_status_t s = policy_step_f32_one(mem + r, shield, sensors + r * POLICY_N_SENSORS, actions + r);
        if (s != POLICY_OK) {
            st = s;
        }
    }
    return st;
}

policy_status_t policy_step_f32(policy_memory_t *mem, const float sensors[POLICY_N_SENSORS], uint8_t *action)
{
    if (!mem || !sensors || !action) {
        return POLICY_ERR_NULL;
    }
    return policy_step_f32_one(mem, 0, sensors, action);
}

policy_status_t policy_step_f32_batch(policy_memory_t *mem, const float *sensors, size_t n, uint8_t *actions)
{
    if (n == 0) {
        return POLICY_OK;
    }
    if (!mem || !sensors || !actions) {
        return POLICY_ERR_NULL;
    }
    return policy_step_f32_rows(mem, 0, sensors, n, actions);
}

#if POLICY_N_OUTPUTS == 3
policy_status_t policy_step_shielded_f32(policy_memory_t *mem, const policy_shield_t *shield,
                                         const float sensors[POLICY_N_SENSORS], uint8_t *action)
{
    if (!mem || !shield || !sensors || !action) {
        return POLICY_ERR_NULL;
    }
    return policy_step_f32_one(mem, shield, sensors, action);
}

policy_status_t policy_step_shielded_f32_batch(policy_memory_t *mem, const policy_shield_t *shield,
                                               const float *sensors, size_t n, uint8_t *actions)
{
    if (n == 0) {
        return POLICY_OK;
    }
    if (!mem || !shield || !sensors || !actions) {
        return POLICY_ERR_NULL;
    }
    return policy_step_f32_rows(mem, shield, sensors, n, actions);
}

policy_status_t policy_step_sample_f32(policy_memory_t *mem, const policy_shield_t *shield,
                                       const float sensors[POLICY_N_SENSORS], uint32_t *rng_state,
                                       uint8_t *action, uint32_t probs_q16[POLICY_N_OUTPUTS])
{
    const policy_status_t e = policy_step_sample_args(mem, sensors, rng_state, action);
    return e != POLICY_OK ? e : policy_step_f32_draw(mem, shield, sensors, rng_state, action, probs_q16);
}

policy_status_t policy_step_sample_f32_batch(policy_memory_t *mem, const policy_shield_t *shield,
                                             const float *sensors, size_t n, uint32_t *rng_states,
                                             uint8_t *actions, uint32_t *probs_q16)
{
    if (n == 0) {
        return POLICY_OK;
    }
    if (!mem || !sensors || !rng_states || !actions) {
        return POLICY_ERR_NULL;
    }
    for (size_t r = 0; r < n; r++) { /* every state first: on a zero one nothing is written */
        if (rng_states[r] == 0) {
            return POLICY_ERR_RNG_STATE;
        }
    }
    policy_status_t st = POLICY_OK;
    for (size_t r = 0; r < n; r++) {
        const policy_status_t s = policy_step_f32_draw(mem + r, shield, sensors + r * POLICY_N_SENSORS, rng_states + r,
                                                       actions + r, probs_q16 ? probs_q16 + r * POLICY_N_OUTPUTS : 0);
        if (s != POLICY_OK) {
            st = s;
        }
    }
    return st;
}

policy_status_t policy_step_escape_f32_batch(policy_memory_t *mem, const policy_shield_t *shield,
                                             const policy_escape_t *escape, policy_escape_state_t *states,
                                             const float *sensors, size_t n, uint8_t *actions)
{
    if (n == 0) {
        return POLICY_OK;
    }
    if (!mem || !escape || !states || !sensors || !actions) {
        return POLICY_ERR_NULL;
    }
    for (size_t r = 0; r < n; r++) { /* every state first: on a zero one nothing is written */
        if (states[r].rng == 0) {
            return POLICY_ERR_RNG_STATE;
        }
    }
    policy_status_t st = POLICY_OK;
    for (size_t r = 0; r < n; r++) {
        const float *x = sensors + r * POLICY_N_SENSORS;
        uint8_t a = 0;
        policy_out_t out[POLICY_N_OUTPUTS];
        const policy_status_t s = policy_step_f32_forward(mem + r, x, &a, out);
        const int drew = states[r].left != 0;
        if (drew) {
            a = policy_sample_draw(out, &states[r].rng);
        }
        actions[r] = policy_step_f32_commit(mem + r, shield, x, a, out);
        policy_escape_next(escape, states + r, drew, actions[r]);
        if (s != POLICY_OK) {
            st = s;
        }
    }
    return st;
}
#endif
#endif /* !POLICY_KIND_GENERIC */
