/*
 * policy_fc_tile_avx512.h - the AVX-512 whole-network kernel of the host batch path (x86-64 only;
 * included by policy_fc_tile.c, called by policy_net_wide on the avx512bw / avx512vnni paths; with
 * AVX512-VNNI the multiply-adds are vpdpwssd, and vpdpbusd for the int8 build's byte layers, else
 * vpmaddwd + vpaddd). The same integers as the
 * reference kernels: int32 sums in another order (inside the generator's proven bound, so equal;
 * vpdpwssd is the non-saturating form), the contract's requantization lane by lane.
 *
 * Layout ("rows in lanes"): a tile of POLICY_WIDE_ROWS (32) rows; the activations of a layer are
 * held as int32 words, each a pair of int16 inputs (x[r][2p] low, x[r][2p+1] high), at
 * act[p * 32 + r]: one zmm is one input pair of 16 rows. Per layer the weights are widened to
 * int16 once per tile into wbuf (row stride n_in rounded up to even, zero pad), so the pair
 * (w[o][2p], w[o][2p+1]) is one int32 broadcast. An output block of K outputs (8, 4, 2, 1) keeps
 * 2K accumulators (K outputs x 2 groups of 16 rows): per input pair two loads of x, K broadcasts,
 * 2K multiply-adds; no horizontal sums. The 16 accumulators of one output are requantized together
 * (the output's multipliers broadcast, selected per lane by the sign) and two outputs packed into
 * the next layer's pairs. The last layer's int32 accumulators go to out (nr, ldo).
 * POLICY_AVX512_KERNEL(NAME, TARGET, MAC) instantiates the kernel once per instruction set.
 */
#ifndef POLICY_FC_TILE_AVX512_H
#define POLICY_FC_TILE_AVX512_H

#include <immintrin.h>

#define POLICY_AVX512_TARGET "avx512f,avx512bw,avx512vl"
#define POLICY_AVX512_VNNI_TARGET "avx512f,avx512bw,avx512vl,avx512vnni"
#define POLICY_WIDE_PAIRS ((POLICY_MAX_WIDTH + 1) / 2)

/* The contract's requantization of 16 accumulators: clamp(z + mbqm(a, M, e)) lane by lane, M and e
 * the lane's multiplier and exponent already selected by the sign of a. any_left / any_sat: whether
 * some lane can have e > 0 / M == INT32_MIN (the left shift and the INT32_MIN^2 case are skipped
 * when not). == policy_tile_requant. */
__attribute__((target(POLICY_AVX512_TARGET))) static inline __attribute__((always_inline)) __m512i
policy_avx512_requant_v(__m512i a, __m512i m, __m512i e, int32_t z, int any_left, int any_sat)
{
#if POLICY_ROUNDING_SINGLE
    (void)any_left, (void)any_sat;
    /* (a * M + 2^(30 - e)) >> (31 - e) in int64 (the generator proves e <= 30 and an int32 result):
     * even lanes, then odd lanes (vpmuldq takes the low half of each 64-bit lane). */
    const __m512i s = _mm512_sub_epi32(_mm512_set1_epi32(31), e);
    const __m512i lo32 = _mm512_set1_epi64(0xFFFFFFFFLL);
    const __m512i one64 = _mm512_set1_epi64(1);
    const __m512i se = _mm512_and_si512(s, lo32);
    const __m512i so = _mm512_srli_epi64(s, 32);
    const __m512i pe = _mm512_srav_epi64(
        _mm512_add_epi64(_mm512_mul_epi32(a, m), _mm512_sllv_epi64(one64, _mm512_sub_epi64(se, one64))), se);
    const __m512i po = _mm512_srav_epi64(
        _mm512_add_epi64(_mm512_mul_epi32(_mm512_srli_epi64(a, 32), _mm512_srli_epi64(m, 32)),
                         _mm512_sllv_epi64(one64, _mm512_sub_epi64(so, one64))),
        so);
    const __m512i v = _mm512_mask_blend_epi32((__mmask16)0xAAAA, pe, _mm512_slli_epi64(po, 32));
#else
    const __m512i zero = _mm512_setzero_si512();
    /* double rounding: x = a << left; t = bits 31..62 of x * M + 2^30 (INT32_MIN^2 -> INT32_MAX);
     * v = rdbpot(t, right), ties away from zero */
    const __m512i one = _mm512_set1_epi32(1);
    const __m512i right = _mm512_max_epi32(_mm512_sub_epi32(zero, e), zero);
    const __m512i x = any_left ? _mm512_sllv_epi32(a, _mm512_max_epi32(e, zero)) : a;
    const __m512i nudge = _mm512_set1_epi64((long long)1 << 30);
    const __m512i pe = _mm512_add_epi64(_mm512_mul_epi32(x, m), nudge);
    const __m512i po = _mm512_add_epi64(_mm512_mul_epi32(_mm512_srli_epi64(x, 32), _mm512_srli_epi64(m, 32)), nudge);
    __m512i t = _mm512_mask_blend_epi32((__mmask16)0xAAAA, _mm512_srli_epi64(pe, 31), _mm512_slli_epi64(po, 1));
    if (any_sat) {
        const __m512i imin = _mm512_set1_epi32(INT32_MIN);
        const __mmask16 sat = (__mmask16)(_mm512_cmpeq_epi32_mask(x, imin) & _mm512_cmpeq_epi32_mask(m, imin));
        t = _mm512_mask_mov_epi32(t, sat, _mm512_set1_epi32(INT32_MAX));
    }
    const __m512i mask = _mm512_sub_epi32(_mm512_sllv_epi32(one, right), one);
    const __m512i half = _mm512_srli_epi32(mask, 1);
    const __m512i thr = _mm512_mask_add_epi32(half, _mm512_cmplt_epi32_mask(t, zero), half, one);
    const __mmask16 up = _mm512_cmpgt_epi32_mask(_mm512_and_si512(t, mask), thr);
    __m512i v = _mm512_srav_epi32(t, right);
    v = _mm512_mask_add_epi32(v, up, v, one);
#endif
    const __m512i q = _mm512_add_epi32(_mm512_set1_epi32(z), v);
    return _mm512_min_epi32(_mm512_max_epi32(q, _mm512_set1_epi32(POLICY_QMIN)), _mm512_set1_epi32(POLICY_QMAX));
}

/* 16 accumulators of one output: M and e those of acc >= 0 (mp, ep) or acc < 0 (mn, en). */
__attribute__((target(POLICY_AVX512_TARGET))) static inline __m512i
policy_avx512_requant(__m512i a, int32_t mp, int32_t ep, int32_t mn, int32_t en, int32_t z)
{
    const __mmask16 neg = _mm512_cmplt_epi32_mask(a, _mm512_setzero_si512());
    const __m512i m = _mm512_mask_blend_epi32(neg, _mm512_set1_epi32(mp), _mm512_set1_epi32(mn));
    const __m512i e = _mm512_mask_blend_epi32(neg, _mm512_set1_epi32(ep), _mm512_set1_epi32(en));
    return policy_avx512_requant_v(a, m, e, z, ep > 0 || en > 0, mp == INT32_MIN || mn == INT32_MIN);
}

/* policy_avx2_requant_rq (policy_fc_tile_avx2.h: the 16-bit form and its conditions) on 16 lanes. */
__attribute__((target(POLICY_AVX512_TARGET))) static inline __m512i policy_avx512_requant_rq(__m512i a,
                                                                                           const policy_avx2_rq_t *c)
{
    const __mmask16 neg = _mm512_cmplt_epi32_mask(a, _mm512_setzero_si512());
    const __m512i m = _mm512_mask_blend_epi32(neg, _mm512_set1_epi32(c->mp), _mm512_set1_epi32(c->mn));
#if POLICY_ROUNDING_SINGLE
    const __m512i hi = _mm512_madd_epi16(_mm512_srai_epi32(a, 16), m);
    const __m512i lo = _mm512_mulhi_epu16(_mm512_and_si512(a, _mm512_set1_epi32(0xFFFF)), m);
#else
    const __m512i hi = _mm512_madd_epi16(_mm512_srai_epi32(a, 15), m);
    const __m512i lo = _mm512_mulhrs_epi16(_mm512_and_si512(a, _mm512_set1_epi32(0x7FFF)), m);
#endif
    const __m512i t = _mm512_add_epi32(
        _mm512_add_epi32(hi, lo), _mm512_mask_blend_epi32(neg, _mm512_set1_epi32(c->nzp), _mm512_set1_epi32(c->nzn)));
    const __m512i v =
        _mm512_srav_epi32(t, _mm512_mask_blend_epi32(neg, _mm512_set1_epi32(c->rp), _mm512_set1_epi32(c->rn)));
    return _mm512_min_epi32(_mm512_max_epi32(v, _mm512_set1_epi32(POLICY_QMIN)), _mm512_set1_epi32(POLICY_QMAX));
}

/* Requantized int32 y0 (output o, even) and y1 (output o + 1) -> the next layer's pairs. */
#define POLICY_AVX512_PACK(y0, y1) \
    _mm512_or_si512(_mm512_and_si512((y0), _mm512_set1_epi32(0xFFFF)), _mm512_slli_epi32((y1), 16))

#define POLICY_AVX512_MAC_VNNI(acc, x, w) _mm512_dpwssd_epi32((acc), (x), (w))
#define POLICY_AVX512_MAC_BW(acc, x, w) _mm512_add_epi32((acc), _mm512_madd_epi16((x), (w)))

/* The multiply-adds of one block: K (<= 8) outputs from o0 over all input pairs, accumulators in
 * named registers (arrays of vectors make GCC copy and spill them around vpdpwssd). */
#define POLICY_AVX512_MAC2(MAC, K, k)                                                                                    \
    if ((k) < K) {                                                                                                \
        int32_t wp;                                                                                               \
        memcpy(&wp, w + (k) * np2 + 2 * i, sizeof wp);                                                            \
        const __m512i wv = _mm512_set1_epi32(wp);                                                                 \
        a0##k = MAC(a0##k, x0, wv);                                                                               \
        a1##k = MAC(a1##k, x1, wv);                                                                               \
    }
#define POLICY_AVX512_INIT(K, k)                                                                                     \
    __m512i a0##k = _mm512_set1_epi32(p->bias[o0 + ((k) < K ? (k) : K - 1)]), a1##k = a0##k; /* unused if k >= K */

/* One block of K outputs from o0 over the whole tile: act (pairs) -> nxt (pairs) or out. */
#define POLICY_AVX512_BLOCK(NAME, TARGET, MAC, K)                                                                 \
    __attribute__((target(TARGET))) static inline __attribute__((always_inline)) void NAME##_block##K(            \
        const policy_fc_q_params_t *p, const int16_t *wbuf, int32_t np2, const int32_t *act, int32_t o0,          \
        int32_t *nxt, int nxt_bytes, int32_t *out, int32_t ldo, int32_t nr, const policy_avx2_rq_t *rq)           \
    {                                                                                                             \
        POLICY_AVX512_INIT(K, 0) POLICY_AVX512_INIT(K, 1) POLICY_AVX512_INIT(K, 2) POLICY_AVX512_INIT(K, 3)                   \
        POLICY_AVX512_INIT(K, 4) POLICY_AVX512_INIT(K, 5) POLICY_AVX512_INIT(K, 6) POLICY_AVX512_INIT(K, 7)                   \
        const int32_t np = np2 / 2;                                                                               \
        const int16_t *w = wbuf + o0 * np2;                                                                       \
        for (int32_t i = 0; i < np; i++) {                                                                        \
            const __m512i x0 = _mm512_loadu_si512((const void *)(act + i * POLICY_WIDE_ROWS));                   \
            const __m512i x1 = _mm512_loadu_si512((const void *)(act + i * POLICY_WIDE_ROWS + 16));              \
            POLICY_AVX512_MAC2(MAC, K, 0) POLICY_AVX512_MAC2(MAC, K, 1) POLICY_AVX512_MAC2(MAC, K, 2) POLICY_AVX512_MAC2(MAC, K, 3)               \
            POLICY_AVX512_MAC2(MAC, K, 4) POLICY_AVX512_MAC2(MAC, K, 5) POLICY_AVX512_MAC2(MAC, K, 6) POLICY_AVX512_MAC2(MAC, K, 7)               \
        }                                                                                                         \
        const __m512i r0[8] = {a00, a01, a02, a03, a04, a05, a06, a07};                                           \
        const __m512i r1[8] = {a10, a11, a12, a13, a14, a15, a16, a17};                                           \
        policy_avx512_emit(p, r0, r1, K, o0, nxt, nxt_bytes, out, ldo, nr, rq);                                       \
    }

/* Byte layers (the VNNI kernel of the int8 build, layers 1..: int8 activations, int8 weights): the
 * activations are quads, int32 words of 4 inputs of one row as unsigned bytes x + 128 (act[qd * 32 + r]),
 * the weights int8 rows padded to a multiple of 4 with zeros, one int32 broadcast per quad, and
 * vpdpbusd sums 4 products (x + 128) w into each lane without saturation: per quad 2 loads, K
 * broadcasts, 2K vpdpbusd (64 products each, twice the vpdpwssd's). The accumulators start at
 * bias - 128 sum_i w[o][i] (cb), so they end at bias + sum w x exactly (int32 wraps; the result is
 * inside the proven bound). */
#define POLICY_AVX512_BMAC(K, k)                                                                                   \
    if ((k) < K) {                                                                                                \
        int32_t wq;                                                                                               \
        memcpy(&wq, w + (k) * nb + 4 * i, sizeof wq);                                                             \
        const __m512i wv = _mm512_set1_epi32(wq);                                                                 \
        a0##k = _mm512_dpbusd_epi32(a0##k, x0, wv);                                                               \
        a1##k = _mm512_dpbusd_epi32(a1##k, x1, wv);                                                               \
    }
#define POLICY_AVX512_BINIT(K, k) \
    __m512i a0##k = _mm512_set1_epi32(cb[o0 + ((k) < K ? (k) : K - 1)]), a1##k = a0##k; /* unused if k >= K */

/* 32 rows of K outputs (r0: rows 0..15, r1: rows 16..31) -> the next layer's pairs (nxt_bytes 0) or
 * quads (1), or out (nr, ldo) int32 for the last layer (nxt NULL). */
__attribute__((target(POLICY_AVX512_TARGET))) static inline __attribute__((always_inline)) void
policy_avx512_emit(const policy_fc_q_params_t *p, const __m512i *r0, const __m512i *r1, int K, int32_t o0,
                   int32_t *nxt, int nxt_bytes, int32_t *out, int32_t ldo, int32_t nr, const policy_avx2_rq_t *rq)
{
    if (!nxt) {
        int32_t tmp[POLICY_WIDE_ROWS];
        for (int k = 0; k < K; k++) {
            _mm512_storeu_si512((void *)tmp, r0[k]);
            _mm512_storeu_si512((void *)(tmp + 16), r1[k]);
            for (int32_t r = 0; r < nr; r++) {
                out[r * ldo + o0 + k] = tmp[r];
            }
        }
        return;
    }
    for (int k = 0; k < K; k++) {
        const int32_t o = o0 + k;
        __m512i y0, y1;
        if (rq) { /* constants packed once per process (policy_fc_packed.h) */
            y0 = policy_avx512_requant_rq(r0[k], rq + o);
            y1 = policy_avx512_requant_rq(r1[k], rq + o);
        } else {
            const int32_t mp = policy_mult(p->m_pos[o]), mn = policy_mult(p->m_neg[o]);
            y0 = policy_avx512_requant(r0[k], mp, p->e_pos[o], mn, p->e_neg[o], p->z_out);
            y1 = policy_avx512_requant(r1[k], mp, p->e_pos[o], mn, p->e_neg[o], p->z_out);
        }
        if (nxt_bytes) { /* byte o % 4 of quad o / 4: x + 128 as an unsigned byte */
            const int sh = 8 * (o & 3);
            const __m512i lo = _mm512_set1_epi32(0xFF), c = _mm512_set1_epi32(0x80);
            __m512i b0 = _mm512_slli_epi32(_mm512_and_si512(_mm512_xor_si512(y0, c), lo), (unsigned)sh);
            __m512i b1 = _mm512_slli_epi32(_mm512_and_si512(_mm512_xor_si512(y1, c), lo), (unsigned)sh);
            int32_t *d = nxt + (o / 4) * POLICY_WIDE_ROWS;
            if (sh) {
                b0 = _mm512_or_si512(b0, _mm512_loadu_si512((const void *)d));
                b1 = _mm512_or_si512(b1, _mm512_loadu_si512((const void *)(d + 16)));
            }
            _mm512_storeu_si512((void *)d, b0);
            _mm512_storeu_si512((void *)(d + 16), b1);
        } else { /* half o % 2 of pair o / 2 */
            const int sh = 16 * (o & 1);
            __m512i h0 = _mm512_slli_epi32(_mm512_and_si512(y0, _mm512_set1_epi32(0xFFFF)), (unsigned)sh);
            __m512i h1 = _mm512_slli_epi32(_mm512_and_si512(y1, _mm512_set1_epi32(0xFFFF)), (unsigned)sh);
            int32_t *d = nxt + (o / 2) * POLICY_WIDE_ROWS;
            if (sh) {
                h0 = _mm512_or_si512(h0, _mm512_loadu_si512((const void *)d));
                h1 = _mm512_or_si512(h1, _mm512_loadu_si512((const void *)(d + 16)));
            }
            _mm512_storeu_si512((void *)d, h0);
            _mm512_storeu_si512((void *)(d + 16), h1);
        }
    }
}

#define POLICY_AVX512_BBLOCK(K)                                                                                   \
    __attribute__((target(POLICY_AVX512_VNNI_TARGET))) static inline __attribute__((always_inline)) void          \
    policy_avx512_bblock##K(const policy_fc_q_params_t *p, const int8_t *wb, int32_t nb, const int32_t *cb,       \
                            const int32_t *act, int32_t o0, int32_t *nxt, int nxt_bytes, int32_t *out,           \
                            int32_t ldo, int32_t nr, const policy_avx2_rq_t *rq)                                  \
    {                                                                                                             \
        POLICY_AVX512_BINIT(K, 0) POLICY_AVX512_BINIT(K, 1) POLICY_AVX512_BINIT(K, 2) POLICY_AVX512_BINIT(K, 3)   \
        POLICY_AVX512_BINIT(K, 4) POLICY_AVX512_BINIT(K, 5) POLICY_AVX512_BINIT(K, 6) POLICY_AVX512_BINIT(K, 7)   \
        const int32_t nq = nb / 4;                                                                                \
        const int8_t *w = wb + o0 * nb;                                                                           \
        for (int32_t i = 0; i < nq; i++) {                                                                        \
            const __m512i x0 = _mm512_loadu_si512((const void *)(act + i * POLICY_WIDE_ROWS));                   \
            const __m512i x1 = _mm512_loadu_si512((const void *)(act + i * POLICY_WIDE_ROWS + 16));              \
            POLICY_AVX512_BMAC(K, 0) POLICY_AVX512_BMAC(K, 1) POLICY_AVX512_BMAC(K, 2) POLICY_AVX512_BMAC(K, 3)   \
            POLICY_AVX512_BMAC(K, 4) POLICY_AVX512_BMAC(K, 5) POLICY_AVX512_BMAC(K, 6) POLICY_AVX512_BMAC(K, 7)   \
        }                                                                                                         \
        const __m512i r0[8] = {a00, a01, a02, a03, a04, a05, a06, a07};                                           \
        const __m512i r1[8] = {a10, a11, a12, a13, a14, a15, a16, a17};                                           \
        policy_avx512_emit(p, r0, r1, K, o0, nxt, nxt_bytes, out, ldo, nr, rq);                                       \
    }

#if POLICY_TILE_VNNI && POLICY_QMIN >= -128 && POLICY_QMAX <= 127
#define POLICY_AVX512_BYTES 1 /* the int8 build: the VNNI kernel runs layers 1.. as byte layers */
POLICY_AVX512_BBLOCK(8)
POLICY_AVX512_BBLOCK(4)
POLICY_AVX512_BBLOCK(2)
POLICY_AVX512_BBLOCK(1)

/* Byte layer l (>= 1) of a tile: cur quads -> nxt quads (or out for the last layer). */
__attribute__((target(POLICY_AVX512_VNNI_TARGET))) static void
policy_avx512_byte_layer(const policy_fc_q_params_t *p, int8_t *wb, const int32_t *cur, int32_t *nxt, int32_t *out,
                         int32_t ldo, int32_t nr)
{
    int32_t cb[POLICY_MAX_WIDTH];
    const int32_t n = p->n_in, nb = (n + 3) & ~3;
    const int8_t *w = p->w; /* rows of a multiple of 4 are read in place, others copied with zero padding */
    if (nb != n) {
        for (int32_t o = 0; o < p->n_out; o++) {
            memcpy(wb + o * nb, p->w + o * n, (size_t)n);
            memset(wb + o * nb + n, 0, (size_t)(nb - n));
        }
        w = wb;
    }
    for (int32_t o = 0; o < p->n_out; o++) { /* bias - 128 sum_i w[o][i] (int32, wraps like the sums) */
        int32_t sw = 0;
        for (int32_t i = 0; i < n; i++) {
            sw += p->w[o * n + i];
        }
        cb[o] = (int32_t)((uint32_t)p->bias[o] - (uint32_t)sw * 128u);
    }
    int32_t o = 0;
    for (; o + 8 <= p->n_out; o += 8) {
        policy_avx512_bblock8(p, w, nb, cb, cur, o, nxt, 1, out, ldo, nr, 0);
    }
    if (o + 4 <= p->n_out) {
        policy_avx512_bblock4(p, w, nb, cb, cur, o, nxt, 1, out, ldo, nr, 0);
        o += 4;
    }
    if (o + 2 <= p->n_out) {
        policy_avx512_bblock2(p, w, nb, cb, cur, o, nxt, 1, out, ldo, nr, 0);
        o += 2;
    }
    if (o < p->n_out) {
        policy_avx512_bblock1(p, w, nb, cb, cur, o, nxt, 1, out, ldo, nr, 0);
    }
}
#else
#define POLICY_AVX512_BYTES 0
static inline void policy_avx512_byte_layer(const policy_fc_q_params_t *p, int8_t *wb, const int32_t *cur,
                                            int32_t *nxt, int32_t *out, int32_t ldo, int32_t nr)
{
    (void)p, (void)wb, (void)cur, (void)nxt, (void)out, (void)ldo, (void)nr; /* no byte layers in this build */
}
#endif

/* The network on a tile: q (nr, ldq) int16 rows (inputs of layer 0, zero from n_in to ldq) -> out. */
#define POLICY_AVX512_KERNEL(NAME, TARGET, MAC, BYTES)                                                            \
    POLICY_AVX512_BLOCK(NAME, TARGET, MAC, 8)                                                                     \
    POLICY_AVX512_BLOCK(NAME, TARGET, MAC, 4)                                                                     \
    POLICY_AVX512_BLOCK(NAME, TARGET, MAC, 2)                                                                     \
    POLICY_AVX512_BLOCK(NAME, TARGET, MAC, 1)                                                                     \
    __attribute__((target(TARGET))) static void NAME(const policy_fc_q_params_t *layers, int32_t n_layers,        \
                                                     const int16_t *q, int32_t ldq, int32_t nr, int32_t *out,     \
                                                     int32_t ldo)                                                 \
    {                                                                                                             \
        int32_t act[2][POLICY_WIDE_PAIRS * POLICY_WIDE_ROWS];                                                     \
        int16_t wbuf[POLICY_MAX_WIDTH * (POLICY_MAX_WIDTH + 1)];                                                  \
        const int32_t np0 = (layers[0].n_in + 1) / 2;                                                             \
        for (int32_t i = 0; i < np0; i++) { /* rows -> pairs; rows past nr are zero */                           \
            for (int32_t r = 0; r < POLICY_WIDE_ROWS; r++) {                                                      \
                int32_t v = 0;                                                                                    \
                if (r < nr) {                                                                                     \
                    memcpy(&v, q + r * ldq + 2 * i, sizeof v);                                                    \
                }                                                                                                 \
                act[0][i * POLICY_WIDE_ROWS + r] = v;                                                             \
            }                                                                                                     \
        }                                                                                                         \
        for (int32_t l = 0; l < n_layers; l++) {                                                                  \
            const policy_fc_q_params_t *p = &layers[l];                                                           \
            const int32_t n = p->n_in, np2 = (n + 1) & ~1;                                                        \
            int32_t *nx = l == n_layers - 1 ? 0 : act[(l + 1) & 1];                                               \
            if ((BYTES) && l > 0) { /* int8 activations in, int8 weights: quads, vpdpbusd */                     \
                policy_avx512_byte_layer(p, (int8_t *)(void *)wbuf, act[l & 1], nx, out, ldo, nr);                \
                continue;                                                                                         \
            }                                                                                                     \
            for (int32_t o = 0; o < p->n_out; o++) { /* int16 weights, rows padded to even */                    \
                int16_t *d = wbuf + o * np2;                                                                      \
                if (p->w16) {                                                                                     \
                    memcpy(d, p->w16 + o * n, (size_t)n * sizeof *d);                                             \
                } else {                                                                                          \
                    const int8_t *s = p->w + o * n;                                                               \
                    int32_t i = 0;                                                                                \
                    for (; i + 16 <= n; i += 16) { /* 16 int8 -> 16 int16 */                                     \
                        _mm256_storeu_si256((__m256i *)(void *)(d + i),                                           \
                                            _mm256_cvtepi8_epi16(_mm_loadu_si128((const __m128i *)(const void *)(s + i)))); \
                    }                                                                                             \
                    for (; i < n; i++) {                                                                          \
                        d[i] = s[i];                                                                              \
                    }                                                                                             \
                }                                                                                                 \
                if (np2 > n) {                                                                                    \
                    d[n] = 0;                                                                                     \
                }                                                                                                 \
            }                                                                                                     \
            const int32_t *cur = act[l & 1];                                                                      \
            int32_t *nxt = l == n_layers - 1 ? 0 : act[(l + 1) & 1];                                              \
            int32_t o = 0;                                                                                        \
            for (; o + 8 <= p->n_out; o += 8) {                                                                   \
                NAME##_block8(p, wbuf, np2, cur, o, nxt, (BYTES) && nxt, out, ldo, nr, 0);                                           \
            }                                                                                                     \
            if (o + 4 <= p->n_out) {                                                                              \
                NAME##_block4(p, wbuf, np2, cur, o, nxt, (BYTES) && nxt, out, ldo, nr, 0);                                           \
                o += 4;                                                                                           \
            }                                                                                                     \
            if (o + 2 <= p->n_out) {                                                                              \
                NAME##_block2(p, wbuf, np2, cur, o, nxt, (BYTES) && nxt, out, ldo, nr, 0);                                           \
                o += 2;                                                                                           \
            }                                                                                                     \
            if (o < p->n_out) {                                                                                   \
                NAME##_block1(p, wbuf, np2, cur, o, nxt, (BYTES) && nxt, out, ldo, nr, 0);                                           \
            }                                                                                                     \
        }                                                                                                         \
    }

POLICY_AVX512_KERNEL(policy_net_avx512bw, POLICY_AVX512_TARGET, POLICY_AVX512_MAC_BW, 0)
#if !defined(POLICY_TILE_VNNI) || POLICY_TILE_VNNI
POLICY_AVX512_KERNEL(policy_net_avx512vnni, POLICY_AVX512_VNNI_TARGET, POLICY_AVX512_MAC_VNNI, POLICY_AVX512_BYTES)
#endif

#endif /* POLICY_FC_TILE_AVX512_H */
