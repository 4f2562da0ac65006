/*
 * policy_prep_avx2.h - the input step of the integer entries on the host SIMD paths (x86-64; included by
 * policy.c in host builds, run on every path from avx2 up): policy_sanitize_raw and policy_quantize_input
 * of whole rows, the same integers and the same "sanitized" flag, eight inputs per int32 vector:
 *   s = min(max(raw, lo[i]), hi[i])         the entry domain of input i (policy_prep_domain)
 *   phi: s - 36000 if s > 18000, s + 36000 if s <= -18000   (its lanes only; its domain is all of int16)
 *   changed |= s != raw                     (any lane of any row)
 *   q = saturate_int16(s << shift[i])       vpsllvd, then vpackssdw: clamp(s * 2^k, -32768, 32767)
 * Lanes past POLICY_N_INPUTS have the domain [0, 0] and load zeros: they change nothing and are not stored.
 */
#ifndef POLICY_PREP_AVX2_H
#define POLICY_PREP_AVX2_H

#include <immintrin.h>
#include <string.h>

#define POLICY_PREP_CHUNKS ((POLICY_N_INPUTS + 7) / 8)
#define POLICY_PREP_LANES (POLICY_PREP_CHUNKS * 8)
#define POLICY_PREP_TAIL (POLICY_N_INPUTS - (POLICY_PREP_CHUNKS - 1) * 8) /* inputs of the last chunk, 1..8 */

typedef struct policy_prep_tab {
    int32_t lo[POLICY_PREP_LANES], hi[POLICY_PREP_LANES], shift[POLICY_PREP_LANES], wrap[POLICY_PREP_LANES];
} policy_prep_tab_t;

/* The lanes' constants: policy_sanitize_raw's domain of each input (phi: no clamp, wrap = -1), its shift.
 * Unrolled whole, the tables are constants of the caller (no loop per call). */
static inline __attribute__((always_inline)) void policy_prep_domain(policy_prep_tab_t *t)
{
#pragma GCC unroll 256
    for (int i = 0; i < POLICY_PREP_LANES; i++) {
        int32_t lo = 0, hi = 0, wrap = 0;
        if (i < POLICY_N_INPUTS) {
#if POLICY_KIND_GENERIC
            lo = policy_in_raw_lo[i];
            hi = policy_in_raw_hi[i];
#else
            if (i < POLICY_N_RANGES) {
                hi = POLICY_D_MAX_PX;
            } else if (i >= POLICY_N_SENSORS) {
                hi = 1; /* memory one-hots */
            }
#if POLICY_HAS_PHI
            if (i == POLICY_PHI_INDEX) {
                lo = INT16_MIN;
                hi = INT16_MAX;
                wrap = -1;
            }
#endif
#if POLICY_HAS_GOAL_DIST
            if (i == POLICY_GOAL_INDEX) {
                hi = POLICY_GOAL_DIST_MAX_PX;
            }
#endif
#endif
        }
        t->lo[i] = lo;
        t->hi[i] = hi;
        t->wrap[i] = wrap;
        t->shift[i] = i < POLICY_N_INPUTS ? policy_in_shift[i] : 0;
    }
}

/* nr rows of obs (POLICY_N_INPUTS int16 each, contiguous) -> q (nr, ldq), POLICY_N_INPUTS int16 per row
 * (nothing past them written). Returns 1 if any input of any row was sanitized. */
__attribute__((target("avx2"))) static int policy_prep_rows_avx2(const int16_t *obs, int32_t nr, int16_t *q,
                                                                int32_t ldq)
{
    policy_prep_tab_t t;
    policy_prep_domain(&t);
    __m256i lo[POLICY_PREP_CHUNKS], hi[POLICY_PREP_CHUNKS], sh[POLICY_PREP_CHUNKS], wm[POLICY_PREP_CHUNKS];
    for (int c = 0; c < POLICY_PREP_CHUNKS; c++) {
        lo[c] = _mm256_loadu_si256((const __m256i *)(const void *)(t.lo + 8 * c));
        hi[c] = _mm256_loadu_si256((const __m256i *)(const void *)(t.hi + 8 * c));
        sh[c] = _mm256_loadu_si256((const __m256i *)(const void *)(t.shift + 8 * c));
        wm[c] = _mm256_loadu_si256((const __m256i *)(const void *)(t.wrap + 8 * c));
    }
    __m256i diff = _mm256_setzero_si256();
    for (int32_t r = 0; r < nr; r++) {
        const int16_t *x = obs + (size_t)r * POLICY_N_INPUTS;
        int16_t *y = q + (size_t)r * (size_t)ldq;
        for (int c = 0; c < POLICY_PREP_CHUNKS; c++) {
            const int last = c == POLICY_PREP_CHUNKS - 1;
            __m128i v16;
            if (last && POLICY_PREP_TAIL < 8) { /* a short last chunk: never read past the row */
                int16_t tmp[8] = {0};
                memcpy(tmp, x + 8 * c, POLICY_PREP_TAIL * sizeof *tmp);
                v16 = _mm_loadu_si128((const __m128i *)(const void *)tmp);
            } else {
                v16 = _mm_loadu_si128((const __m128i *)(const void *)(x + 8 * c));
            }
            const __m256i v = _mm256_cvtepi16_epi32(v16);
            __m256i s = _mm256_min_epi32(_mm256_max_epi32(v, lo[c]), hi[c]);
#if !POLICY_KIND_GENERIC && POLICY_HAS_PHI
            const __m256i twice = _mm256_set1_epi32(2 * POLICY_PHI_RAW_MAX);
            const __m256i above = _mm256_and_si256(_mm256_cmpgt_epi32(s, _mm256_set1_epi32(POLICY_PHI_RAW_MAX)), wm[c]);
            const __m256i below =
                _mm256_and_si256(_mm256_cmpgt_epi32(_mm256_set1_epi32(1 - POLICY_PHI_RAW_MAX), s), wm[c]);
            s = _mm256_add_epi32(_mm256_sub_epi32(s, _mm256_and_si256(above, twice)), _mm256_and_si256(below, twice));
#else
            (void)wm;
#endif
            diff = _mm256_or_si256(diff, _mm256_xor_si256(s, v));
            const __m256i sq = _mm256_sllv_epi32(s, sh[c]);
            const __m128i q16 = _mm_packs_epi32(_mm256_castsi256_si128(sq), _mm256_extracti128_si256(sq, 1));
            if (last && POLICY_PREP_TAIL < 8) {
                int16_t tmp[8];
                _mm_storeu_si128((__m128i *)(void *)tmp, q16);
                memcpy(y + 8 * c, tmp, POLICY_PREP_TAIL * sizeof *tmp);
            } else {
                _mm_storeu_si128((__m128i *)(void *)(y + 8 * c), q16);
            }
        }
    }
    return !_mm256_testz_si256(diff, diff);
}

#endif /* POLICY_PREP_AVX2_H */
