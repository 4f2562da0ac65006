/* policy_shield.h: the ahead shield, an integer veto of "ahead" near sensed obstacles.
 *
 * Beam i (0..16) points at -90 + 11.25 i deg. With d = clamp(range_i, 0, 4096) px, its hit point
 * one step ahead is hx = (d * C_i + 2^13) >> 14, hy = (d * S_i + 2^13) >> 14 (C_i, S_i: cos, sin
 * in Q14), and ahead is clear when every beam has (hx - step)^2 + hy^2 > (radius + margin)^2, exact for
 * every int16 parameter (32-bit arithmetic only; |radius + margin| clamped where its square exceeds
 * every hit point's).
 * world/shield.py is the executable specification (bit-exact; tests/test_shield.py).
 * Points between beams are not seen: a lower collision rate, not a proof of safety.
 * Header-only (static inline: no extra source file to link), C99, no state, no floating point.
 * Assumes arithmetic right shifts (as the rest of firmware_c). policy.h includes it; the step
 * entries policy_step_shielded_* apply it between the network and the memory.
 *
 * Other sensor layouts: a header that defines POLICY_SHIELD_COS_Q14_INIT (make export writes it for
 * every layout but the paper's) supplies the front beams instead: POLICY_SHIELD_N_BEAMS of them,
 * the beams with |angle| <= 90 deg (POLICY_SHIELD_BEAM_IDX_INIT: their indices among the
 * POLICY_SHIELD_N_RANGES ranges), with round(2^14 cos), round(2^14 sin) of their angles; the rule
 * is the same on those beams. Without it: the paper's 17 beams below. */
#ifndef POLICY_SHIELD_H
#define POLICY_SHIELD_H

#include <stdint.h>

#ifdef POLICY_SHIELD_COS_Q14_INIT
#define POLICY_SHIELD_N_RANGES POLICY_N_BEAMS
#else
#define POLICY_SHIELD_N_BEAMS 17
#define POLICY_SHIELD_N_RANGES 17
#endif

typedef struct policy_shield {
    int16_t step_px;   /* F1's step v_m (10 px in the paper's robot) */
    int16_t radius_px; /* robot radius (12 px) */
    int16_t margin_px; /* extra clearance kept (2 px) */
} policy_shield_t;

/* 1 if one step ahead keeps every sensed hit point farther than radius + margin, else 0. */
static inline int policy_shield_ahead_clear(const policy_shield_t *shield,
                                            const int16_t ranges[POLICY_SHIELD_N_RANGES])
{
#ifdef POLICY_SHIELD_COS_Q14_INIT
    static const int16_t c_q14[POLICY_SHIELD_N_BEAMS] = POLICY_SHIELD_COS_Q14_INIT;
    static const int16_t s_q14[POLICY_SHIELD_N_BEAMS] = POLICY_SHIELD_SIN_Q14_INIT;
    static const int16_t beam[POLICY_SHIELD_N_BEAMS] = POLICY_SHIELD_BEAM_IDX_INIT;
#define POLICY_SHIELD_RANGE(i) ranges[beam[i]]
#else
    /* round(2^14 cos(-90 + 11.25 i deg)), round(2^14 sin(...)), i = 0..16 (world/shield.py) */
    static const int16_t c_q14[POLICY_SHIELD_N_BEAMS] = {
        0, 3196, 6270, 9102, 11585, 13623, 15137, 16069, 16384, 16069, 15137, 13623, 11585, 9102, 6270, 3196, 0};
    static const int16_t s_q14[POLICY_SHIELD_N_BEAMS] = {
        -16384, -16069, -15137, -13623, -11585, -9102, -6270, -3196, 0,
        3196, 6270, 9102, 11585, 13623, 15137, 16069, 16384};
#define POLICY_SHIELD_RANGE(i) ranges[i]
#endif
    /* Each beam's dist2 fits int32: |hx| <= 4096 + 32768, |hy| <= 4096, so hx^2 + hy^2 <=
     * 1,375,731,712 < 2^31. |radius + margin| (<= 65536 for int16 parameters) is clamped to 46341,
     * whose square (2,147,488,281) is above every dist2 and fits uint32: the same comparison. */
    int32_t r = (int32_t)shield->radius_px + shield->margin_px;
    if (r < 0) {
        r = -r;
    }
    if (r > 46341) {
        r = 46341;
    }
    const uint32_t r2 = (uint32_t)r * (uint32_t)r;
    int i;
    for (i = 0; i < POLICY_SHIELD_N_BEAMS; ++i) {
        int32_t d = POLICY_SHIELD_RANGE(i);
        int32_t hx, hy;
        if (d < 0) {
            d = 0;
        } else if (d > 4096) {
            d = 4096;
        }
        hx = ((d * c_q14[i] + (1 << 13)) >> 14) - shield->step_px;
        hy = (d * s_q14[i] + (1 << 13)) >> 14;
        if ((uint32_t)(hx * hx + hy * hy) <= r2) {
            return 0;
        }
    }
    return 1;
#undef POLICY_SHIELD_RANGE
}

/* action, except an "ahead" (0) that is not clear: 1 (left) if prefer_left, else 2 (right). */
static inline uint8_t policy_shield_apply(const policy_shield_t *shield, const int16_t ranges[POLICY_SHIELD_N_RANGES],
                                          uint8_t action, int prefer_left)
{
    if (action == 0u && !policy_shield_ahead_clear(shield, ranges)) {
        return prefer_left ? (uint8_t)1u : (uint8_t)2u;
    }
    return action;
}

#endif
