/*
 * policy_fc_tile_avx2.h - the AVX2 layer kernel of the host batch path (x86-64 only; included by
 * policy_fc_tile.c, which calls it when the CPU has AVX2). The same integers as the reference
 * kernels; only the summation order of the int32 dot products differs (every partial sum is
 * inside the generator's proven bound, so the sums are identical).
 *
 * Per row, per group of 8 outputs: 8 accumulators of 8 int32 lanes; per 16 inputs one load of
 * x (16 int16) and per output one widening load of 16 weights (vpmovsxbw; int16 weights: plain
 * load) and one vpmaddwd + vpaddd. The 8 x 8 lanes are reduced to one vector of 8 sums
 * (vphaddd tree), the bias added and the 8 outputs requantized together (double rounding:
 * vpmuldq on even/odd lanes, bits 31..62 of x*m + 2^30, vpsravd rounding divide) or stored as
 * int32 accumulators (the last layer). x rows are zero-padded to a multiple of 16 (POLICY_TILE_LD),
 * so a weight chunk may run into the next weight row (adding zeros) as long as it stays inside
 * the layer's array; the rest and outputs past the last multiple of 8 take the scalar path.
 */
#ifndef POLICY_FC_TILE_AVX2_H
#define POLICY_FC_TILE_AVX2_H

#include <immintrin.h>

#define POLICY_AVX2 __attribute__((target("avx2")))

/* 8 int32 sums of acc[0..7] (each the sum of its 8 lanes), in order. */
POLICY_AVX2 static inline __m256i policy_avx2_reduce8(const __m256i acc[8])
{
    const __m256i h01 = _mm256_hadd_epi32(acc[0], acc[1]);
    const __m256i h23 = _mm256_hadd_epi32(acc[2], acc[3]);
    const __m256i h45 = _mm256_hadd_epi32(acc[4], acc[5]);
    const __m256i h67 = _mm256_hadd_epi32(acc[6], acc[7]);
    const __m256i h0123 = _mm256_hadd_epi32(h01, h23); /* [0 1 2 3 | 0 1 2 3] (lane halves) */
    const __m256i h4567 = _mm256_hadd_epi32(h45, h67);
    const __m256i lo = _mm256_permute2x128_si256(h0123, h4567, 0x20);
    const __m256i hi = _mm256_permute2x128_si256(h0123, h4567, 0x31);
    return _mm256_add_epi32(lo, hi);
}

/* mbqm_double(a, m, e) on 8 lanes, == policy_mbqm_double lane by lane. */
POLICY_AVX2 static inline __m256i policy_avx2_mbqm_double(__m256i a, __m256i m, __m256i e)
{
    const __m256i zero = _mm256_setzero_si256();
    const __m256i left = _mm256_max_epi32(e, zero);
    const __m256i right = _mm256_max_epi32(_mm256_sub_epi32(zero, e), zero);
    const __m256i x = _mm256_sllv_epi32(a, left);
    const __m256i nudge = _mm256_set1_epi64x((long long)1 << 30);
    const __m256i pe = _mm256_add_epi64(_mm256_mul_epi32(x, m), nudge); /* lanes 0, 2, 4, 6 */
    const __m256i po = _mm256_add_epi64(_mm256_mul_epi32(_mm256_srli_epi64(x, 32), _mm256_srli_epi64(m, 32)), nudge);
    /* bits 31..62 of each product: even lanes shifted down into the low half, odd lanes up into the high half */
    __m256i t = _mm256_blend_epi32(_mm256_srli_epi64(pe, 31), _mm256_slli_epi64(po, 1), 0xAA);
    const __m256i imin = _mm256_set1_epi32(INT32_MIN);
    const __m256i sat = _mm256_and_si256(_mm256_cmpeq_epi32(x, imin), _mm256_cmpeq_epi32(m, imin));
    t = _mm256_blendv_epi8(t, _mm256_set1_epi32(INT32_MAX), sat);
    const __m256i mask = _mm256_sub_epi32(_mm256_sllv_epi32(_mm256_set1_epi32(1), right), _mm256_set1_epi32(1));
    /* thr = (mask >> 1) + (t < 0): cmpgt gives -1 where t < 0 */
    const __m256i thr = _mm256_sub_epi32(_mm256_srli_epi32(mask, 1), _mm256_cmpgt_epi32(zero, t));
    const __m256i up = _mm256_cmpgt_epi32(_mm256_and_si256(t, mask), thr);
    return _mm256_sub_epi32(_mm256_srav_epi32(t, right), up);
}

/* 16 weights of row w at i, as 16 int16 (int8 rows widened; int16 rows loaded). */
#define POLICY_AVX2_W(WIDE, w8, w16, i)                                                        \
    ((WIDE) ? _mm256_loadu_si256((const __m256i *)(const void *)((w16) + (i)))               \
            : _mm256_cvtepi8_epi16(_mm_loadu_si128((const __m128i *)(const void *)((w8) + (i)))))
#define POLICY_AVX2_MAC(j) a##j = _mm256_add_epi32(a##j, _mm256_madd_epi16(POLICY_AVX2_W(wide, w8 + j * n, w16 + j * n, i), xv))

/* One row x (n_in int16) through one layer: y (int16, requantized) or acc (int32) when y is NULL.
 * wide: the layer has int16 weights (a compile-time constant at each call). */
POLICY_AVX2 static inline __attribute__((always_inline)) void
policy_avx2_row(const policy_fc_q_params_t *p, const int wide, const int16_t *x, int16_t *y, int32_t *acc)
{
    const int32_t n = p->n_in;
    const int32_t n_pad = (n + 15) & ~15; /* x[n..n_pad) is zero (policy_fc_tile.c pads every row) */
    int32_t o = 0;
    for (; o + 8 <= p->n_out; o += 8) {
        const int8_t *w8 = wide ? 0 : p->w + o * n;
        const int16_t *w16 = wide ? p->w16 + o * n : 0;
        /* A chunk reaching past a weight row reads the next row's weights (times x = 0: adds 0);
         * only where that stays inside the layer's array, else the tail is summed apart. */
        const int32_t n16 = (o + 7) * n + n_pad <= p->n_out * n ? n_pad : n & ~15;
        __m256i a0 = _mm256_setzero_si256(), a1 = a0, a2 = a0, a3 = a0, a4 = a0, a5 = a0, a6 = a0, a7 = a0;
        for (int32_t i = 0; i < n16; i += 16) {
            const __m256i xv = _mm256_loadu_si256((const __m256i *)(const void *)(x + i));
            POLICY_AVX2_MAC(0);
            POLICY_AVX2_MAC(1);
            POLICY_AVX2_MAC(2);
            POLICY_AVX2_MAC(3);
            POLICY_AVX2_MAC(4);
            POLICY_AVX2_MAC(5);
            POLICY_AVX2_MAC(6);
            POLICY_AVX2_MAC(7);
        }
        const __m256i parts[8] = {a0, a1, a2, a3, a4, a5, a6, a7};
        __m256i sums = _mm256_add_epi32(policy_avx2_reduce8(parts),
                                        _mm256_loadu_si256((const __m256i *)(const void *)(p->bias + o)));
        if (n16 < n) { /* inputs past the last multiple of 16 (last group of a layer only) */
            int32_t tail[8];
            for (int j = 0; j < 8; j++) {
                int32_t s = 0;
                for (int32_t i = n16; i < n; i++) {
                    s += (wide ? (int32_t)w16[j * n + i] : (int32_t)w8[j * n + i]) * x[i];
                }
                tail[j] = s;
            }
            sums = _mm256_add_epi32(sums, _mm256_loadu_si256((const __m256i *)(const void *)tail));
        }
        if (!y) {
            _mm256_storeu_si256((__m256i *)(void *)(acc + o), sums);
            continue;
        }
#if POLICY_ROUNDING_SINGLE
        int32_t s8[8];
        _mm256_storeu_si256((__m256i *)(void *)s8, sums);
        for (int j = 0; j < 8; j++) {
            const int32_t v = s8[j] >= 0 ? policy_mbqm_single(s8[j], policy_mult(p->m_pos[o + j]), p->e_pos[o + j])
                                         : policy_mbqm_single(s8[j], policy_mult(p->m_neg[o + j]), p->e_neg[o + j]);
            y[o + j] = (int16_t)policy_clamp_i32(p->z_out + v, POLICY_QMIN, POLICY_QMAX);
        }
#else
        const __m256i neg = _mm256_cmpgt_epi32(_mm256_setzero_si256(), sums);
        /* M = m16 * 2^16 (policy_mult) */
        const __m256i m = _mm256_slli_epi32(
            _mm256_blendv_epi8(_mm256_cvtepi16_epi32(_mm_loadu_si128((const __m128i *)(const void *)(p->m_pos + o))),
                               _mm256_cvtepi16_epi32(_mm_loadu_si128((const __m128i *)(const void *)(p->m_neg + o))), neg),
            16);
        const __m256i e = _mm256_blendv_epi8(
            _mm256_cvtepi8_epi32(_mm_loadl_epi64((const __m128i *)(const void *)(p->e_pos + o))),
            _mm256_cvtepi8_epi32(_mm_loadl_epi64((const __m128i *)(const void *)(p->e_neg + o))), neg);
        __m256i q = _mm256_add_epi32(_mm256_set1_epi32(p->z_out), policy_avx2_mbqm_double(sums, m, e));
        q = _mm256_min_epi32(_mm256_max_epi32(q, _mm256_set1_epi32(POLICY_QMIN)), _mm256_set1_epi32(POLICY_QMAX));
        /* 8 int32 in [QMIN, QMAX] -> 8 int16 (packs does not saturate inside that range) */
        const __m256i pk = _mm256_permute4x64_epi64(_mm256_packs_epi32(q, q), 0x08);
        _mm_storeu_si128((__m128i *)(void *)(y + o), _mm256_castsi256_si128(pk));
#endif
    }
    for (; o < p->n_out; o++) { /* outputs past the last multiple of 8 */
        int32_t s = p->bias[o];
        for (int32_t i = 0; i < n; i++) {
            s += (wide ? (int32_t)p->w16[o * n + i] : (int32_t)p->w[o * n + i]) * x[i];
        }
        if (!y) {
            acc[o] = s;
        } else {
            const int32_t v = s >= 0 ? policy_mbqm(s, policy_mult(p->m_pos[o]), p->e_pos[o])
                                     : policy_mbqm(s, policy_mult(p->m_neg[o]), p->e_neg[o]);
            y[o] = (int16_t)policy_clamp_i32(p->z_out + v, POLICY_QMIN, POLICY_QMAX);
        }
    }
}

/* nr rows: y (nr, ldy) requantized, or acc (nr, lda) int32 when y is NULL. */
POLICY_AVX2 static void policy_fc_rows_avx2(const policy_fc_q_params_t *p, const int16_t *x, int32_t ldx, int32_t nr,
                                            int16_t *y, int32_t ldy, int32_t *acc, int32_t lda)
{
    for (int32_t r = 0; r < nr; r++) {
        if (p->w16) {
            policy_avx2_row(p, 1, x + r * ldx, y ? y + r * ldy : 0, acc ? acc + r * lda : 0);
        } else {
            policy_avx2_row(p, 0, x + r * ldx, y ? y + r * ldy : 0, acc ? acc + r * lda : 0);
        }
    }
}

#endif /* POLICY_FC_TILE_AVX2_H */
