/* policy_shield.h: the ahead shield, an integer veto of "ahead" near sensed obstacles.
 *
 * Beam i (0..16) points at -90 + 11.25 i deg. With d = clamp(range_i, 0, 4096) px, its hit point
 * one step ahead is hx = (d * C_i + 2^13) >> 14, hy = (d * S_i + 2^13) >> 14 (C_i, S_i: cos, sin
 * in Q14), and ahead is clear when every beam has (hx - step)^2 + hy^2 > (radius + margin)^2.
 * export/shield.py is the executable specification (bit-exact; tests/test_shield.py).
 * Points between beams are not seen: a lower collision rate, not a proof of safety.
 * C99, no state, no floating point. Assumes arithmetic right shifts (as the rest of firmware_c). */
#ifndef POLICY_SHIELD_H
#define POLICY_SHIELD_H

#include <stdint.h>

#define POLICY_SHIELD_N_BEAMS 17

typedef struct policy_shield {
    int16_t step_px;   /* F1's step v_m (10 px in the paper's robot) */
    int16_t radius_px; /* robot radius (12 px) */
    int16_t margin_px; /* extra clearance kept (2 px) */
} policy_shield_t;

/* 1 if one step ahead keeps every sensed hit point farther than radius + margin, else 0. */
int policy_shield_ahead_clear(const policy_shield_t *shield, const int16_t ranges[POLICY_SHIELD_N_BEAMS]);

/* action, except an "ahead" (0) that is not clear: 1 (left) if prefer_left, else 2 (right). */
uint8_t policy_shield_apply(const policy_shield_t *shield, const int16_t ranges[POLICY_SHIELD_N_BEAMS],
                            uint8_t action, int prefer_left);

#endif
