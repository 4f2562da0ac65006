/*
 * policy_fc_packed.h - the host's one-row kernels (x86-64 only; included by policy_fc_tile.c,
 * called by policy_net_one on the avx2 / avx512bw / avx512vnni paths), on weights repacked once per
 * path into an output-interleaved layout. The same integers as the reference kernels: int32 sums
 * in another order (wrapping int32 arithmetic; the final sums are the reference's, inside the
 * generator's proven bound), the contract's requantization lane by lane.
 *
 * Packed layout (policy_pk_build, at the first one-row call on a path, into a static 64-byte
 * aligned buffer of that path; plain C, run once): a layer's outputs in groups of V lanes (16 on
 * AVX-512, 8 on AVX2), its inputs in steps of K (4 bytes or 2 words); the block of group g, step s
 * holds w[g V + j][s K + k] at lane j, element k (zero past n_out or n_in), so one vector load is
 * V outputs x K inputs and one multiply-add with the K inputs broadcast gives V partial sums: no
 * horizontal sums, no shuffles. Per group the biases and the requantization multipliers M = m16 *
 * 2^16 and exponents of both signs are int32 vectors, zero past n_out.
 *   words  int16 weights and activations, one int32 pair broadcast per step; vpdpwssd (VNNI) or
 *          vpmaddwd + vpaddd (avx512bw, avx2). Layer 0, the int16 build, every layer off VNNI.
 *   bytes  (VNNI, the int8 build's layers 1..): activations stored as x + 128 (uint8), weights
 *          int8; vpdpbusd(x + 128 broadcast, w) = sum w x + 128 sum w, the last term taken off the
 *          packed biases at pack time (int32 arithmetic wraps: the final sum is exact).
 * A layer runs in blocks of 8, 4, 2 or 1 groups; each keeps two accumulators per group (even and
 * odd steps, for latency), the weights are memory operands of the multiply-adds, one broadcast of
 * x per step feeds every group of the block. Past n_out a group's lanes hold z_out (x + 128 on the
 * byte form), read only against zero weights by the next layer. The last layer's int32 sums go
 * to out (masked stores: n_out lanes). Stack: two activation rows (POLICY_PK_ROW each).
 * A thread that finds the path's packing under way (another thread packing) gets 0 from
 * policy_pk_net and takes the tile path (the same integers).
 */
#ifndef POLICY_FC_PACKED_H
#define POLICY_FC_PACKED_H

#include <immintrin.h>

/* Elements of an activation row: every group of 16 written whole, and at least a block of 8 such
 * groups (the compiler's bounds check of the unrolled block stores, which it cannot tie to n_out). */
#define POLICY_PK_ROW_W (((POLICY_MAX_WIDTH) + 15) / 16 * 16 + 16)
#define POLICY_PK_ROW (POLICY_PK_ROW_W < 144 ? 144 : POLICY_PK_ROW_W)
/* Bytes of one path's packed network, an upper bound for any layer shapes of this header:
 * (n_out + 15) (n_in + 3) weights of 2 bytes per layer (sum n_out n_in <= POLICY_WEIGHT_BYTES),
 * 5 int32 vectors of n_out + 15 lanes, 64-byte alignment of the 6 arrays; a multiple of 64 (the
 * buffers of the paths follow each other). */
#define POLICY_PK_CAP_GROUPS                                                                                    \
    (2 * ((POLICY_WEIGHT_BYTES) + 18 * (POLICY_MAX_WIDTH) * (POLICY_N_LAYERS) + 45 * (POLICY_N_LAYERS)) +       \
     20 * ((POLICY_MAX_WIDTH) + 15) * (POLICY_N_LAYERS) + 6 * 64 * (POLICY_N_LAYERS))
/* + the AVX2 tile form: int32 pairs, n_out (n_in + 1) / 2 per layer (<= 2 (weights + n_out) bytes),
 * 24 bytes of policy_avx2_rq_t per output, and the same by lanes (24 bytes per lane, AVX2), each array
 * 64-byte aligned */
#define POLICY_PK_CAP_TILE                                                                                      \
    (2 * ((POLICY_WEIGHT_BYTES) + (POLICY_MAX_WIDTH) * (POLICY_N_LAYERS)) +                                     \
     24 * (POLICY_MAX_WIDTH) * (POLICY_N_LAYERS) + 2 * 64 * (POLICY_N_LAYERS) +                                 \
     24 * ((POLICY_MAX_WIDTH) + 15) * (POLICY_N_LAYERS) + 64 * (POLICY_N_LAYERS))
#define POLICY_PK_CAP ((POLICY_PK_CAP_GROUPS + POLICY_PK_CAP_TILE + 63) / 64 * 64)

typedef struct policy_pk_layer {
    int32_t n_in, n_out, steps, groups;
    int32_t bytes_in;  /* 1: the byte form (x + 128 uint8 inputs), 0: words */
    int32_t bytes_out; /* the next layer is of the byte form: outputs stored as y + 128 */
    int32_t w8;        /* words with int8 weights stored as int8 (widened by the load: AVX2) */
    int32_t any_left;  /* some exponent > 0 (the requantization's left shift) */
    int32_t any_sat;   /* some m16 == -32768 (M == INT32_MIN: the srdhm saturation case) */
    int32_t z_out;
    const void *w;        /* [group][step][V][K]: int16 (words) or int8 (bytes) */
    const int32_t *bias;  /* [groups * V]; byte form: bias - 128 sum_i w */
    const int32_t *mp, *mn, *ep, *en; /* [groups * V]; NULL on the last layer */
    /* the tile form (rows in lanes; avx2: policy_pk_tile_avx2, avx512vnni: policy_pk_tile_avx512vnni): */
    const int32_t *wp;           /* words: int32 pairs [n_out][(n_in + 1) / 2] (policy_net_avx2's layout) */
    const int8_t *wq;            /* bytes (avx512vnni): int8 rows [n_out][(n_in + 3) & ~3], zero padded */
    const policy_avx2_rq_t *rq;  /* [n_out] 16-bit requantization constants, or NULL: the generic one */
    const int32_t *rqv;          /* avx2 with rq: the same by lanes, [6][groups * 8] (mp mn nzp nzn rp rn; past
                                  * n_out m 0, nz z_out, r 0: z_out), for the one-row / four-row kernels */
} policy_pk_layer_t;

typedef struct policy_pk_net {
    const policy_fc_q_params_t *src; /* the layers packed */
    int32_t n_layers;
    policy_pk_layer_t l[POLICY_N_LAYERS];
} policy_pk_net_t;

/* Carve n bytes, 64-byte aligned, from buf[*at..cap); NULL if they do not fit. */
static void *policy_pk_take(unsigned char *buf, size_t cap, size_t *at, size_t n)
{
    const size_t start = (*at + 63u) & ~(size_t)63u;
    if (start > cap || n > cap - start) {
        return 0;
    }
    *at = start + n;
    return buf + start;
}

/* Weight w[o][i] of a layer (int8, or int16 with w16), 0 outside the layer. */
static int32_t policy_pk_weight(const policy_fc_q_params_t *p, int32_t o, int32_t i)
{
    if (o >= p->n_out || i >= p->n_in) {
        return 0;
    }
    return p->w16 ? (int32_t)p->w16[o * p->n_in + i] : (int32_t)p->w[o * p->n_in + i];
}

/* The policy_avx2_rq_t constants of a layer (not the last) into rq, if every output meets the
 * conditions of policy_avx2_requant_rq (policy_fc_tile_avx2.h): 0 <= m16 of both signs; double
 * rounding e <= 0 and |acc| < 2^30 (bounded here from the weights and the bias, for any int16
 * inputs); single rounding e <= -2; (|z| + 1) 2^r <= 2^30. Returns 0 (rq unusable) otherwise, or
 * with -DPOLICY_PK_FAST_RQ=0 (the tests' build of the generic path). */
#ifndef POLICY_PK_FAST_RQ
#define POLICY_PK_FAST_RQ 1
#endif
static int policy_pk_rq_build(const policy_fc_q_params_t *p, policy_avx2_rq_t *rq)
{
    if (!POLICY_PK_FAST_RQ) {
        return 0;
    }
    const int64_t z = p->z_out;
    for (int32_t o = 0; o < p->n_out; o++) {
        int64_t bound = p->bias[o] < 0 ? -(int64_t)p->bias[o] : (int64_t)p->bias[o];
        for (int32_t i = 0; i < p->n_in; i++) {
            const int64_t w = policy_pk_weight(p, o, i);
            bound += (w < 0 ? -w : w) * 32768;
        }
        const int32_t m16[2] = {p->m_pos[o], p->m_neg[o]};
        const int32_t e[2] = {p->e_pos[o], p->e_neg[o]};
        int32_t r[2], nz[2];
        for (int s = 0; s < 2; s++) {
#if POLICY_ROUNDING_SINGLE
            if (e[s] > -2 || e[s] < -31) {
                return 0;
            }
            r[s] = -1 - e[s];
            const int64_t nudge = (int64_t)1 << (r[s] - 1);
#else
            if (e[s] > 0 || e[s] < -31 || bound >= ((int64_t)1 << 30)) {
                return 0;
            }
            r[s] = -e[s];
            const int64_t nudge = ((((int64_t)1 << r[s]) - 1) + (s == 0)) >> 1;
#endif
            if (m16[s] < 0 || ((z < 0 ? -z : z) + 1) * ((int64_t)1 << r[s]) > ((int64_t)1 << 30)) {
                return 0;
            }
            nz[s] = (int32_t)(nudge + z * ((int64_t)1 << r[s]));
        }
        rq[o].mp = m16[0];
        rq[o].mn = m16[1];
        rq[o].nzp = nz[0];
        rq[o].nzn = nz[1];
        rq[o].rp = r[0];
        rq[o].rn = r[1];
    }
    return 1;
}

/* Packs layers into net (V lanes per group; bytes_ok: layers 1.. with int8 weights take the byte
 * form; w8_ok: word layers keep int8 weights; tile_ok: the tile form too). Returns 0 if the buffer is
 * too small or the shapes are not this build's. */
static int policy_pk_build(policy_pk_net_t *net, unsigned char *buf, size_t cap, const policy_fc_q_params_t *layers,
                           int32_t n_layers, int32_t V, int bytes_ok, int w8_ok, int tile_ok)
{
    size_t at = 0;
    if (n_layers < 1 || n_layers > POLICY_N_LAYERS) {
        return 0;
    }
    net->src = layers;
    net->n_layers = n_layers;
    for (int32_t l = 0; l < n_layers; l++) {
        const policy_fc_q_params_t *p = &layers[l];
        policy_pk_layer_t *q = &net->l[l];
        if (p->n_in < 1 || p->n_out < 1 || p->n_in > POLICY_MAX_WIDTH || p->n_out > POLICY_MAX_WIDTH) {
            return 0;
        }
        const int last = l == n_layers - 1;
        q->n_in = p->n_in;
        q->n_out = p->n_out;
        q->bytes_in = bytes_ok && l > 0 && !p->w16;
        q->bytes_out = !last && bytes_ok && !layers[l + 1].w16;
        q->w8 = w8_ok && !q->bytes_in && !p->w16;
        const int32_t K = q->bytes_in ? 4 : 2;
        q->steps = (p->n_in + K - 1) / K;
        q->groups = (p->n_out + V - 1) / V;
        q->z_out = p->z_out;
        const size_t lanes = (size_t)q->groups * (size_t)V;
        const size_t nw = lanes * (size_t)q->steps * (size_t)K;
        void *w = policy_pk_take(buf, cap, &at, nw * (q->bytes_in || q->w8 ? 1u : 2u));
        int32_t *bias = policy_pk_take(buf, cap, &at, lanes * sizeof(int32_t));
        if (!w || !bias) {
            return 0;
        }
        for (int32_t g = 0; g < q->groups; g++) {
            for (int32_t s = 0; s < q->steps; s++) {
                for (int32_t j = 0; j < V; j++) {
                    for (int32_t k = 0; k < K; k++) {
                        const size_t e = (((size_t)g * (size_t)q->steps + (size_t)s) * (size_t)V + (size_t)j) * (size_t)K +
                                         (size_t)k;
                        const int32_t v = policy_pk_weight(p, g * V + j, s * K + k);
                        if (q->bytes_in || q->w8) {
                            ((int8_t *)w)[e] = (int8_t)v;
                        } else {
                            ((int16_t *)w)[e] = (int16_t)v;
                        }
                    }
                }
            }
        }
        q->any_left = 0;
        q->any_sat = 0;
        int32_t *mv[4] = {0, 0, 0, 0};
        if (!last) {
            for (int t = 0; t < 4; t++) {
                mv[t] = policy_pk_take(buf, cap, &at, lanes * sizeof(int32_t));
                if (!mv[t]) {
                    return 0;
                }
            }
        }
        for (size_t o = 0; o < lanes; o++) {
            const int32_t in = (int32_t)o < p->n_out;
            uint32_t b = in ? (uint32_t)p->bias[o] : 0u;
            if (q->bytes_in && in) {
                for (int32_t i = 0; i < p->n_in; i++) {
                    b -= 128u * (uint32_t)policy_pk_weight(p, (int32_t)o, i);
                }
            }
            bias[o] = (int32_t)b;
            if (!last) {
                mv[0][o] = in ? policy_mult(p->m_pos[o]) : 0;
                mv[1][o] = in ? policy_mult(p->m_neg[o]) : 0;
                mv[2][o] = in ? (int32_t)p->e_pos[o] : 0;
                mv[3][o] = in ? (int32_t)p->e_neg[o] : 0;
                q->any_left |= mv[2][o] > 0 || mv[3][o] > 0;
                q->any_sat |= mv[0][o] == INT32_MIN || mv[1][o] == INT32_MIN;
            }
        }
        q->wp = 0;
        q->wq = 0;
        q->rq = 0;
        if (tile_ok) { /* avx2, avx512vnni: the tile form too */
            const int32_t np = q->bytes_in ? 0 : (p->n_in + 1) / 2;
            const int32_t nb = q->bytes_in ? (p->n_in + 3) & ~3 : 0;
            int8_t *wq = nb ? policy_pk_take(buf, cap, &at, (size_t)p->n_out * (size_t)nb) : 0;
            if (nb && !wq) {
                return 0;
            }
            for (int32_t o = 0; o < p->n_out && nb; o++) {
                for (int32_t i = 0; i < nb; i++) {
                    wq[o * nb + i] = (int8_t)policy_pk_weight(p, o, i);
                }
            }
            q->wq = wq;
            int32_t *wp = np ? policy_pk_take(buf, cap, &at, (size_t)p->n_out * (size_t)np * sizeof(int32_t)) : 0;
            if (np && !wp) {
                return 0;
            }
            for (int32_t o = 0; o < p->n_out; o++) {
                for (int32_t i = 0; i < np; i++) {
                    const uint32_t lo = (uint16_t)policy_pk_weight(p, o, 2 * i);
                    const uint32_t hi = (uint16_t)policy_pk_weight(p, o, 2 * i + 1);
                    wp[o * np + i] = (int32_t)(lo | hi << 16);
                }
            }
            q->wp = wp;
            if (!last) {
                policy_avx2_rq_t *rq = policy_pk_take(buf, cap, &at, (size_t)p->n_out * sizeof *rq);
                if (!rq) {
                    return 0;
                }
                q->rq = policy_pk_rq_build(p, rq) ? rq : 0;
            }
        }
        q->rqv = 0;
        if (q->rq && V == 8) { /* the AVX2 group form of the 16-bit requantization */
            int32_t *rv = policy_pk_take(buf, cap, &at, 6 * lanes * sizeof(int32_t));
            if (!rv) {
                return 0;
            }
            for (size_t o = 0; o < lanes; o++) {
                const int in = (int32_t)o < p->n_out;
                const policy_avx2_rq_t *c = &q->rq[in ? o : 0];
                rv[o] = in ? c->mp : 0;
                rv[lanes + o] = in ? c->mn : 0;
                rv[2 * lanes + o] = in ? c->nzp : p->z_out;
                rv[3 * lanes + o] = in ? c->nzn : p->z_out;
                rv[4 * lanes + o] = in ? c->rp : 0;
                rv[5 * lanes + o] = in ? c->rn : 0;
            }
            q->rqv = rv;
        }
        q->w = w;
        q->bias = bias;
        q->mp = mv[0];
        q->mn = mv[1];
        q->ep = mv[2];
        q->en = mv[3];
    }
    return 1;
}

/* The packed networks of the SIMD paths (index path - 1) and their states: 0 not packed, 1 packing,
 * 2 ready, 3 failed (the tile path then); written once each (acquire / release). */
#define POLICY_PK_NETS (POLICY_SIMD_COUNT - 1)
static policy_pk_net_t policy_pk_nets[POLICY_PK_NETS];
static unsigned char policy_pk_bufs[POLICY_PK_NETS][POLICY_PK_CAP] __attribute__((aligned(64)));
static int policy_pk_states[POLICY_PK_NETS];

/* The packed network of `path` for layers, packed now if nobody has; NULL if it is being packed by
 * another thread, failed, or holds other layers. */
/* 0: the packed kernels are off (policy_packed_select; tests and benches of the other paths). */
static int policy_pk_on = 1;

static const policy_pk_net_t *policy_pk_net(int path, const policy_fc_q_params_t *layers, int32_t n_layers)
{
    const int k = path - 1;
    if (!layers || n_layers < 1 || k < 0 || k >= POLICY_PK_NETS || !__atomic_load_n(&policy_pk_on, __ATOMIC_RELAXED)) {
        return 0;
    }
    int st = __atomic_load_n(&policy_pk_states[k], __ATOMIC_ACQUIRE);
    if (st == 0) {
        int expect = 0;
        if (__atomic_compare_exchange_n(&policy_pk_states[k], &expect, 1, 0, __ATOMIC_ACQ_REL, __ATOMIC_ACQUIRE)) {
            const int bytes_ok = path == POLICY_SIMD_AVX512VNNI && POLICY_QMIN >= -128 && POLICY_QMAX <= 127;
            const int ok = policy_pk_build(&policy_pk_nets[k], policy_pk_bufs[k], sizeof policy_pk_bufs[k], layers,
                                           n_layers, path == POLICY_SIMD_AVX2 ? 8 : 16, bytes_ok,
                                           path == POLICY_SIMD_AVX2,
                                           path == POLICY_SIMD_AVX2 || path == POLICY_SIMD_AVX512VNNI);
            st = ok ? 2 : 3;
            __atomic_store_n(&policy_pk_states[k], st, __ATOMIC_RELEASE);
        } else {
            st = expect;
        }
    }
    if (st != 2) {
        return 0;
    }
    const policy_pk_net_t *net = &policy_pk_nets[k];
    return net->src == layers && net->n_layers == n_layers ? net : 0;
}

/* x pair / quad at step s as one int32 (broadcast). */
static inline int32_t policy_pk_bcast(const void *x, int32_t s)
{
    int32_t v;
    memcpy(&v, (const unsigned char *)x + 4 * s, sizeof v);
    return v;
}

/* Accumulators in named registers (arrays of vectors make GCC copy every vpdpbusd's accumulator);
* POLICY_PK_REP8(M, NB, MAC) expands M(j, NB, MAC) for j = 0..7, each guarded by j < NB (a constant). */
#define POLICY_PK_REP8(M, NB, MAC)                                                                                \
    M(0, NB, MAC) M(1, NB, MAC) M(2, NB, MAC) M(3, NB, MAC) M(4, NB, MAC) M(5, NB, MAC) M(6, NB, MAC) M(7, NB, MAC)

#define POLICY_PK_REP4x4(M, NB, MAC)                                                                              \
    M(0, 0, NB, MAC) M(0, 1, NB, MAC) M(0, 2, NB, MAC) M(0, 3, NB, MAC) M(1, 0, NB, MAC) M(1, 1, NB, MAC)        \
    M(1, 2, NB, MAC) M(1, 3, NB, MAC) M(2, 0, NB, MAC) M(2, 1, NB, MAC) M(2, 2, NB, MAC) M(2, 3, NB, MAC)        \
    M(3, 0, NB, MAC) M(3, 1, NB, MAC) M(3, 2, NB, MAC) M(3, 3, NB, MAC)
#define POLICY_PK_REP4(M, NB, MAC) M(0, NB, MAC) M(1, NB, MAC) M(2, NB, MAC) M(3, NB, MAC)

/* ---- AVX-512 ---------------------------------------------------------------------------------- */
#if POLICY_TILE_AVX512
#define POLICY_PK512_MAC_VNNI(acc, x, w) _mm512_dpwssd_epi32((acc), (x), (w))
#define POLICY_PK512_MAC_BW(acc, x, w) _mm512_add_epi32((acc), _mm512_madd_epi16((x), (w)))
#define POLICY_PK512_MAC_BYTES(acc, x, w) _mm512_dpbusd_epi32((acc), (x), (w))

#define POLICY_PK512_DECL(j, NB, MAC)                                                                                  \
    __m512i a##j = (j) < (NB) ? _mm512_load_si512((const void *)(L->bias + (g0 + (j)) * 16)) : _mm512_setzero_si512(); \
    __m512i b##j = _mm512_setzero_si512();
#define POLICY_PK512_STEP2(j, NB, MAC)                                                                                 \
    if ((j) < (NB)) {                                                                                             \
        a##j = MAC(a##j, x0, _mm512_load_si512((const void *)(w + (size_t)(j) * (size_t)S + (size_t)s)));        \
        b##j = MAC(b##j, x1, _mm512_load_si512((const void *)(w + (size_t)(j) * (size_t)S + (size_t)s + 1)));    \
    }
#define POLICY_PK512_STEP1(j, NB, MAC)                                                                                 \
    if ((j) < (NB)) {                                                                                             \
        a##j = MAC(a##j, x0, _mm512_load_si512((const void *)(w + (size_t)(j) * (size_t)S + (size_t)s)));        \
    }
#define POLICY_PK512_OUT(j, NB, MAC)                                                                                   \
    if ((j) < (NB)) {                                                                                             \
        policy_pk512_out(L, _mm512_add_epi32(a##j, b##j), g0 + (j), y, out);                                     \
    }

/* Group g's 16 sums: the last layer's to out (n_out lanes), else requantized into y (int16, or
 * y + 128 as bytes for a next layer of the byte form). */
__attribute__((target(POLICY_AVX512_TARGET))) static inline __attribute__((always_inline)) void
policy_pk512_out(const policy_pk_layer_t *L, __m512i acc, int32_t g, void *y, int32_t *out)
{
    const int32_t o = g * 16;
    if (!L->mp) {
        const int32_t k = L->n_out - o < 16 ? L->n_out - o : 16;
        _mm512_mask_storeu_epi32((void *)(out + o), (__mmask16)((1u << k) - 1u), acc);
        return;
    }
    const __mmask16 neg = _mm512_cmplt_epi32_mask(acc, _mm512_setzero_si512());
    const __m512i m = _mm512_mask_blend_epi32(neg, _mm512_load_si512((const void *)(L->mp + o)),
                                              _mm512_load_si512((const void *)(L->mn + o)));
    const __m512i e = _mm512_mask_blend_epi32(neg, _mm512_load_si512((const void *)(L->ep + o)),
                                              _mm512_load_si512((const void *)(L->en + o)));
    const __m512i v = policy_avx512_requant_v(acc, m, e, L->z_out, L->any_left, L->any_sat);
    if (L->bytes_out) {
        _mm_store_si128((__m128i *)y + g, _mm512_cvtepi32_epi8(_mm512_add_epi32(v, _mm512_set1_epi32(128))));
    } else {
        _mm256_store_si256((__m256i *)y + g, _mm512_cvtepi32_epi16(v));
    }
}

/* The NB groups from g0 of layer L: multiply-adds (two accumulators per group: even / odd steps),
 * then policy_pk512_out. */
#define POLICY_PK512_BLOCK(NAME, TARGET, MAC, NB)                                                                 \
    __attribute__((target(TARGET))) static inline __attribute__((always_inline)) void NAME##_b##NB(              \
        const policy_pk_layer_t *L, const void *x, int32_t g0, void *y, int32_t *out)                             \
    {                                                                                                             \
        const int32_t S = L->steps;                                                                               \
        const __m512i *w = (const __m512i *)L->w + (size_t)g0 * (size_t)S;                                       \
        POLICY_PK_REP8(POLICY_PK512_DECL, NB, MAC)                                                                     \
        int32_t s = 0;                                                                                            \
        for (; s + 2 <= S; s += 2) {                                                                              \
            const __m512i x0 = _mm512_set1_epi32(policy_pk_bcast(x, s));                                          \
            const __m512i x1 = _mm512_set1_epi32(policy_pk_bcast(x, s + 1));                                      \
            POLICY_PK_REP8(POLICY_PK512_STEP2, NB, MAC)                                                                \
        }                                                                                                         \
        if (s < S) {                                                                                              \
            const __m512i x0 = _mm512_set1_epi32(policy_pk_bcast(x, s));                                          \
            POLICY_PK_REP8(POLICY_PK512_STEP1, NB, MAC)                                                                \
        }                                                                                                         \
        POLICY_PK_REP8(POLICY_PK512_OUT, NB, MAC)                                                                      \
    }

/* A layer of one form: blocks of 8, 4, 2, 1 groups. */
#define POLICY_PK512_LAYER(NAME, TARGET, MAC)                                                                     \
    POLICY_PK512_BLOCK(NAME, TARGET, MAC, 8)                                                                      \
    POLICY_PK512_BLOCK(NAME, TARGET, MAC, 4)                                                                      \
    POLICY_PK512_BLOCK(NAME, TARGET, MAC, 2)                                                                      \
    POLICY_PK512_BLOCK(NAME, TARGET, MAC, 1)                                                                      \
    __attribute__((target(TARGET))) static inline __attribute__((always_inline)) void NAME(                      \
        const policy_pk_layer_t *L, const void *x, void *y, int32_t *out)                                         \
    {                                                                                                             \
        int32_t g = 0;                                                                                            \
        for (; g + 8 <= L->groups; g += 8) {                                                                      \
            NAME##_b8(L, x, g, y, out);                                                                           \
        }                                                                                                         \
        if (g + 4 <= L->groups) {                                                                                 \
            NAME##_b4(L, x, g, y, out);                                                                           \
            g += 4;                                                                                               \
        }                                                                                                         \
        if (g + 2 <= L->groups) {                                                                                 \
            NAME##_b2(L, x, g, y, out);                                                                           \
            g += 2;                                                                                               \
        }                                                                                                         \
        if (g < L->groups) {                                                                                      \
            NAME##_b1(L, x, g, y, out);                                                                           \
        }                                                                                                         \
    }

/* The network on one row: q (n_in int16) -> out (the last layer's n_out int32). */
#define POLICY_PK512_NET(NAME, TARGET, WORDS, BYTES)                                                              \
    __attribute__((target(TARGET))) static void NAME(const policy_pk_net_t *net, const int16_t *q, int32_t *out)  \
    {                                                                                                             \
        __attribute__((aligned(64))) int16_t act[2][POLICY_PK_ROW];                                               \
        const int32_t n0 = net->l[0].n_in;                                                                        \
        memcpy(act[1], q, (size_t)n0 * sizeof *q);                                                                \
        act[1][n0] = 0; /* the pair of an odd last input */                                                       \
        const void *x = act[1];                                                                                   \
        for (int32_t l = 0; l < net->n_layers; l++) {                                                             \
            const policy_pk_layer_t *L = &net->l[l];                                                              \
            void *y = act[l & 1];                                                                                 \
            if (L->bytes_in) {                                                                                    \
                BYTES(L, x, y, out);                                                                              \
            } else {                                                                                              \
                WORDS(L, x, y, out);                                                                              \
            }                                                                                                     \
            x = y;                                                                                                \
        }                                                                                                         \
    }

/* ---- AVX-512, four rows at once (the batch entries): each weight vector feeds four rows ------------
 * accumulators a<j><r>: group j (< NB) of row r (< 4), x broadcasts per step and row. */
#define POLICY_PK512R_DECL(j, r, NB, MAC) __m512i a##j##r = a##j##0i;
#define POLICY_PK512R_BIAS(j, NB, MAC)                                                                            \
    const __m512i a##j##0i =                                                                                      \
        (j) < (NB) ? _mm512_load_si512((const void *)(L->bias + (g0 + (j)) * 16)) : _mm512_setzero_si512();
#define POLICY_PK512R_W(j, NB, MAC)                                                                               \
    const __m512i w##j = (j) < (NB) ? _mm512_load_si512((const void *)(w + (size_t)(j) * (size_t)S + (size_t)s))  \
                                    : _mm512_setzero_si512();
#define POLICY_PK512R_MAC(j, r, NB, MAC)                                                                          \
    if ((j) < (NB)) {                                                                                             \
        a##j##r = MAC(a##j##r, x##r, w##j);                                                                       \
    }
#define POLICY_PK512R_OUT(j, r, NB, MAC)                                                                          \
    if ((j) < (NB)) {                                                                                             \
        policy_pk512_out(L, a##j##r, g0 + (j), y[r], out ? out + (r) * ldo : 0);                                 \
    }
#define POLICY_PK512R_BLOCK(NAME, TARGET, MAC, NB)                                                                \
    __attribute__((target(TARGET))) static inline __attribute__((always_inline)) void NAME##_r##NB(              \
        const policy_pk_layer_t *L, const void *const x[4], int32_t g0, void *const y[4], int32_t *out,          \
        int32_t ldo)                                                                                              \
    {                                                                                                             \
        const int32_t S = L->steps;                                                                               \
        const __m512i *w = (const __m512i *)L->w + (size_t)g0 * (size_t)S;                                       \
        POLICY_PK_REP4(POLICY_PK512R_BIAS, NB, MAC)                                                               \
        POLICY_PK_REP4x4(POLICY_PK512R_DECL, NB, MAC)                                                             \
        for (int32_t s = 0; s < S; s++) {                                                                         \
            const __m512i x0 = _mm512_set1_epi32(policy_pk_bcast(x[0], s));                                       \
            const __m512i x1 = _mm512_set1_epi32(policy_pk_bcast(x[1], s));                                       \
            const __m512i x2 = _mm512_set1_epi32(policy_pk_bcast(x[2], s));                                       \
            const __m512i x3 = _mm512_set1_epi32(policy_pk_bcast(x[3], s));                                       \
            POLICY_PK_REP4(POLICY_PK512R_W, NB, MAC)                                                              \
            POLICY_PK_REP4x4(POLICY_PK512R_MAC, NB, MAC)                                                          \
        }                                                                                                         \
        POLICY_PK_REP4x4(POLICY_PK512R_OUT, NB, MAC)                                                              \
    }
#define POLICY_PK512R_LAYER(NAME, TARGET, MAC)                                                                    \
    POLICY_PK512R_BLOCK(NAME, TARGET, MAC, 4)                                                                     \
    POLICY_PK512R_BLOCK(NAME, TARGET, MAC, 2)                                                                     \
    POLICY_PK512R_BLOCK(NAME, TARGET, MAC, 1)                                                                     \
    __attribute__((target(TARGET))) static inline __attribute__((always_inline)) void NAME##_rows(               \
        const policy_pk_layer_t *L, const void *const x[4], void *const y[4], int32_t *out, int32_t ldo)         \
    {                                                                                                             \
        int32_t g = 0;                                                                                            \
        for (; g + 4 <= L->groups; g += 4) {                                                                      \
            NAME##_r4(L, x, g, y, out, ldo);                                                                      \
        }                                                                                                         \
        if (g + 2 <= L->groups) {                                                                                 \
            NAME##_r2(L, x, g, y, out, ldo);                                                                      \
            g += 2;                                                                                               \
        }                                                                                                         \
        if (g < L->groups) {                                                                                      \
            NAME##_r1(L, x, g, y, out, ldo);                                                                      \
        }                                                                                                         \
    }

/* Four rows: q (4, ldq) int16 layer-0 inputs -> out (4, ldo), each row as the one-row kernel's. */
#define POLICY_PK512R_NET(NAME, TARGET, WORDS, BYTES)                                                             \
    __attribute__((target(TARGET))) static void NAME(const policy_pk_net_t *net, const int16_t *q, int32_t ldq,  \
                                                     int32_t *out, int32_t ldo)                                   \
    {                                                                                                             \
        __attribute__((aligned(64))) int16_t act[2][4][POLICY_PK_ROW];                                            \
        const int32_t n0 = net->l[0].n_in;                                                                        \
        for (int r = 0; r < 4; r++) {                                                                             \
            memcpy(act[1][r], q + r * ldq, (size_t)n0 * sizeof *q);                                               \
            act[1][r][n0] = 0; /* the pair of an odd last input */                                                \
        }                                                                                                         \
        for (int32_t l = 0; l < net->n_layers; l++) {                                                             \
            const policy_pk_layer_t *L = &net->l[l];                                                              \
            const void *const x[4] = {act[(l + 1) & 1][0], act[(l + 1) & 1][1], act[(l + 1) & 1][2],              \
                                      act[(l + 1) & 1][3]};                                                       \
            void *const y[4] = {act[l & 1][0], act[l & 1][1], act[l & 1][2], act[l & 1][3]};                      \
            if (L->bytes_in) {                                                                                    \
                BYTES(L, x, y, out, ldo);                                                                         \
            } else {                                                                                              \
                WORDS(L, x, y, out, ldo);                                                                         \
            }                                                                                                     \
        }                                                                                                         \
    }

POLICY_PK512_LAYER(policy_pk512bw_words, POLICY_AVX512_TARGET, POLICY_PK512_MAC_BW)
/* (no byte form off VNNI: policy_pk_build gives avx512bw words only) */
#define POLICY_PK512BW_NO_BYTES(L, x, y, out) ((void)(L), (void)(x), (void)(y), (void)(out))
POLICY_PK512_NET(policy_pk_one_avx512bw, POLICY_AVX512_TARGET, policy_pk512bw_words, POLICY_PK512BW_NO_BYTES)
POLICY_PK512R_LAYER(policy_pk512bw_words, POLICY_AVX512_TARGET, POLICY_PK512_MAC_BW)
#define POLICY_PK512BW_NO_BYTES_R(L, x, y, out, ldo) ((void)(L), (void)(x), (void)(y), (void)(out), (void)(ldo))
POLICY_PK512R_NET(policy_pk_four_avx512bw, POLICY_AVX512_TARGET, policy_pk512bw_words_rows, POLICY_PK512BW_NO_BYTES_R)
#if POLICY_TILE_VNNI
POLICY_PK512_LAYER(policy_pk512vnni_words, POLICY_AVX512_VNNI_TARGET, POLICY_PK512_MAC_VNNI)
POLICY_PK512_LAYER(policy_pk512vnni_bytes, POLICY_AVX512_VNNI_TARGET, POLICY_PK512_MAC_BYTES)
POLICY_PK512_NET(policy_pk_one_avx512vnni, POLICY_AVX512_VNNI_TARGET, policy_pk512vnni_words, policy_pk512vnni_bytes)
POLICY_PK512R_LAYER(policy_pk512vnni_words, POLICY_AVX512_VNNI_TARGET, POLICY_PK512_MAC_VNNI)
POLICY_PK512R_LAYER(policy_pk512vnni_bytes, POLICY_AVX512_VNNI_TARGET, POLICY_PK512_MAC_BYTES)
POLICY_PK512R_NET(policy_pk_four_avx512vnni, POLICY_AVX512_VNNI_TARGET, policy_pk512vnni_words_rows,
                  policy_pk512vnni_bytes_rows)
#endif
#endif /* POLICY_TILE_AVX512 */

/* ---- AVX2: words, 8 lanes ---------------------------------------------------------------------- */
#define POLICY_PK256_MAC(acc, x, w) _mm256_add_epi32((acc), _mm256_madd_epi16((x), (w)))

/* clamp(z + mbqm(a, M, e)) of 8 lanes, M and e chosen per lane by the sign of a. */
POLICY_AVX2 static inline __m256i policy_pk256_requant(const policy_pk_layer_t *L, __m256i a, int32_t o)
{
    if (L->rqv) { /* policy_avx2_requant_rq, the constants of 8 outputs by lanes */
        const size_t n = (size_t)L->groups * 8u;
#define POLICY_PK256_RQV(t) _mm256_load_si256((const __m256i *)(const void *)(L->rqv + (t) * n + o))
        return policy_avx2_requant_rqv(a, POLICY_PK256_RQV(0), POLICY_PK256_RQV(1), POLICY_PK256_RQV(2),
                                       POLICY_PK256_RQV(3), POLICY_PK256_RQV(4), POLICY_PK256_RQV(5));
#undef POLICY_PK256_RQV
    }
    const __m256i neg = _mm256_cmpgt_epi32(_mm256_setzero_si256(), a);
    const __m256i m = _mm256_blendv_epi8(_mm256_load_si256((const __m256i *)(const void *)(L->mp + o)),
                                         _mm256_load_si256((const __m256i *)(const void *)(L->mn + o)), neg);
    const __m256i e = _mm256_blendv_epi8(_mm256_load_si256((const __m256i *)(const void *)(L->ep + o)),
                                         _mm256_load_si256((const __m256i *)(const void *)(L->en + o)), neg);
#if POLICY_ROUNDING_SINGLE
    const __m256i v = policy_avx2_mbqm_single(a, m, e);
#else
    __m256i v;
    if (L->any_left || L->any_sat) {
        v = policy_avx2_mbqm_double(a, m, e);
    } else { /* every e <= 0 and M != INT32_MIN: x = a, no saturation case; then the same steps */
        const __m256i zero = _mm256_setzero_si256();
        const __m256i one = _mm256_set1_epi32(1);
        const __m256i right = _mm256_sub_epi32(zero, e);
        const __m256i nudge = _mm256_set1_epi64x((long long)1 << 30);
        const __m256i pe = _mm256_add_epi64(_mm256_mul_epi32(a, m), nudge);
        const __m256i po = _mm256_add_epi64(_mm256_mul_epi32(_mm256_srli_epi64(a, 32), _mm256_srli_epi64(m, 32)), nudge);
        const __m256i t = _mm256_blend_epi32(_mm256_srli_epi64(pe, 31), _mm256_slli_epi64(po, 1), 0xAA);
        const __m256i mask = _mm256_sub_epi32(_mm256_sllv_epi32(one, right), one);
        const __m256i thr = _mm256_sub_epi32(_mm256_srli_epi32(mask, 1), _mm256_cmpgt_epi32(zero, t));
        const __m256i up = _mm256_cmpgt_epi32(_mm256_and_si256(t, mask), thr);
        v = _mm256_sub_epi32(_mm256_srav_epi32(t, right), up);
    }
#endif
    const __m256i r = _mm256_add_epi32(_mm256_set1_epi32(L->z_out), v);
    return _mm256_min_epi32(_mm256_max_epi32(r, _mm256_set1_epi32(POLICY_QMIN)), _mm256_set1_epi32(POLICY_QMAX));
}

/* Group g's 8 sums: the last layer's to out (n_out lanes), else requantized into y (int16). */
POLICY_AVX2 static inline __attribute__((always_inline)) void policy_pk256_out(const policy_pk_layer_t *L, __m256i acc,
                                                                              int32_t g, int16_t *y, int32_t *out)
{
    const int32_t o = g * 8;
    if (!L->mp) {
        const int32_t k = L->n_out - o < 8 ? L->n_out - o : 8;
        const __m256i lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        _mm256_maskstore_epi32(out + o, _mm256_cmpgt_epi32(_mm256_set1_epi32(k), lane), acc);
        return;
    }
    const __m256i v = policy_pk256_requant(L, acc, o);
    _mm_store_si128((__m128i *)(void *)(y + o), _mm_packs_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1)));
}

/* The NB groups from g0 (one accumulator per group: the chain is vpaddd alone, 16 ymm registers). */
#define POLICY_PK256_DECL(j, NB, MAC)                                                                                  \
    __m256i a##j = (j) < (NB) ? _mm256_load_si256((const __m256i *)(const void *)(L->bias + (g0 + (j)) * 8))     \
                              : _mm256_setzero_si256();
#define POLICY_PK256_STEP(j, NB, MAC)                                                                             \
    if ((j) < (NB)) {                                                                                             \
        a##j = MAC(a##j, x0, W8 ? _mm256_cvtepi8_epi16(_mm_load_si128(w8 + (size_t)(j) * (size_t)S + (size_t)s))  \
                                : _mm256_load_si256(w + (size_t)(j) * (size_t)S + (size_t)s));                    \
    }
#define POLICY_PK256_OUT(j, NB, MAC)                                                                                   \
    if ((j) < (NB)) {                                                                                             \
        policy_pk256_out(L, a##j, g0 + (j), y, out);                                                              \
    }
#define POLICY_PK256_BLOCK(NB)                                                                                    \
    POLICY_AVX2 static inline __attribute__((always_inline)) void policy_pk256_b##NB(                            \
        const policy_pk_layer_t *L, const int W8, const int16_t *x, int32_t g0, int16_t *y, int32_t *out)         \
    {                                                                                                             \
        const int32_t S = L->steps;                                                                               \
        const __m256i *w = (const __m256i *)L->w + (size_t)g0 * (size_t)S;                                       \
        const __m128i *w8 = (const __m128i *)L->w + (size_t)g0 * (size_t)S;                                      \
        POLICY_PK_REP8(POLICY_PK256_DECL, NB, POLICY_PK256_MAC)                                                                     \
        for (int32_t s = 0; s < S; s++) {                                                                         \
            const __m256i x0 = _mm256_set1_epi32(policy_pk_bcast(x, s));                                          \
            POLICY_PK_REP8(POLICY_PK256_STEP, NB, POLICY_PK256_MAC)                                                                 \
        }                                                                                                         \
        POLICY_PK_REP8(POLICY_PK256_OUT, NB, POLICY_PK256_MAC)                                                                      \
    }

POLICY_PK256_BLOCK(8)
POLICY_PK256_BLOCK(4)
POLICY_PK256_BLOCK(2)
POLICY_PK256_BLOCK(1)

/* A layer on AVX2: blocks of 8, 4, 2, 1 groups (W8: int8 weights widened by the loads). */
POLICY_AVX2 static inline __attribute__((always_inline)) void policy_pk256_layer(const policy_pk_layer_t *L, const int W8,
                                                                                const int16_t *x, int16_t *y, int32_t *out)
{
    int32_t g = 0;
    for (; g + 8 <= L->groups; g += 8) {
        policy_pk256_b8(L, W8, x, g, y, out);
    }
    if (g + 4 <= L->groups) {
        policy_pk256_b4(L, W8, x, g, y, out);
        g += 4;
    }
    if (g + 2 <= L->groups) {
        policy_pk256_b2(L, W8, x, g, y, out);
        g += 2;
    }
    if (g < L->groups) {
        policy_pk256_b1(L, W8, x, g, y, out);
    }
}

POLICY_AVX2 static void policy_pk_one_avx2(const policy_pk_net_t *net, const int16_t *q, int32_t *out)
{
    __attribute__((aligned(64))) int16_t act[2][POLICY_PK_ROW];
    const int32_t n0 = net->l[0].n_in;
    memcpy(act[1], q, (size_t)n0 * sizeof *q);
    act[1][n0] = 0; /* the pair of an odd last input */
    const int16_t *x = act[1];
    for (int32_t l = 0; l < net->n_layers; l++) {
        const policy_pk_layer_t *L = &net->l[l];
        int16_t *y = act[l & 1];
        if (L->w8) {
            policy_pk256_layer(L, 1, x, y, out);
        } else {
            policy_pk256_layer(L, 0, x, y, out);
        }
        x = y;
    }
}

/* Four rows at once on AVX2 (the batch entries): blocks of 2 groups x 4 rows = 8 accumulators. */
#define POLICY_PK256R_BIAS(j, NB, MAC)                                                                            \
    const __m256i a##j##0i = (j) < (NB) ? _mm256_load_si256((const __m256i *)(const void *)(L->bias + (g0 + (j)) * 8)) \
                                        : _mm256_setzero_si256();
#define POLICY_PK256R_DECL(j, r, NB, MAC)                                                                         \
    __m256i a##j##r = a##j##0i;
#define POLICY_PK256R_W(j, NB, MAC)                                                                               \
    const __m256i w##j = (j) >= (NB)  ? _mm256_setzero_si256()                                                    \
                         : W8         ? _mm256_cvtepi8_epi16(_mm_load_si128(w8 + (size_t)(j) * (size_t)S + (size_t)s)) \
                                      : _mm256_load_si256(w + (size_t)(j) * (size_t)S + (size_t)s);
#define POLICY_PK256R_MAC(j, r, NB, MAC)                                                                          \
    if ((j) < (NB)) {                                                                                             \
        a##j##r = MAC(a##j##r, x##r, w##j);                                                                       \
    }
#define POLICY_PK256R_OUT(j, r, NB, MAC)                                                                          \
    if ((j) < (NB)) {                                                                                             \
        policy_pk256_out(L, a##j##r, g0 + (j), y[r], out ? out + (r) * ldo : 0);                                 \
    }
#define POLICY_PK_REP2x4(M, NB, MAC)                                                                              \
    M(0, 0, NB, MAC) M(0, 1, NB, MAC) M(0, 2, NB, MAC) M(0, 3, NB, MAC)                                           \
    M(1, 0, NB, MAC) M(1, 1, NB, MAC) M(1, 2, NB, MAC) M(1, 3, NB, MAC)
#define POLICY_PK_REP2(M, NB, MAC) M(0, NB, MAC) M(1, NB, MAC)
#define POLICY_PK256R_BLOCK(NB)                                                                                   \
    POLICY_AVX2 static inline __attribute__((always_inline)) void policy_pk256_r##NB(                            \
        const policy_pk_layer_t *L, const int W8, int16_t *const x[4], int32_t g0, int16_t *const y[4],           \
        int32_t *out, int32_t ldo)                                                                                \
    {                                                                                                             \
        const int32_t S = L->steps;                                                                               \
        const __m256i *w = (const __m256i *)L->w + (size_t)g0 * (size_t)S;                                       \
        const __m128i *w8 = (const __m128i *)L->w + (size_t)g0 * (size_t)S;                                      \
        POLICY_PK_REP2(POLICY_PK256R_BIAS, NB, POLICY_PK256_MAC)                                                  \
        POLICY_PK_REP2x4(POLICY_PK256R_DECL, NB, POLICY_PK256_MAC)                                                \
        for (int32_t s = 0; s < S; s++) {                                                                         \
            const __m256i x0 = _mm256_set1_epi32(policy_pk_bcast(x[0], s));                                       \
            const __m256i x1 = _mm256_set1_epi32(policy_pk_bcast(x[1], s));                                       \
            const __m256i x2 = _mm256_set1_epi32(policy_pk_bcast(x[2], s));                                       \
            const __m256i x3 = _mm256_set1_epi32(policy_pk_bcast(x[3], s));                                       \
            POLICY_PK_REP2(POLICY_PK256R_W, NB, POLICY_PK256_MAC)                                                 \
            POLICY_PK_REP2x4(POLICY_PK256R_MAC, NB, POLICY_PK256_MAC)                                             \
        }                                                                                                         \
        POLICY_PK_REP2x4(POLICY_PK256R_OUT, NB, POLICY_PK256_MAC)                                                 \
    }
POLICY_PK256R_BLOCK(2)
POLICY_PK256R_BLOCK(1)

POLICY_AVX2 static inline __attribute__((always_inline)) void
policy_pk256_rows(const policy_pk_layer_t *L, const int W8, int16_t *const x[4], int16_t *const y[4], int32_t *out,
                  int32_t ldo)
{
    int32_t g = 0;
    for (; g + 2 <= L->groups; g += 2) {
        policy_pk256_r2(L, W8, x, g, y, out, ldo);
    }
    if (g < L->groups) {
        policy_pk256_r1(L, W8, x, g, y, out, ldo);
    }
}

POLICY_AVX2 static void policy_pk_four_avx2(const policy_pk_net_t *net, const int16_t *q, int32_t ldq, int32_t *out,
                                            int32_t ldo)
{
    __attribute__((aligned(64))) int16_t act[2][4][POLICY_PK_ROW];
    const int32_t n0 = net->l[0].n_in;
    for (int r = 0; r < 4; r++) {
        memcpy(act[1][r], q + r * ldq, (size_t)n0 * sizeof *q);
        act[1][r][n0] = 0; /* the pair of an odd last input */
    }
    for (int32_t l = 0; l < net->n_layers; l++) {
        const policy_pk_layer_t *L = &net->l[l];
        int16_t *const x[4] = {act[(l + 1) & 1][0], act[(l + 1) & 1][1], act[(l + 1) & 1][2], act[(l + 1) & 1][3]};
        int16_t *const y[4] = {act[l & 1][0], act[l & 1][1], act[l & 1][2], act[l & 1][3]};
        if (L->w8) {
            policy_pk256_rows(L, 1, x, y, out, ldo);
        } else {
            policy_pk256_rows(L, 0, x, y, out, ldo);
        }
    }
}

#if POLICY_TILE_AVX512 && POLICY_TILE_VNNI
/* The avx512vnni batch kernel on a tile of nr (1..POLICY_WIDE_ROWS) rows: policy_net_avx512vnni's blocks
 * (vpdpwssd on word layers, vpdpbusd on byte layers) on weights packed once per process (no widening
 * or padding per tile; the byte layers' bias - 128 sum w from the pack) and, where the layer qualifies,
 * the 16-bit requantization (policy_avx512_requant_rq). q (nr, ldq) -> out (nr, ldo). */
__attribute__((target(POLICY_AVX512_VNNI_TARGET))) static void
policy_pk_tile_avx512vnni(const policy_pk_net_t *net, const int16_t *q, int32_t ldq, int32_t nr, int32_t *out,
                          int32_t ldo)
{
    int32_t act[2][POLICY_WIDE_PAIRS * POLICY_WIDE_ROWS];
    policy_avx2_rows_to_pairs(q, ldq, nr, net->l[0].n_in, act[0]);
    for (int32_t l = 0; l < net->n_layers; l++) {
        const policy_pk_layer_t *L = &net->l[l];
        const policy_fc_q_params_t *p = &net->src[l];
        const int32_t *cur = act[l & 1];
        int32_t *nxt = l == net->n_layers - 1 ? 0 : act[(l + 1) & 1];
        int32_t o = 0;
#if POLICY_AVX512_BYTES
        if (L->bytes_in) {
            const int32_t nb = (p->n_in + 3) & ~3;
            for (; o + 8 <= p->n_out; o += 8) {
                policy_avx512_bblock8(p, L->wq, nb, L->bias, cur, o, nxt, 1, out, ldo, nr, L->rq);
            }
            if (o + 4 <= p->n_out) {
                policy_avx512_bblock4(p, L->wq, nb, L->bias, cur, o, nxt, 1, out, ldo, nr, L->rq);
                o += 4;
            }
            if (o + 2 <= p->n_out) {
                policy_avx512_bblock2(p, L->wq, nb, L->bias, cur, o, nxt, 1, out, ldo, nr, L->rq);
                o += 2;
            }
            if (o < p->n_out) {
                policy_avx512_bblock1(p, L->wq, nb, L->bias, cur, o, nxt, 1, out, ldo, nr, L->rq);
            }
            continue;
        }
#endif
        const int16_t *w = (const int16_t *)(const void *)L->wp;
        const int32_t np2 = 2 * ((p->n_in + 1) / 2);
        const int nb_out = L->bytes_out;
        for (; o + 8 <= p->n_out; o += 8) {
            policy_net_avx512vnni_block8(p, w, np2, cur, o, nxt, nb_out, out, ldo, nr, L->rq);
        }
        if (o + 4 <= p->n_out) {
            policy_net_avx512vnni_block4(p, w, np2, cur, o, nxt, nb_out, out, ldo, nr, L->rq);
            o += 4;
        }
        if (o + 2 <= p->n_out) {
            policy_net_avx512vnni_block2(p, w, np2, cur, o, nxt, nb_out, out, ldo, nr, L->rq);
            o += 2;
        }
        if (o < p->n_out) {
            policy_net_avx512vnni_block1(p, w, np2, cur, o, nxt, nb_out, out, ldo, nr, L->rq);
        }
    }
}
#endif

/* Rows from which a batch on avx2 / avx512vnni takes the tile kernels (fewer: four rows / one row at
 * a time). */
#define POLICY_PK_TILE_MIN 8

/* ---- AVX2 tile of 32 rows: blocks of 2 outputs x 4 vectors of 8 rows -------------------------------------
 * Per input pair: 2 weight broadcasts and 8 vpmaddwd + vpaddd (8 accumulators), each vpmaddwd reading its x
 * vector from memory (the compilers fold the load: 10 loads and 18 instructions per 8 multiplies, plus the
 * loop's 4). Holding the 4 x vectors in registers instead saves 4 loads but adds 4 instructions: on an AMD
 * Zen 3 host it was as fast when the host was quiet and about 15 % slower when it was loaded (when every
 * instruction-bound loop ran about 1.7x slower). The 2 outputs are one pair of the next layer: requantized
 * (policy_avx2_requant_core: the 16-bit form without its clamp, the 6 constants broadcast once for the 4
 * vectors) and packed with vpackssdw + vpshufb, then clamped to [QMIN, QMAX] as int16 words (saturation to
 * int16 first changes no value that the clamp keeps). */

/* vpackssdw(y0, y1) gives y0 rows 0..3, y1 rows 0..3 (per 128-bit half, int16 saturated): interleave
 * them into pairs (y0 low word, y1 high word) of the 4 rows of each half. */
#define POLICY_PK256T_SHUF \
    _mm256_setr_epi8(0, 1, 8, 9, 2, 3, 10, 11, 4, 5, 12, 13, 6, 7, 14, 15, 0, 1, 8, 9, 2, 3, 10, 11, 4, 5, 12, 13, 6, 7, 14, 15)

POLICY_AVX2 static inline __m256i policy_pk256t_pack(__m256i y0, __m256i y1)
{
    const __m256i w = _mm256_shuffle_epi8(_mm256_packs_epi32(y0, y1), POLICY_PK256T_SHUF);
    return _mm256_min_epi16(_mm256_max_epi16(w, _mm256_set1_epi16(POLICY_QMIN)), _mm256_set1_epi16(POLICY_QMAX));
}

#define POLICY_PK256T_X(v) __m256i x##v = _mm256_load_si256((const __m256i *)(const void *)(x + 8 * (v)));
#define POLICY_PK256T_MAC(k, v) a##k##v = _mm256_add_epi32(a##k##v, _mm256_madd_epi16(x##v, w##k))
#define POLICY_PK256T_REP4(M, k) M(k, 0) M(k, 1) M(k, 2) M(k, 3)
#define POLICY_PK256T_DECL(k, v) __m256i a##k##v = b##k;
#define POLICY_PK256T_SEMI(k, v) POLICY_PK256T_MAC(k, v);

/* y[v] = the requantized r[v] (v < 4) of the output of constants c (policy_avx2_rq_t *) */
#define POLICY_PK256T_RQ4(y, r, c)                                                                                \
    {                                                                                                             \
        const __m256i mp = _mm256_set1_epi32((c)->mp), mn = _mm256_set1_epi32((c)->mn);                           \
        const __m256i zp = _mm256_set1_epi32((c)->nzp), zn = _mm256_set1_epi32((c)->nzn);                         \
        const __m256i rp = _mm256_set1_epi32((c)->rp), rn = _mm256_set1_epi32((c)->rn);                           \
        for (int32_t v = 0; v < 4; v++) {                                                                         \
            y[v] = policy_avx2_requant_core(r[v], mp, mn, zp, zn, rp, rn);                                        \
        }                                                                                                         \
    }

/* The last layer's K (1, 2) outputs from o0: int32 sums of rows < nr to out (nr, ldo). */
POLICY_AVX2 static inline __attribute__((always_inline)) void policy_pk256t_store(__m256i a, int32_t o, int32_t v,
                                                                                 int32_t nr, int32_t *out, int32_t ldo)
{
    __attribute__((aligned(32))) int32_t tmp[8] = {0}; /* (zeroed for the static checker, which cannot see the store) */
    _mm256_store_si256((__m256i *)(void *)tmp, a);
    for (int32_t r = 0; r < 8 && 8 * v + r < nr; r++) {
        out[(8 * v + r) * ldo + o] = tmp[r];
    }
}

/* Outputs o0, o0 + 1 (K = 2) or o0 alone (K = 1, the last odd output: the pair's high half 0) on the
 * 32 rows of cur (pairs, act[p * 32 + r]) -> nxt (pairs) or, on the last layer (nxt NULL), out. */
#define POLICY_PK256T_BLOCK(K)                                                                                    \
    POLICY_AVX2 static inline __attribute__((always_inline)) void policy_pk256t_b##K(                            \
        const policy_fc_q_params_t *p, const int32_t *wp, int32_t np, const policy_avx2_rq_t *rq,                 \
        const int32_t *cur, int32_t o0, int32_t *nxt, int32_t *out, int32_t ldo, int32_t nr)                      \
    {                                                                                                             \
        const __m256i b0 = _mm256_set1_epi32(p->bias[o0]);                                                      \
        const __m256i b1 = _mm256_set1_epi32(p->bias[o0 + (K) - 1]); /* (K = 1: unused) */                          \
        POLICY_PK256T_REP4(POLICY_PK256T_DECL, 0)                                                                 \
        POLICY_PK256T_REP4(POLICY_PK256T_DECL, 1)                                                                 \
        const int32_t *w0p = wp + o0 * np, *w1p = wp + (o0 + (K) - 1) * np;                                       \
        for (int32_t i = 0; i < np; i++) {                                                                        \
            const int32_t *x = cur + i * POLICY_WIDE_ROWS;                                                        \
            POLICY_PK256T_X(0) POLICY_PK256T_X(1) POLICY_PK256T_X(2) POLICY_PK256T_X(3)                           \
            const __m256i w0 = _mm256_set1_epi32(w0p[i]);                                                         \
            POLICY_PK256T_REP4(POLICY_PK256T_SEMI, 0)                                                             \
            if ((K) > 1) {                                                                                        \
                const __m256i w1 = _mm256_set1_epi32(w1p[i]);                                                     \
                POLICY_PK256T_REP4(POLICY_PK256T_SEMI, 1)                                                         \
            }                                                                                                     \
        }                                                                                                         \
        const __m256i r0[4] = {a00, a01, a02, a03}, r1[4] = {a10, a11, a12, a13};                                 \
        if (!nxt) {                                                                                               \
            for (int32_t v = 0; v < 4; v++) {                                                                     \
                policy_pk256t_store(r0[v], o0, v, nr, out, ldo);                                                  \
                if ((K) > 1) {                                                                                    \
                    policy_pk256t_store(r1[v], o0 + 1, v, nr, out, ldo);                                          \
                }                                                                                                 \
            }                                                                                                     \
            return;                                                                                               \
        }                                                                                                         \
        int32_t *d = nxt + (o0 / 2) * POLICY_WIDE_ROWS;                                                           \
        if (rq) { /* one output at a time: its 6 constants, then the next output's (no spills) */               \
            __m256i y0[4], y1[4];                                                                                 \
            const policy_avx2_rq_t *c = rq + o0;                                                                  \
            POLICY_PK256T_RQ4(y0, r0, c)                                                                          \
            if ((K) > 1) {                                                                                        \
                c = rq + o0 + 1;                                                                                  \
                POLICY_PK256T_RQ4(y1, r1, c)                                                                      \
            } else { /* the odd last output: the pair's high half 0 (the clamp keeps 0) */                       \
                y1[0] = y1[1] = y1[2] = y1[3] = _mm256_setzero_si256();                                           \
            }                                                                                                     \
            for (int32_t v = 0; v < 4; v++) {                                                                     \
                _mm256_store_si256((__m256i *)(void *)(d + 8 * v), policy_pk256t_pack(y0[v], y1[v]));             \
            }                                                                                                     \
            return;                                                                                               \
        }                                                                                                         \
        const int32_t mp0 = policy_mult(p->m_pos[o0]), mn0 = policy_mult(p->m_neg[o0]);                          \
        const int32_t o1 = o0 + (K) - 1;                                                                          \
        const int32_t mp1 = policy_mult(p->m_pos[o1]), mn1 = policy_mult(p->m_neg[o1]);                          \
        for (int32_t v = 0; v < 4; v++) {                                                                         \
            const __m256i y0 = policy_avx2_requant(r0[v], mp0, p->e_pos[o0], mn0, p->e_neg[o0], p->z_out);        \
            const __m256i y1 = (K) > 1 ? policy_avx2_requant(r1[v], mp1, p->e_pos[o1], mn1, p->e_neg[o1], p->z_out) \
                                       : _mm256_setzero_si256();                                                  \
            _mm256_store_si256((__m256i *)(void *)(d + 8 * v), POLICY_AVX2_PACK(y0, y1));                        \
        }                                                                                                         \
    }

POLICY_PK256T_BLOCK(2)
POLICY_PK256T_BLOCK(1)

/* One layer on a tile of 17..32 rows (rows past nr: zero inputs, their results never stored to out). */
POLICY_AVX2 static inline __attribute__((always_inline)) void
policy_pk256t_layer(const policy_fc_q_params_t *p, const int32_t *wp, const policy_avx2_rq_t *rq, const int32_t *cur,
                    int32_t *nxt, int32_t nr, int32_t *out, int32_t ldo)
{
    const int32_t np = (p->n_in + 1) / 2;
    int32_t o = 0;
    for (; o + 2 <= p->n_out; o += 2) {
        policy_pk256t_b2(p, wp, np, rq, cur, o, nxt, out, ldo, nr);
    }
    if (o < p->n_out) {
        policy_pk256t_b1(p, wp, np, rq, cur, o, nxt, out, ldo, nr);
    }
}

/* The AVX2 batch kernel on a tile of nr (1..POLICY_WIDE_ROWS) rows, rows in lanes, on the pairs packed
 * once per process (no widening per tile) and, on the layers that qualify, the 16-bit requantization:
 * more than 16 rows the 32-row blocks above, else policy_net_avx2's blocks of 16 rows. q (nr, ldq) int16
 * layer-0 inputs (no padding) -> out (nr, ldo). */
POLICY_AVX2 static void policy_pk_tile_avx2(const policy_pk_net_t *net, const int16_t *q, int32_t ldq, int32_t nr,
                                            int32_t *out, int32_t ldo)
{
    __attribute__((aligned(32))) int32_t act[2][POLICY_AVX2_WIDE_PAIRS * POLICY_WIDE_ROWS];
    policy_avx2_rows_to_pairs(q, ldq, nr, net->l[0].n_in, act[0]);
    for (int32_t l = 0; l < net->n_layers; l++) {
        const policy_pk_layer_t *L = &net->l[l];
        int32_t *nxt = l == net->n_layers - 1 ? 0 : act[(l + 1) & 1];
        if (nr > 16) {
            policy_pk256t_layer(&net->src[l], L->wp, L->rq, act[l & 1], nxt, nr, out, ldo);
        } else {
            policy_avx2_tile_layers(&net->src[l], L->wp, L->rq, act[l & 1], nxt, nr, out, ldo);
        }
    }
}

#endif /* POLICY_FC_PACKED_H */
