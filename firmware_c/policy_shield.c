/* policy_shield.c: see policy_shield.h (spec: export/shield.py). */
#include "policy_shield.h"

/* round(2^14 * cos(-90 + 11.25 i deg)), round(2^14 * sin(...)), i = 0..16 (export/shield.py) */
static const int16_t shield_cos_q14[POLICY_SHIELD_N_BEAMS] = {
    0, 3196, 6270, 9102, 11585, 13623, 15137, 16069, 16384, 16069, 15137, 13623, 11585, 9102, 6270, 3196, 0};
static const int16_t shield_sin_q14[POLICY_SHIELD_N_BEAMS] = {
    -16384, -16069, -15137, -13623, -11585, -9102, -6270, -3196, 0,
    3196, 6270, 9102, 11585, 13623, 15137, 16069, 16384};

int policy_shield_ahead_clear(const policy_shield_t *shield, const int16_t ranges[POLICY_SHIELD_N_BEAMS])
{
    const int32_t lim = ((int32_t)shield->radius_px + shield->margin_px) *
                        ((int32_t)shield->radius_px + shield->margin_px);
    int i;
    for (i = 0; i < POLICY_SHIELD_N_BEAMS; ++i) {
        int32_t d = ranges[i];
        int32_t hx, hy;
        if (d < 0) {
            d = 0;
        } else if (d > 4096) {
            d = 4096;
        }
        hx = (d * shield_cos_q14[i] + (1 << 13)) >> 14;
        hy = (d * shield_sin_q14[i] + (1 << 13)) >> 14;
        hx -= shield->step_px;
        if (hx * hx + hy * hy <= lim) {
            return 0;
        }
    }
    return 1;
}

uint8_t policy_shield_apply(const policy_shield_t *shield, const int16_t ranges[POLICY_SHIELD_N_BEAMS],
                            uint8_t action, int prefer_left)
{
    if (action == 0u && !policy_shield_ahead_clear(shield, ranges)) {
        return prefer_left ? (uint8_t)1u : (uint8_t)2u;
    }
    return action;
}
