/*
 * policy_scan.h - laser scan -> the policy's 18 sensors (hand-written; stable).
 *
 * A planar laser scan (a ROS sensor_msgs/LaserScan, or what an MCU driver reads) and the goal in
 * the robot's frame become the 17 ranges d1..d17 (px, 1 px = 1 cm, [0, POLICY_D_MAX_PX]) and phi
 * (centidegrees, (-18000, 18000]) of policy.h's raw units, ready for policy_step_raw() and the other
 * *_raw entries. Frames (ROS REP 103): x ahead, y to the left, angles counter-clockwise from x, the
 * scan's origin at the robot's centre (a laser mounted with a yaw offset: add it to angle_min).
 *
 * Angles are binary angle units (BAM): 2^32 = one turn, so one unit is 360 / 2^32 deg and
 * arithmetic wraps modulo a turn for free. Ray j of a scan points at angle_min + j * angle_increment
 * (mod 2^32, evaluated as a running uint32 sum). POLICY_SCAN_BAM_FROM_MDEG(x) converts a constant in
 * millidegrees. The policy's beam i (0-based, d<i+1>) points at (i - 8) * 11.25 deg, i.e. at
 * (i - 8) * 2^27 BAM: 11.25 deg is exactly 1/32 turn. Its *sector* is every direction that rounds to
 * it: [centre - 5.625 deg, centre + 5.625 deg), i.e. sector(a) = ((a + 2^26) >> 27) & 31, beam
 * i = (sector + 8) & 31 when <= 16. The 17 sectors cover [-95.625, 95.625) deg; rays outside are
 * not used (a 270 deg or 360 deg scan's rear).
 *
 * Ranges (integer entry): uint16_t millimetres with three codes for what a float scan marks with
 * NaN and +-inf (ROS REP 117):
 *   POLICY_SCAN_NAN      0xFFFF  invalid measurement           -> the ray is not used
 *   POLICY_SCAN_POS_INF  0xFFFE  no return within range_max    -> range_max_mm (a lower bound of the
 *                                                                 true distance; d_max when the
 *                                                                 sensor sees that far)
 *   POLICY_SCAN_NEG_INF  0xFFFD  too close to measure          -> 0 mm (closer than range_min)
 *   0 .. 65532           finite: used when range_min_mm <= r <= range_max_mm, else the ray is not
 *                        used (LaserScan: values outside [range_min, range_max] are discarded; a
 *                        driver that writes 0 for "no echo" with range_min > 0 is discarded too).
 * A range_min_mm > range_max_mm makes every finite reading unusable (only +-inf codes count).
 *
 * Sector rule (POLICY_SCAN_SECTOR, set by the generated header policy_weights.h; make export
 * SCAN_SECTOR=min|nearest; default min):
 *   POLICY_SCAN_SECTOR_MIN      the minimum over the sector's usable rays (default: the closest
 *                               thing in the sector; thin obstacles between the policy's beams are
 *                               not missed)
 *   POLICY_SCAN_SECTOR_NEAREST  the usable ray nearest to the beam's direction (ties: the first ray
 *                               in scan order); the single-ray beam the policy was trained on
 * then px = min((mm + 5) / 10, POLICY_D_MAX_PX) (mm rounded half up to cm). A beam whose sector
 * holds no usable ray reads cfg->empty_px (clamped to [0, POLICY_D_MAX_PX]; 0 = unknown is
 * blocked, POLICY_D_MAX_PX = unknown is free), its bit i is set in *empty_beams, and the call
 * returns POLICY_OK_SANITIZED.
 *
 * phi (goal_x_mm, goal_y_mm: int32 mm in the robot's frame): atan2 in integer arithmetic (octant
 * reduction, the ratio normalized to 16 bits, a 129-entry arctangent table in 1/8 centidegree with
 * linear interpolation, rounded half up to centidegrees); |phi - atan2| <= 1 centidegree. The goal
 * at the origin: phi 0 and POLICY_OK_SANITIZED. -18000 is returned as 18000.
 *
 * Integer-only (no float type) except policy_scan_f32(), which exists in the float32 build only.
 * No heap, no global state; stack: two arrays of 17 uint32. Cost: one add, one shift, one compare
 * per ray outside the sectors, a few more inside (Cortex-M4 figures: firmware_c/target/README.md).
 * Spec: export/scan.py (numpy twin, bit for bit).
 */
#ifndef POLICY_SCAN_H
#define POLICY_SCAN_H

#include <stddef.h>
#include <stdint.h>

#include "policy.h"

/* The adapter maps a scan onto the paper layout's 17 sectors of 11.25 deg (+ phi). Another sensor
 * layout (POLICY_LAYOUT_PAPER 0) or the generic contract has no scan adapter: this header then
 * declares nothing and policy_scan.c compiles to nothing. */
#ifndef POLICY_LAYOUT_PAPER
#define POLICY_LAYOUT_PAPER 1 /* a header generated before sensor layouts */
#endif
#if POLICY_LAYOUT_PAPER && !POLICY_KIND_GENERIC
#define POLICY_SCAN_AVAILABLE 1
#else
#define POLICY_SCAN_AVAILABLE 0
#endif
#if POLICY_SCAN_AVAILABLE

#define POLICY_SCAN_NAN 0xFFFFu     /* invalid measurement (NaN): not used */
#define POLICY_SCAN_POS_INF 0xFFFEu /* no return within range_max (+inf) */
#define POLICY_SCAN_NEG_INF 0xFFFDu /* too close to measure (-inf) */
#define POLICY_SCAN_MM_MAX 65532u   /* largest finite range code (mm) */

#define POLICY_SCAN_SECTOR_MIN 0
#define POLICY_SCAN_SECTOR_NEAREST 1
#ifndef POLICY_SCAN_SECTOR
#define POLICY_SCAN_SECTOR POLICY_SCAN_SECTOR_MIN /* a header generated before the parameter */
#endif
#if POLICY_SCAN_SECTOR != POLICY_SCAN_SECTOR_MIN && POLICY_SCAN_SECTOR != POLICY_SCAN_SECTOR_NEAREST
#error "POLICY_SCAN_SECTOR must be POLICY_SCAN_SECTOR_MIN (0) or POLICY_SCAN_SECTOR_NEAREST (1)"
#endif

/* A constant angle in millidegrees -> BAM (uint32, mod one turn), rounded half away from zero. */
#define POLICY_SCAN_BAM_FROM_MDEG(mdeg) \
    ((uint32_t)(int64_t)(((int64_t)(mdeg) * 4294967296LL + ((mdeg) < 0 ? -180000LL : 180000LL)) / 360000LL))

/* The scan's geometry and limits (fixed per sensor on an MCU; per message in ROS). */
typedef struct policy_scan_config {
    uint32_t angle_min;       /* ray 0's direction, BAM (0 = ahead, counter-clockwise positive) */
    uint32_t angle_increment; /* between consecutive rays, BAM; a clockwise scan: 2^32 - step */
    uint16_t range_min_mm;    /* finite readings below are discarded */
    uint16_t range_max_mm;    /* finite readings above are discarded; the value of +inf */
    int16_t empty_px;         /* a beam without a usable ray reads this (clamped to [0, d_max]) */
} policy_scan_config_t;

#ifdef __cplusplus
extern "C" {
#endif

/* ranges_mm (n,) codes as above -> sensors (POLICY_N_SENSORS,) raw units: d1..d17 px, phi cdeg.
 * empty_beams (may be NULL): bit i set when beam i had no usable ray. n == 0: every beam empty.
 * NULL cfg / sensors, or NULL ranges_mm with n > 0 -> POLICY_ERR_NULL, nothing written.
 * POLICY_OK_SANITIZED when a beam was empty or the goal is the origin, else POLICY_OK. */
policy_status_t policy_scan_raw(const policy_scan_config_t *cfg, const uint16_t *ranges_mm, size_t n,
                                int32_t goal_x_mm, int32_t goal_y_mm, int16_t sensors[POLICY_N_SENSORS],
                                uint32_t *empty_beams);

/* phi of a goal (x ahead, y left; any int32 mm) in centidegrees, (-18000, 18000]; (0, 0) -> 0. */
int16_t policy_scan_phi_cdeg(int32_t goal_x_mm, int32_t goal_y_mm);

#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32 && !defined(POLICY_NO_FLOAT_API)
/* The float32 build only: a ROS LaserScan's own fields (metres, radians), converted in float32 to
 * the integer entry's units and then exactly policy_scan_raw():
 *   range r: NaN -> POLICY_SCAN_NAN, +inf -> POLICY_SCAN_POS_INF, -inf -> POLICY_SCAN_NEG_INF,
 *            finite < 0 -> POLICY_SCAN_NAN, else m = r * 1000.0f; m >= 65531.5f -> 65532,
 *            else (uint16_t)(m + 0.5f)
 *   range_min, range_max: as a range, except NaN / -inf / < 0 -> 0 and +inf / NaN max -> 65532
 *   angle x (rad): bam = (uint32_t)(int64_t)(x * 683565248.0f) (2^32 / 2 pi in float32, truncated);
 *            a non-finite or |x * 683565248| >= 2^62 angle_min or angle_increment: no ray is used
 *   goal g (m): NaN -> 0; else v = g * 1000.0f clamped to [-2^31 + 128, 2^31 - 128],
 *            (int32_t)(v + (v < 0 ? -0.5f : 0.5f))
 *   empty_px as in the config. */
policy_status_t policy_scan_f32(const float *ranges_m, size_t n, float angle_min, float angle_increment,
                                float range_min, float range_max, float goal_x_m, float goal_y_m,
                                int16_t empty_px, int16_t sensors[POLICY_N_SENSORS], uint32_t *empty_beams);
#endif

#ifdef __cplusplus
}
#endif

#endif /* POLICY_SCAN_AVAILABLE */
#endif /* POLICY_SCAN_H */
