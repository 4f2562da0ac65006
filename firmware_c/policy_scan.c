/*
 * policy_scan.c - laser scan -> the policy's 18 sensors (policy_scan.h; spec export/scan.py).
 *
 * Integer-only except policy_scan_f32() (float32 build). No heap, no global mutable state.
 */
#include "policy_scan.h"

#define SCAN_N_BEAMS 17u
#define SCAN_NONE 0xFFFFFFFFu /* best[] of a beam no usable ray reached */
#define SCAN_HALF_SECTOR 0x04000000u /* 5.625 deg = 2^26 BAM */
#define SCAN_SECTOR_SHIFT 27u        /* 11.25 deg = 2^27 BAM */

#if !POLICY_SCAN_AVAILABLE
/* Another sensor layout than the paper's, or a generic model: no scan adapter (policy_scan.h). */
typedef int policy_scan_unavailable_t;
#else
#if POLICY_N_SENSORS != 18 || POLICY_D_MAX_PX > 6553
#error "policy_scan.c expects 17 ranges + phi and d_max <= 6553 px"
#endif

/* atan(k / 128) in 1/8 centidegree, k = 0..128: round_half_away(atan(k / 128) * 18000 / pi * 8)
 * (export/scan.py ATAN_TABLE computes the same numbers; tests/test_scan.py compares them). */
static const uint16_t scan_atan_q3[129] = {
    0, 358, 716, 1074, 1432, 1790, 2147, 2504, 2861, 3218, 3574, 3929, 4285, 4639, 4994, 5347,
    5700, 6052, 6404, 6755, 7105, 7454, 7802, 8149, 8496, 8841, 9186, 9529, 9871, 10212, 10552, 10891,
    11229, 11565, 11901, 12234, 12567, 12898, 13228, 13556, 13883, 14209, 14533, 14855, 15176, 15496, 15814, 16130,
    16445, 16758, 17069, 17379, 17688, 17994, 18299, 18602, 18904, 19203, 19501, 19797, 20092, 20385, 20676, 20965,
    21252, 21538, 21821, 22103, 22384, 22662, 22939, 23213, 23486, 23757, 24027, 24294, 24560, 24824, 25086, 25346,
    25604, 25861, 26116, 26369, 26620, 26869, 27117, 27363, 27607, 27849, 28090, 28328, 28565, 28801, 29034, 29266,
    29496, 29724, 29951, 30176, 30399, 30621, 30840, 31059, 31275, 31490, 31703, 31915, 32125, 32333, 32540, 32745,
    32949, 33151, 33351, 33550, 33748, 33943, 34138, 34331, 34522, 34712, 34900, 35087, 35272, 35457, 35639, 35820,
    36000};

int16_t policy_scan_phi_cdeg(int32_t goal_x_mm, int32_t goal_y_mm)
{
    uint32_t ax = goal_x_mm < 0 ? 0u - (uint32_t)goal_x_mm : (uint32_t)goal_x_mm;
    uint32_t ay = goal_y_mm < 0 ? 0u - (uint32_t)goal_y_mm : (uint32_t)goal_y_mm;
    uint32_t t, idx, v, c;
    const int swap = ay > ax;
    if (swap) {
        t = ax;
        ax = ay;
        ay = t;
    }
    if (ax == 0u) {
        return 0;
    }
    while (ax >= 65536u) { /* ay <= ax < 2^16 afterwards, so ay << 16 fits 32 bits */
        ax >>= 1;
        ay >>= 1;
    }
    while (ax < 32768u) {
        ax <<= 1;
        ay <<= 1;
    }
    t = (ay << 16) / ax; /* tan of the octant angle, Q16, [0, 65536] */
    idx = t >> 9;
    if (idx >= 128u) {
        v = scan_atan_q3[128];
    } else {
        const uint32_t lo = scan_atan_q3[idx], hi = scan_atan_q3[idx + 1u];
        v = lo + (((hi - lo) * (t & 511u) + 256u) >> 9);
    }
    if (swap) {
        v = 72000u - v; /* 90 deg - */
    }
    if (goal_x_mm < 0) {
        v = 144000u - v; /* 180 deg - */
    }
    c = (v + 4u) >> 3; /* 1/8 cdeg -> cdeg, half up */
    if (goal_y_mm < 0 && c != 18000u) {
        return (int16_t)(0 - (int32_t)c);
    }
    return (int16_t)c;
}

/* The per-call state: per beam the best value (mm) and, for the nearest rule, its offset. */
typedef struct {
    uint32_t best[SCAN_N_BEAMS];
#if POLICY_SCAN_SECTOR == POLICY_SCAN_SECTOR_NEAREST
    uint32_t off[SCAN_N_BEAMS];
#endif
    uint32_t lo, hi; /* usable finite readings: lo <= r <= hi */
} scan_acc_t;

static void scan_acc_init(scan_acc_t *s, uint32_t range_min_mm, uint32_t range_max_mm)
{
    unsigned i;
    for (i = 0; i < SCAN_N_BEAMS; ++i) {
        s->best[i] = SCAN_NONE;
#if POLICY_SCAN_SECTOR == POLICY_SCAN_SECTOR_NEAREST
        s->off[i] = SCAN_NONE;
#endif
    }
    s->lo = range_min_mm;
    s->hi = range_max_mm;
}

/* One ray: direction a (BAM), code r. */
static inline void scan_ray(scan_acc_t *s, uint32_t a, uint32_t r)
{
    const uint32_t beam = (((a + SCAN_HALF_SECTOR) >> SCAN_SECTOR_SHIFT) + 8u) & 31u;
    uint32_t mm;
    if (beam >= SCAN_N_BEAMS) {
        return;
    }
    if (r <= POLICY_SCAN_MM_MAX) {
        if (r < s->lo || r > s->hi) {
            return;
        }
        mm = r;
    } else if (r == POLICY_SCAN_POS_INF) {
        mm = s->hi;
    } else if (r == POLICY_SCAN_NEG_INF) {
        mm = 0u;
    } else {
        return; /* POLICY_SCAN_NAN */
    }
#if POLICY_SCAN_SECTOR == POLICY_SCAN_SECTOR_NEAREST
    {
        /* offset from the beam's centre (beam - 8) * 2^27: |int32| in [0, 2^26] */
        const uint32_t d = a - ((beam - 8u) << SCAN_SECTOR_SHIFT);
        const uint32_t off = (d & 0x80000000u) ? 0u - d : d;
        if (off < s->off[beam]) {
            s->off[beam] = off;
            s->best[beam] = mm;
        }
    }
#else
    if (mm < s->best[beam]) {
        s->best[beam] = mm;
    }
#endif
}

static policy_status_t scan_finish(const scan_acc_t *s, int16_t empty_px, int32_t gx, int32_t gy,
                                   int16_t sensors[POLICY_N_SENSORS], uint32_t *empty_beams)
{
    const int16_t fill = empty_px < 0 ? 0 : (empty_px > POLICY_D_MAX_PX ? (int16_t)POLICY_D_MAX_PX : empty_px);
    uint32_t empty = 0;
    unsigned i;
    for (i = 0; i < SCAN_N_BEAMS; ++i) {
        if (s->best[i] == SCAN_NONE) {
            sensors[i] = fill;
            empty |= 1u << i;
        } else {
            const uint32_t px = (s->best[i] + 5u) / 10u;
            sensors[i] = (int16_t)(px > (uint32_t)POLICY_D_MAX_PX ? (uint32_t)POLICY_D_MAX_PX : px);
        }
    }
    sensors[SCAN_N_BEAMS] = policy_scan_phi_cdeg(gx, gy);
    if (empty_beams) {
        *empty_beams = empty;
    }
    return (empty != 0u || (gx == 0 && gy == 0)) ? POLICY_OK_SANITIZED : POLICY_OK;
}

policy_status_t policy_scan_raw(const policy_scan_config_t *cfg, const uint16_t *ranges_mm, size_t n,
                                int32_t goal_x_mm, int32_t goal_y_mm, int16_t sensors[POLICY_N_SENSORS],
                                uint32_t *empty_beams)
{
    scan_acc_t s;
    uint32_t a, inc;
    size_t j;
    if (!cfg || !sensors || (!ranges_mm && n > 0u)) {
        return POLICY_ERR_NULL;
    }
    scan_acc_init(&s, cfg->range_min_mm, cfg->range_max_mm);
    a = cfg->angle_min;
    inc = cfg->angle_increment;
    for (j = 0; j < n; ++j) {
        scan_ray(&s, a, ranges_mm[j]);
        a += inc;
    }
    return scan_finish(&s, cfg->empty_px, goal_x_mm, goal_y_mm, sensors, empty_beams);
}

#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32 && !defined(POLICY_NO_FLOAT_API)

#define SCAN_FLT_MAX 3.40282347e38f
#define SCAN_BAM_PER_RAD 683565248.0f         /* 2^32 / (2 pi), rounded to float32 */
#define SCAN_TWO_62 4611686018427387904.0f    /* 2^62 */
#define SCAN_GOAL_MM_MAX 2147483520.0f        /* 2^31 - 128, exact in float32 */

static uint32_t scan_code_f32(float r)
{
    float m;
    if (r != r) {
        return POLICY_SCAN_NAN;
    }
    if (r > SCAN_FLT_MAX) {
        return POLICY_SCAN_POS_INF;
    }
    if (r < -SCAN_FLT_MAX) {
        return POLICY_SCAN_NEG_INF;
    }
    if (r < 0.0f) {
        return POLICY_SCAN_NAN;
    }
    m = r * 1000.0f;
    if (m >= 65531.5f) {
        return POLICY_SCAN_MM_MAX;
    }
    return (uint32_t)(m + 0.5f);
}

static uint32_t scan_limit_f32(float r, int is_max)
{
    const uint32_t c = scan_code_f32(r);
    if (c == POLICY_SCAN_POS_INF || (is_max && c == POLICY_SCAN_NAN)) {
        return POLICY_SCAN_MM_MAX;
    }
    return c > POLICY_SCAN_MM_MAX ? 0u : c;
}

/* 1 and *bam set when x is a usable angle */
static int scan_bam_f32(float x, uint32_t *bam)
{
    const float v = x * SCAN_BAM_PER_RAD;
    if (!(v < SCAN_TWO_62 && v > -SCAN_TWO_62)) { /* NaN, inf, or too large */
        return 0;
    }
    *bam = (uint32_t)(int64_t)v;
    return 1;
}

static int32_t scan_goal_f32(float g)
{
    float v;
    if (g != g) {
        return 0;
    }
    v = g * 1000.0f;
    v = v > SCAN_GOAL_MM_MAX ? SCAN_GOAL_MM_MAX : (v < -SCAN_GOAL_MM_MAX ? -SCAN_GOAL_MM_MAX : v);
    return (int32_t)(v + (v < 0.0f ? -0.5f : 0.5f));
}

policy_status_t policy_scan_f32(const float *ranges_m, size_t n, float angle_min, float angle_increment,
                                float range_min, float range_max, float goal_x_m, float goal_y_m,
                                int16_t empty_px, int16_t sensors[POLICY_N_SENSORS], uint32_t *empty_beams)
{
    scan_acc_t s;
    uint32_t a = 0, inc = 0;
    if (!sensors || (!ranges_m && n > 0u)) {
        return POLICY_ERR_NULL;
    }
    scan_acc_init(&s, scan_limit_f32(range_min, 0), scan_limit_f32(range_max, 1));
    if (scan_bam_f32(angle_min, &a) && scan_bam_f32(angle_increment, &inc)) {
        size_t j;
        for (j = 0; j < n; ++j) {
            scan_ray(&s, a, scan_code_f32(ranges_m[j]));
            a += inc;
        }
    }
    return scan_finish(&s, empty_px, scan_goal_f32(goal_x_m), scan_goal_f32(goal_y_m), sensors, empty_beams);
}

#endif
#endif /* POLICY_SCAN_AVAILABLE */
