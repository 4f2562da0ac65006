/*
 * policy_fc_tile_avx2.h - the AVX2 kernels of the host path (x86-64 only; included by
 * policy_fc_tile.c, which calls them on the avx2 path): the one-row layer kernel below and the
 * whole-network batch kernel policy_net_avx2 further down. The same integers as the reference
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

/* mbqm_single(a, m, e) on 8 lanes, == policy_mbqm_single lane by lane: (a * M + 2^(30 - e)) >> (31 - e)
 * in int64, even and odd lanes apart (vpmuldq takes the low half of each 64-bit lane); AVX2 has no
 * 64-bit arithmetic shift, so the logical one is OR-ed with the sign bits shifted in. */
POLICY_AVX2 static inline __m256i policy_avx2_sra64(__m256i v, __m256i s)
{
    const __m256i neg = _mm256_cmpgt_epi64(_mm256_setzero_si256(), v);
    return _mm256_or_si256(_mm256_srlv_epi64(v, s), _mm256_sllv_epi64(neg, _mm256_sub_epi64(_mm256_set1_epi64x(64), s)));
}

POLICY_AVX2 static inline __m256i policy_avx2_mbqm_single(__m256i a, __m256i m, __m256i e)
{
    const __m256i s = _mm256_sub_epi32(_mm256_set1_epi32(31), e);
    const __m256i one64 = _mm256_set1_epi64x(1);
    const __m256i se = _mm256_and_si256(s, _mm256_set1_epi64x(0xFFFFFFFFLL));
    const __m256i so = _mm256_srli_epi64(s, 32);
    const __m256i pe = policy_avx2_sra64(
        _mm256_add_epi64(_mm256_mul_epi32(a, m), _mm256_sllv_epi64(one64, _mm256_sub_epi64(se, one64))), se);
    const __m256i po = policy_avx2_sra64(
        _mm256_add_epi64(_mm256_mul_epi32(_mm256_srli_epi64(a, 32), _mm256_srli_epi64(m, 32)),
                         _mm256_sllv_epi64(one64, _mm256_sub_epi64(so, one64))),
        so);
    return _mm256_blend_epi32(pe, _mm256_slli_epi64(po, 32), 0xAA);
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

/* ---------------------------------------------------------------------------------------------
 * policy_net_avx2: the whole network on a tile of up to POLICY_WIDE_ROWS (32) rows, rows in lanes
 * (the AVX2 form of policy_fc_tile_avx512.h). Activations are int32 words, each a pair of int16
 * inputs of one row (x[r][2p] low, x[r][2p+1] high), at act[p * 32 + r]: one ymm is one input pair
 * of 8 rows. A layer's weights are int32 pairs (w[o][2p] low, w[o][2p+1] high) at wp[o * np + p]
 * (np = (n_in + 1) / 2, an odd row ends with a zero): one broadcast and one vpmaddwd give 8 rows x 2
 * products, summed with vpaddd: no horizontal sums. Here the pairs are widened from the layer's
 * int8 (or int16) rows once per tile into a stack buffer; policy_fc_packed.h's policy_pk_tile_avx2
 * runs the same blocks on pairs packed once per process. A block of K outputs (6, 4, 2, 1) over 16
 * rows keeps 2K accumulators; per input pair: 2 loads of x, K broadcasts, 2K vpmaddwd + vpaddd.
 * The 8 accumulators of an output are requantized together (policy_avx2_requant: the contract's
 * arithmetic lane by lane, both roundings; or, on a layer packed with policy_avx2_rq_t constants,
 * policy_avx2_requant_rq) and two outputs packed into the next layer's pairs.
 */

/* clamp(z + mbqm(a, M, e)) of 8 accumulators of one output: M, e those of a >= 0 (mp, ep) or a < 0. */
POLICY_AVX2 static inline __m256i policy_avx2_requant(__m256i a, int32_t mp, int32_t ep, int32_t mn, int32_t en,
                                                     int32_t z)
{
    const __m256i neg = _mm256_cmpgt_epi32(_mm256_setzero_si256(), a);
    const __m256i m = _mm256_blendv_epi8(_mm256_set1_epi32(mp), _mm256_set1_epi32(mn), neg);
    const __m256i e = _mm256_blendv_epi8(_mm256_set1_epi32(ep), _mm256_set1_epi32(en), neg);
#if POLICY_ROUNDING_SINGLE
    const __m256i v = policy_avx2_mbqm_single(a, m, e);
#else
    const __m256i v = policy_avx2_mbqm_double(a, m, e);
#endif
    const __m256i q = _mm256_add_epi32(_mm256_set1_epi32(z), v);
    return _mm256_min_epi32(_mm256_max_epi32(q, _mm256_set1_epi32(POLICY_QMIN)), _mm256_set1_epi32(POLICY_QMAX));
}

/* The requantization of one output in 16-bit multiplies (policy_avx2_rq_t: built once per process by
 * policy_pk_rq_build, which proves the conditions below for every output of the layer, else the layer
 * keeps policy_avx2_requant). With M = m16 * 2^16, 0 <= m16 <= 32767, and s the sign (a >= 0 / a < 0):
 *   double (e <= 0, r = -e, |a| < 2^30): srdhm(a, M) = floor((a m16 + 2^14) / 2^15)
 *          = ah m16 + floor((al m16 + 2^14) / 2^15), ah = a >> 15, al = a & 0x7FFF:
 *          vpmaddwd(ah, m16) (ah fits int16) + vpmulhrsw(al, m16) (al in [0, 2^15): no sign cases);
 *          rdbpot(t, r) + z = (t + nz) >> r, nz = (2^r - 1 + (s == +)) / 2 + z 2^r (ties away from
 *          zero: t has the sign of a, t == 0 gives z either way).
 *   single (e <= -2, r = -e - 1 >= 1): (a M + 2^(30-e)) >> (31-e) = (a m16 + 2^(r+15)) >> (r+16)
 *          = (ah m16 + floor(al m16 / 2^16) + 2^(r-1)) >> r, ah = a >> 16, al = a & 0xFFFF:
 *          vpmaddwd(ah, m16) + vpmulhuw(al, m16); nz = 2^(r-1) + z 2^r.
 * (m16 in the low half of a 32-bit lane, zero high half: both multiplies see only the low words.)
 * Every sum stays below 2^31 in magnitude (policy_pk_rq_build checks (|z| + 1) 2^r <= 2^30). */
typedef struct policy_avx2_rq {
    int32_t mp, mn;   /* m16 of a >= 0 / a < 0, as (uint16) m16 in the low half */
    int32_t nzp, nzn; /* nudge + z 2^r */
    int32_t rp, rn;   /* the final right shift r */
} policy_avx2_rq_t;

POLICY_AVX2 static inline __m256i policy_avx2_sel(__m256i pos, __m256i neg, __m256i a)
{
    /* vblendvps: the sign bit of each 32-bit lane of a picks neg */
    return _mm256_castps_si256(
        _mm256_blendv_ps(_mm256_castsi256_ps(pos), _mm256_castsi256_ps(neg), _mm256_castsi256_ps(a)));
}

/* The 16-bit requantization without its clamp, the constants as vectors (one output per lane, or one output
 * broadcast): policy_avx2_requant_rqv clamps to int32 lanes, policy_pk256t_pack (policy_fc_packed.h) to int16. */
POLICY_AVX2 static inline __m256i policy_avx2_requant_core(__m256i a, __m256i mp, __m256i mn, __m256i nzp, __m256i nzn,
                                                          __m256i rp, __m256i rn)
{
    const __m256i m = policy_avx2_sel(mp, mn, a);
#if POLICY_ROUNDING_SINGLE
    const __m256i hi = _mm256_madd_epi16(_mm256_srai_epi32(a, 16), m);
    const __m256i lo = _mm256_mulhi_epu16(_mm256_and_si256(a, _mm256_set1_epi32(0xFFFF)), m);
#else
    const __m256i hi = _mm256_madd_epi16(_mm256_srai_epi32(a, 15), m);
    const __m256i lo = _mm256_mulhrs_epi16(_mm256_and_si256(a, _mm256_set1_epi32(0x7FFF)), m);
#endif
    const __m256i t = _mm256_add_epi32(_mm256_add_epi32(hi, lo), policy_avx2_sel(nzp, nzn, a));
    return _mm256_srav_epi32(t, policy_avx2_sel(rp, rn, a));
}

POLICY_AVX2 static inline __m256i policy_avx2_requant_rqv(__m256i a, __m256i mp, __m256i mn, __m256i nzp, __m256i nzn,
                                                         __m256i rp, __m256i rn)
{
    const __m256i v = policy_avx2_requant_core(a, mp, mn, nzp, nzn, rp, rn);
    return _mm256_min_epi32(_mm256_max_epi32(v, _mm256_set1_epi32(POLICY_QMIN)), _mm256_set1_epi32(POLICY_QMAX));
}

POLICY_AVX2 static inline __m256i policy_avx2_requant_rq(__m256i a, const policy_avx2_rq_t *c)
{
    return policy_avx2_requant_rqv(a, _mm256_set1_epi32(c->mp), _mm256_set1_epi32(c->mn), _mm256_set1_epi32(c->nzp),
                                   _mm256_set1_epi32(c->nzn), _mm256_set1_epi32(c->rp), _mm256_set1_epi32(c->rn));
}

#define POLICY_AVX2_WIDE_PAIRS ((POLICY_MAX_WIDTH + 1) / 2)
/* y0 (output o, even) low, y1 (o + 1) high: int16 values in int32 lanes -> the next layer's pairs */
#define POLICY_AVX2_PACK(y0, y1) _mm256_blend_epi16((y0), _mm256_slli_epi32((y1), 16), 0xAA)
#define POLICY_AVX2_INIT(K, k) \
    __m256i a0##k = _mm256_set1_epi32(p->bias[o0 + ((k) < K ? (k) : K - 1)]), a1##k = a0##k; /* unused if k >= K */
#define POLICY_AVX2_MAC2(K, k)                                                                                    \
    if ((k) < K) {                                                                                                \
        const __m256i wv = _mm256_set1_epi32(w[(k) * np + i]);                                                    \
        a0##k = _mm256_add_epi32(a0##k, _mm256_madd_epi16(x0, wv));                                               \
        a1##k = _mm256_add_epi32(a1##k, _mm256_madd_epi16(x1, wv));                                               \
    }

/* One block of K outputs from o0 over the 16 rows of act from row h (0 or 16): act -> nxt (pairs) or out.
 * wp: the layer's pairs (np a row); rq: its policy_avx2_rq_t constants, or NULL (policy_avx2_requant). */
#define POLICY_AVX2_BLOCK(K)                                                                                      \
    POLICY_AVX2 static inline __attribute__((always_inline)) void policy_net_avx2_block##K(                      \
        const policy_fc_q_params_t *p, const int32_t *wp, int32_t np, const policy_avx2_rq_t *rq,                 \
        const int32_t *act, int32_t o0, int32_t *nxt, int32_t *out, int32_t ldo, int32_t h, int32_t nr)           \
    {                                                                                                             \
        POLICY_AVX2_INIT(K, 0) POLICY_AVX2_INIT(K, 1) POLICY_AVX2_INIT(K, 2)                                      \
        POLICY_AVX2_INIT(K, 3) POLICY_AVX2_INIT(K, 4) POLICY_AVX2_INIT(K, 5)                                      \
        const int32_t *w = wp + o0 * np;                                                                          \
        for (int32_t i = 0; i < np; i++) {                                                                        \
            const __m256i x0 = _mm256_loadu_si256((const __m256i *)(const void *)(act + i * POLICY_WIDE_ROWS + h)); \
            const __m256i x1 = _mm256_loadu_si256((const __m256i *)(const void *)(act + i * POLICY_WIDE_ROWS + h + 8)); \
            POLICY_AVX2_MAC2(K, 0) POLICY_AVX2_MAC2(K, 1) POLICY_AVX2_MAC2(K, 2)                                  \
            POLICY_AVX2_MAC2(K, 3) POLICY_AVX2_MAC2(K, 4) POLICY_AVX2_MAC2(K, 5)                                  \
        }                                                                                                         \
        const __m256i r0[6] = {a00, a01, a02, a03, a04, a05};                                                     \
        const __m256i r1[6] = {a10, a11, a12, a13, a14, a15};                                                     \
        if (!nxt) { /* last layer: int32 accumulators, rows h.. < nr */                                          \
            int32_t tmp[16] = {0}; /* (zeroed for the static checker, which cannot see the stores) */      \
            for (int k = 0; k < K; k++) {                                                                         \
                _mm256_storeu_si256((__m256i *)(void *)tmp, r0[k]);                                               \
                _mm256_storeu_si256((__m256i *)(void *)(tmp + 8), r1[k]);                                         \
                for (int32_t r = 0; r < 16 && h + r < nr; r++) {                                                  \
                    out[(h + r) * ldo + o0 + k] = tmp[r];                                                         \
                }                                                                                                 \
            }                                                                                                     \
            return;                                                                                               \
        }                                                                                                         \
        __m256i y0[K], y1[K];                                                                                     \
        for (int k = 0; k < K; k++) {                                                                             \
            const int32_t o = o0 + k;                                                                             \
            if (rq) {                                                                                             \
                y0[k] = policy_avx2_requant_rq(r0[k], rq + o);                                                    \
                y1[k] = policy_avx2_requant_rq(r1[k], rq + o);                                                    \
            } else {                                                                                              \
                const int32_t mp = policy_mult(p->m_pos[o]), mn = policy_mult(p->m_neg[o]);                       \
                y0[k] = policy_avx2_requant(r0[k], mp, p->e_pos[o], mn, p->e_neg[o], p->z_out);                   \
                y1[k] = policy_avx2_requant(r1[k], mp, p->e_pos[o], mn, p->e_neg[o], p->z_out);                   \
            }                                                                                                     \
        }                                                                                                         \
        if (K == 1) { /* the last, odd output: high half 0 */                                                    \
            const __m256i zz = _mm256_setzero_si256();                                                            \
            int32_t *d = nxt + (o0 / 2) * POLICY_WIDE_ROWS + h;                                                   \
            _mm256_storeu_si256((__m256i *)(void *)d, POLICY_AVX2_PACK(y0[0], zz));                               \
            _mm256_storeu_si256((__m256i *)(void *)(d + 8), POLICY_AVX2_PACK(y1[0], zz));                         \
            return;                                                                                               \
        }                                                                                                         \
        for (int k = 0; k + 1 < K; k += 2) {                                                                      \
            int32_t *d = nxt + ((o0 + k) / 2) * POLICY_WIDE_ROWS + h;                                             \
            _mm256_storeu_si256((__m256i *)(void *)d, POLICY_AVX2_PACK(y0[k], y0[k + 1]));                        \
            _mm256_storeu_si256((__m256i *)(void *)(d + 8), POLICY_AVX2_PACK(y1[k], y1[k + 1]));                  \
        }                                                                                                         \
    }

POLICY_AVX2_BLOCK(6)
POLICY_AVX2_BLOCK(4)
POLICY_AVX2_BLOCK(2)
POLICY_AVX2_BLOCK(1)

/* q (nr, ldq) int16 rows, n_in inputs each -> act pairs (act[p * 32 + r]); rows nr..31 and the high
 * half of an odd last pair are zero (nothing past a row's n_in is read). */
POLICY_AVX2 static inline void policy_avx2_rows_to_pairs(const int16_t *q, int32_t ldq, int32_t nr, int32_t n_in,
                                                         int32_t *act)
{
    const int32_t np = (n_in + 1) / 2;
    memset(act, 0, (size_t)np * POLICY_WIDE_ROWS * sizeof *act);
    for (int32_t r = 0; r < nr; r++) {
        const int16_t *x = q + r * ldq;
        int32_t i = 0;
        for (; i + 1 < np || (i < np && !(n_in & 1)); i++) {
            int32_t v;
            memcpy(&v, x + 2 * i, sizeof v);
            act[i * POLICY_WIDE_ROWS + r] = v;
        }
        if (i < np) { /* odd n_in: the last input alone */
            act[i * POLICY_WIDE_ROWS + r] = (int32_t)(uint16_t)x[2 * i];
        }
    }
}

/* One layer on a tile: cur (its input pairs) -> nxt (the next layer's pairs), or out (nr, ldo) when nxt is
 * NULL (the last layer); wp: the layer's pairs, rq: its policy_avx2_rq_t constants or NULL. */
POLICY_AVX2 static inline __attribute__((always_inline)) void
policy_avx2_tile_layers(const policy_fc_q_params_t *p, const int32_t *wp, const policy_avx2_rq_t *rq,
                        const int32_t *cur, int32_t *nxt, int32_t nr, int32_t *out, int32_t ldo)
{
    const int32_t np = (p->n_in + 1) / 2;
    const int32_t halves = nr > 16 ? 2 : 1; /* rows 16..31 only when there are any */
    for (int32_t h = 0; h < 16 * halves; h += 16) {
        int32_t o = 0;
        for (; o + 6 <= p->n_out; o += 6) {
            policy_net_avx2_block6(p, wp, np, rq, cur, o, nxt, out, ldo, h, nr);
        }
        if (o + 4 <= p->n_out) {
            policy_net_avx2_block4(p, wp, np, rq, cur, o, nxt, out, ldo, h, nr);
            o += 4;
        }
        if (o + 2 <= p->n_out) {
            policy_net_avx2_block2(p, wp, np, rq, cur, o, nxt, out, ldo, h, nr);
            o += 2;
        }
        if (o < p->n_out) {
            policy_net_avx2_block1(p, wp, np, rq, cur, o, nxt, out, ldo, h, nr);
        }
    }
}

/* The network on a tile: q (nr, ldq) int16 rows (inputs of layer 0) -> out (nr, ldo); the pairs of each
 * layer widened once per tile, the contract's requantization (policy_avx2_requant). */
POLICY_AVX2 static void policy_net_avx2(const policy_fc_q_params_t *layers, int32_t n_layers, const int16_t *q,
                                        int32_t ldq, int32_t nr, int32_t *out, int32_t ldo)
{
    int32_t act[2][POLICY_AVX2_WIDE_PAIRS * POLICY_WIDE_ROWS];
    int32_t wbuf[POLICY_MAX_WIDTH * POLICY_AVX2_WIDE_PAIRS];
    policy_avx2_rows_to_pairs(q, ldq, nr, layers[0].n_in, act[0]);
    for (int32_t l = 0; l < n_layers; l++) {
        const policy_fc_q_params_t *p = &layers[l];
        const int32_t n = p->n_in, np = (n + 1) / 2;
        for (int32_t o = 0; o < p->n_out; o++) { /* int16 pairs, an odd row ending with a zero */
            int16_t *d = (int16_t *)(void *)(wbuf + o * np);
            if (p->w16) {
                memcpy(d, p->w16 + o * n, (size_t)n * sizeof *d);
            } else {
                const int8_t *s = p->w + o * n;
                int32_t i = 0;
                for (; i + 16 <= n; i += 16) { /* 16 int8 -> 16 int16 */
                    _mm256_storeu_si256((__m256i *)(void *)(d + i),
                                        _mm256_cvtepi8_epi16(_mm_loadu_si128((const __m128i *)(const void *)(s + i))));
                }
                for (; i < n; i++) {
                    d[i] = s[i];
                }
            }
            if (n & 1) {
                d[n] = 0;
            }
        }
        policy_avx2_tile_layers(p, wbuf, 0, act[l & 1], l == n_layers - 1 ? 0 : act[(l + 1) & 1], nr, out, ldo);
    }
}

#endif /* POLICY_FC_TILE_AVX2_H */
