/*
 * policy_fc_one_avx512.h - the AVX-512 whole-network kernel of the host's one-row entries (x86-64
 * only; included by policy_fc_tile.c, called by policy_net_one when the CPU has AVX-512F/BW/VL).
 * The same integers as the reference kernels: int32 sums in another order (inside the generator's
 * proven bound, so equal; the VNNI forms are the non-saturating ones), the contract's
 * requantization lane by lane (policy_avx512_requant_v).
 *
 * Layout ("outputs in lanes"): one row of activations; a layer runs in groups of 16 outputs, one
 * zmm accumulator per output, fed chunk by chunk:
 *   words (int16 activations: layer 0, the int16 build, and any layer without AVX512-VNNI): per
 *     32 inputs one load of x and, per output, one widening load of its 32 weights (vpmovsxbw;
 *     int16 weights: a plain load) and vpdpwssd (VNNI) or vpmaddwd + vpaddd;
 *   bytes (the int8 build's int8 activations, layers 1.., with AVX512-VNNI): per 64 inputs one
 *     load of x and, per output, one load of 64 weights, w + 128 (vpxord 0x80: unsigned) and
 *     vpdpbusd: sum (w + 128) x = sum w x + 128 sum x, the last term the same for every output
 *     (one sum of x per layer, taken off the biases; int32 arithmetic wraps, the result is exact).
 * The last chunk of a row is a masked load (x and weights: nothing is read past n_in, no padding
 * is needed). The 16 accumulators are reduced together into one vector of 16 sums (an add tree:
 * 14 shuffles, 15 blends, 15 adds, most off the shuffle port), the biases added and the 16 outputs
 * requantized at once (per-lane multipliers selected by the sign) and narrowed (vpmovdw/vpmovdb).
 * A last group of k < 16 outputs repeats row n_out - 1 in the missing lanes and stores k lanes
 * (masked). The last layer's int32 sums go to out. Stack: two activation rows.
 */
#ifndef POLICY_FC_ONE_AVX512_H
#define POLICY_FC_ONE_AVX512_H

#include <immintrin.h>

/* The int8 build keeps int8 activations between layers: the byte path applies (with VNNI). */
#if POLICY_QMIN >= -128 && POLICY_QMAX <= 127
#define POLICY_ONE_INT8_ACT 1
#else
#define POLICY_ONE_INT8_ACT 0
#endif

/* The 16 int32 sums of a[0..15] (each the sum of its 16 lanes): lane j = sum of a[j]. Each step
 * halves the vectors: pair (u, v) -> blend(u, v) + shuffle(u, v), the shuffle bringing the other
 * half of each lane group next to the blend's. */
__attribute__((target(POLICY_AVX512_TARGET))) static inline __attribute__((always_inline)) __m512i
policy_one_reduce16(const __m512i a[16])
{
    /* 1: r[k] = [a[k] (8 lanes) | a[k+8] (8 lanes)] */
    __m512i r[8];
    for (int k = 0; k < 8; k++) {
        r[k] = _mm512_add_epi32(_mm512_mask_blend_epi32((__mmask16)0xFF00, a[k], a[k + 8]),
                                _mm512_shuffle_i64x2(a[k], a[k + 8], 0x4E));
    }
    /* 2: c[m] = 128-bit blocks [a[m] | a[m+4] | a[m+8] | a[m+12]] (4 lanes each) */
    const __m512i idx2 = _mm512_set_epi64(13, 12, 7, 6, 9, 8, 3, 2);
    __m512i c[4];
    for (int m = 0; m < 4; m++) {
        c[m] = _mm512_add_epi32(_mm512_mask_blend_epi32((__mmask16)0xF0F0, r[m], r[m + 4]),
                                _mm512_permutex2var_epi64(r[m], idx2, r[m + 4]));
    }
    /* 3: per block, d[n] = [c[n] (2 lanes) | c[n+2] (2 lanes)] */
    __m512i d[2];
    for (int n = 0; n < 2; n++) {
        d[n] = _mm512_add_epi32(_mm512_mask_blend_epi32((__mmask16)0xCCCC, c[n], c[n + 2]),
                                _mm512_castpd_si512(_mm512_shuffle_pd(_mm512_castsi512_pd(c[n]),
                                                                      _mm512_castsi512_pd(c[n + 2]), 0x55)));
    }
    /* 4: per 64 bits [d[0] | d[1]]: block k holds outputs 4k..4k+3 (shifts, no shuffle) */
    const __m512i t = _mm512_or_si512(_mm512_srli_epi64(d[0], 32), _mm512_slli_epi64(d[1], 32));
    return _mm512_add_epi32(_mm512_mask_blend_epi32((__mmask16)0xAAAA, d[0], d[1]), t);
}

/* 32 weights of a layer (int8 widened, or int16) from index at, lanes past mask zero. */
#define POLICY_ONE_W(WIDE, p, at, mask)                                                                          \
    ((WIDE) ? _mm512_maskz_loadu_epi16((mask), (const void *)((p)->w16 + (at)))                                  \
            : _mm512_cvtepi8_epi16(_mm256_maskz_loadu_epi8((mask), (const void *)((p)->w + (at)))))
#define POLICY_ONE_MACW(MAC, j) a[j] = MAC(a[j], xv, POLICY_ONE_W(wide, p, o * n + off[j] + i, mask))
/* 64 weights of a row from i as unsigned w + 128 (LOAD masked: lanes past n 128, times x = 0). */
#define POLICY_ONE_MASKED8(ptr) _mm512_maskz_loadu_epi8(mask, (ptr))
#define POLICY_ONE_MACB(LOAD, j) \
    a[j] = _mm512_dpbusd_epi32(a[j], _mm512_xor_si512(LOAD((const void *)(w8 + off[j] + i)), c80), xv)
#define POLICY_ONE_16(M, A)                                                                                       \
    M(A, 0); M(A, 1); M(A, 2); M(A, 3); M(A, 4); M(A, 5); M(A, 6); M(A, 7);                                         \
    M(A, 8); M(A, 9); M(A, 10); M(A, 11); M(A, 12); M(A, 13); M(A, 14); M(A, 15)

/* The requantized 16 sums s of outputs o.. (k lanes, masked loads of the multipliers). */
__attribute__((target(POLICY_AVX512_TARGET))) static inline __attribute__((always_inline)) __m512i
policy_one_requant(const policy_fc_q_params_t *p, __m512i s, int32_t o, __mmask16 lanes)
{
    const __mmask16 neg = _mm512_cmplt_epi32_mask(s, _mm512_setzero_si512());
    const __m512i mp = _mm512_cvtepi16_epi32(_mm256_maskz_loadu_epi16(lanes, (const void *)(p->m_pos + o)));
    const __m512i mn = _mm512_cvtepi16_epi32(_mm256_maskz_loadu_epi16(lanes, (const void *)(p->m_neg + o)));
    const __m512i ep = _mm512_cvtepi8_epi32(_mm_maskz_loadu_epi8(lanes, (const void *)(p->e_pos + o)));
    const __m512i en = _mm512_cvtepi8_epi32(_mm_maskz_loadu_epi8(lanes, (const void *)(p->e_neg + o)));
    const __m512i m = _mm512_slli_epi32(_mm512_mask_blend_epi32(neg, mp, mn), 16); /* policy_mult */
    return policy_avx512_requant_v(s, m, _mm512_mask_blend_epi32(neg, ep, en), p->z_out, 1, 1);
}

/* Row offsets of the 16 accumulators of the group at o (missing outputs repeat the last row). */
#define POLICY_ONE_GROUP(p, o, n, k, lanes, off)                                                                  \
    const int32_t k = (p)->n_out - (o) < 16 ? (p)->n_out - (o) : 16;                                              \
    const __mmask16 lanes = (__mmask16)((1u << k) - 1u);                                                          \
    int32_t off[16];                                                                                              \
    for (int j_ = 0; j_ < 16; j_++) {                                                                             \
        off[j_] = (j_ < k ? j_ : k - 1) * (n);                                                                    \
    }                                                                                                             \
    __m512i a[16];                                                                                                \
    for (int j_ = 0; j_ < 16; j_++) {                                                                             \
        a[j_] = _mm512_setzero_si512();                                                                           \
    }

/* Word layer: x (n_in int16) -> y16 / y8 (n_out int16 / int8, requantized) or acc (int32) when
 * both are NULL. wide: int16 weights (a compile-time constant at each call). */
#define POLICY_ONE_WORDS(NAME, TARGET, MAC)                                                                       \
    __attribute__((target(TARGET))) static inline __attribute__((always_inline)) void NAME##_words(              \
        const policy_fc_q_params_t *p, const int wide, const int16_t *x, int16_t *y16, int8_t *y8, int32_t *acc)  \
    {                                                                                                             \
        const int32_t n = p->n_in;                                                                                \
        for (int32_t o = 0; o < p->n_out; o += 16) {                                                              \
            POLICY_ONE_GROUP(p, o, n, k, lanes, off)                                                              \
            for (int32_t i = 0; i < n; i += 32) {                                                                 \
                const __mmask32 mask = n - i >= 32 ? ~(__mmask32)0 : (__mmask32)((1u << (n - i)) - 1u);          \
                const __m512i xv = _mm512_maskz_loadu_epi16(mask, (const void *)(x + i));                         \
                POLICY_ONE_16(POLICY_ONE_MACW, MAC);                                                                   \
            }                                                                                                     \
            const __m512i s = _mm512_add_epi32(policy_one_reduce16(a),                                           \
                                               _mm512_maskz_loadu_epi32(lanes, (const void *)(p->bias + o)));    \
            if (y16) {                                                                                            \
                _mm256_mask_storeu_epi16((void *)(y16 + o), lanes, _mm512_cvtepi32_epi16(policy_one_requant(p, s, o, lanes))); \
            } else if (y8) {                                                                                      \
                _mm_mask_storeu_epi8((void *)(y8 + o), lanes, _mm512_cvtepi32_epi8(policy_one_requant(p, s, o, lanes)));  \
            } else {                                                                                              \
                _mm512_mask_storeu_epi32((void *)(acc + o), lanes, s);                                            \
            }                                                                                                     \
        }                                                                                                         \
    }

/* Byte layer (VNNI, int8 weights): x (n_in int8) -> y8 (int8, requantized) or acc (int32) when NULL. */
/* (not always_inline: the AVX-512BW kernel holds a call it never makes, BYTES == 0) */
__attribute__((target(POLICY_AVX512_VNNI_TARGET))) static inline void
policy_one_bytes(const policy_fc_q_params_t *p, const int8_t *x, int8_t *y8, int32_t *acc)
{
    const int32_t n = p->n_in;
    const __m512i c80 = _mm512_set1_epi8((char)0x80);
    /* 128 * sum x, in every lane (the sums of x by 4 via vpdpbusd with unsigned ones, then all lanes) */
    __m512i sx = _mm512_setzero_si512();
    for (int32_t i = 0; i < n; i += 64) {
        const __mmask64 mask = n - i >= 64 ? ~(__mmask64)0 : (((__mmask64)1 << (n - i)) - 1u);
        sx = _mm512_dpbusd_epi32(sx, _mm512_set1_epi8(1), _mm512_maskz_loadu_epi8(mask, (const void *)(x + i)));
    }
    sx = _mm512_add_epi32(sx, _mm512_shuffle_i64x2(sx, sx, 0x4E));
    sx = _mm512_add_epi32(sx, _mm512_shuffle_i64x2(sx, sx, 0xB1));
    sx = _mm512_add_epi32(sx, _mm512_shuffle_epi32(sx, (_MM_PERM_ENUM)0x4E));
    sx = _mm512_add_epi32(sx, _mm512_shuffle_epi32(sx, (_MM_PERM_ENUM)0xB1));
    const __m512i corr = _mm512_slli_epi32(sx, 7);
    for (int32_t o = 0; o < p->n_out; o += 16) {
        POLICY_ONE_GROUP(p, o, n, k, lanes, off)
        const int8_t *w8 = p->w + o * n;
        for (int32_t i = 0; i < n; i += 64) { /* masked loads only: nothing past a row is read */
            const __mmask64 mask = n - i >= 64 ? ~(__mmask64)0 : (((__mmask64)1 << (n - i)) - 1u);
            const __m512i xv = _mm512_maskz_loadu_epi8(mask, (const void *)(x + i));
            POLICY_ONE_16(POLICY_ONE_MACB, POLICY_ONE_MASKED8);
        }
        const __m512i s = _mm512_sub_epi32(
            _mm512_add_epi32(policy_one_reduce16(a), _mm512_maskz_loadu_epi32(lanes, (const void *)(p->bias + o))),
            corr);
        if (y8) {
            _mm_mask_storeu_epi8((void *)(y8 + o), lanes, _mm512_cvtepi32_epi8(policy_one_requant(p, s, o, lanes)));
        } else {
            _mm512_mask_storeu_epi32((void *)(acc + o), lanes, s);
        }
    }
}

/* The network on one row: q (layers[0].n_in int16) -> out (last layer's n_out int32).
 * BYTES: int8 activations between layers on the byte path (VNNI kernel of the int8 build). */
#define POLICY_ONE_KERNEL(NAME, TARGET, MAC, BYTES)                                                               \
    POLICY_ONE_WORDS(NAME, TARGET, MAC)                                                                           \
    __attribute__((target(TARGET))) static void NAME(const policy_fc_q_params_t *layers, int32_t n_layers,        \
                                                     const int16_t *q, int32_t *out)                              \
    {                                                                                                             \
        int16_t act16[2 * POLICY_MAX_WIDTH] = {0}; /* two rows each (written before read; zeroed for */         \
        int8_t act8[2 * POLICY_MAX_WIDTH] = {0};   /* the static checker, which cannot see the stores) */        \
        const int16_t *cur16 = q;                                                                                 \
        const int8_t *cur8 = 0;                                                                                   \
        for (int32_t l = 0; l < n_layers; l++) {                                                                  \
            const policy_fc_q_params_t *p = &layers[l];                                                           \
            const int last = l == n_layers - 1;                                                                   \
            int16_t *y16 = last || (BYTES) ? 0 : act16 + (l & 1) * POLICY_MAX_WIDTH;                              \
            int8_t *y8 = last || !(BYTES) ? 0 : act8 + (l & 1) * POLICY_MAX_WIDTH;                                \
            if ((BYTES) && cur8) {                                                                                \
                policy_one_bytes(p, cur8, y8, out);                                                               \
            } else if (p->w16) {                                                                                  \
                NAME##_words(p, 1, cur16, y16, y8, out);                                                          \
            } else {                                                                                              \
                NAME##_words(p, 0, cur16, y16, y8, out);                                                          \
            }                                                                                                     \
            cur16 = y16;                                                                                          \
            cur8 = y8;                                                                                            \
        }                                                                                                         \
    }

POLICY_ONE_KERNEL(policy_one_avx512bw, POLICY_AVX512_TARGET, POLICY_AVX512_MAC_BW, 0)
#if !defined(POLICY_TILE_VNNI) || POLICY_TILE_VNNI
POLICY_ONE_KERNEL(policy_one_avx512vnni, POLICY_AVX512_VNNI_TARGET, POLICY_AVX512_MAC_VNNI, POLICY_ONE_INT8_ACT)
#endif

#endif /* POLICY_FC_ONE_AVX512_H */
