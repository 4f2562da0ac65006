/*
 * policy_fc_tile.c - fully connected layers over a tile of rows (the host batch path).
 *
 * The same integers as policy_fc_s8.c / policy_fc_s16.c / policy_fc_w16.c, computed for up to
 * POLICY_TILE_ROWS observations per pass over a layer's weights:
 *   acc[r][o] = bias[o] + sum_i w[o,i] * x[r][i]        int32 (the generator's bound covers every
 *                                                       partial sum in any order: same result)
 *   y[r][o]   = clamp(z_out + mbqm(acc[r][o], acc >= 0 ? m_pos/e_pos : m_neg/e_neg), QMIN, QMAX)
 * Activations are held as int16 in both integer builds (int8 values in the int8 build), so one
 * kernel serves every layer; the weights (int8, or int16 for a POLICY_FIRST_W16 first layer)
 * are the generated row-major arrays, read in place.
 *
 * The portable kernel below is written for the compiler's vectorizer: each weight row is read once
 * per tile and multiplied into four rows at a time (restrict, unit stride: int8 -> int16 widening
 * multiply-adds), the requantization runs over a row of accumulators without branches. On x86-64
 * (GCC/clang) the AVX2 (policy_fc_tile_avx2.h), AVX-512 (policy_fc_tile_avx512.h) and packed
 * (policy_fc_packed.h) kernels are compiled in with target attributes, so the default
 * libpolicy.so still runs on any x86-64; the dispatch below picks one path per process at the first
 * call (POLICY_SIMD, else the best the CPU has: policy_kernels.h). -DPOLICY_TILE_SIMD=0 builds the
 * portable kernel only.
 * Layout: x (nr, ldx) int16 row-major, y (nr, ldy), acc (nr, lda); x and y must not alias.
 * Not used on Cortex-M (POLICY_TILE_ROWS == 1 there: policy.c runs the reference kernels).
 */
#include <stdlib.h>
#include <string.h>

#include "policy_kernels.h"

#if POLICY_TILE_ROWS > 1
/* --- the host SIMD dispatch (every host build, float32 too) -------------------------------- */

static const char *const policy_simd_names[POLICY_SIMD_COUNT] = {
    [POLICY_SIMD_SCALAR] = "scalar",
    [POLICY_SIMD_AVX2] = "avx2",
    [POLICY_SIMD_AVX512BW] = "avx512bw",
    [POLICY_SIMD_AVX512VNNI] = "avx512vnni",
};

const char *policy_simd_name(int path)
{
    return path >= 0 && path < POLICY_SIMD_COUNT ? policy_simd_names[path] : "unknown";
}

/* The float32 build has no VNNI kernel: its top path is POLICY_SIMD_AVX512BW (AVX-512F/BW/VL CPUs). */
#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
#define POLICY_SIMD_TOP_VNNI 0
#else
#define POLICY_SIMD_TOP_VNNI POLICY_TILE_VNNI
#endif

int policy_simd_available(int path)
{
    switch (path) {
    case POLICY_SIMD_SCALAR:
        return 1;
#if POLICY_TILE_SIMD
    case POLICY_SIMD_AVX2:
        return __builtin_cpu_supports("avx2") != 0;
#if POLICY_TILE_AVX512
    case POLICY_SIMD_AVX512BW:
        return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
               __builtin_cpu_supports("avx512vl"); /* && gives 0 or 1 */
#if POLICY_SIMD_TOP_VNNI
    case POLICY_SIMD_AVX512VNNI:
        return policy_simd_available(POLICY_SIMD_AVX512BW) && __builtin_cpu_supports("avx512vnni");
#endif
#endif
#endif
    default:
        return 0;
    }
}

#if POLICY_TILE_SIMD
/* The best available path at or below `cap` (POLICY_SIMD_AUTO: the best there is). */
static int policy_simd_best(int cap)
{
    int p = cap < 0 || cap >= POLICY_SIMD_COUNT ? POLICY_SIMD_COUNT - 1 : cap;
    while (p > 0 && !policy_simd_available(p)) {
        p--;
    }
    return p;
}

/* The one piece of mutable state of a host SIMD build: the path in effect, -1 until the first use
 * resolves it (POLICY_SIMD from the environment, else the best the CPU has). Every thread that
 * resolves it computes the same value; relaxed atomics make the read and the write whole. */
static int policy_simd_state = -1;

/* POLICY_SIMD = scalar | avx2 | avx512bw | avx512vnni | auto: the path, or the best available
 * below it when the CPU or the build lacks it; unset, empty or another value: auto. */
static int policy_simd_from_env(void)
{
    const char *e = getenv("POLICY_SIMD");
    if (e) {
        for (int p = 0; p < POLICY_SIMD_COUNT; p++) {
            if (strcmp(e, policy_simd_names[p]) == 0) {
                return policy_simd_best(p);
            }
        }
    }
    return policy_simd_best(POLICY_SIMD_AUTO);
}

int policy_simd_path(void)
{
    int p = __atomic_load_n(&policy_simd_state, __ATOMIC_RELAXED);
    if (p < 0) {
        p = policy_simd_from_env();
        __atomic_store_n(&policy_simd_state, p, __ATOMIC_RELAXED);
    }
    return p;
}

int policy_simd_select(int path)
{
    if (path == POLICY_SIMD_AUTO) {
        path = policy_simd_best(POLICY_SIMD_AUTO);
    } else if (!policy_simd_available(path)) {
        return -1;
    }
    __atomic_store_n(&policy_simd_state, path, __ATOMIC_RELAXED);
    return path;
}
#else
int policy_simd_path(void)
{
    return POLICY_SIMD_SCALAR;
}

int policy_simd_select(int path)
{
    return path == POLICY_SIMD_AUTO || path == POLICY_SIMD_SCALAR ? POLICY_SIMD_SCALAR : -1;
}
#endif
#endif /* POLICY_TILE_ROWS > 1 */

#if POLICY_TILE_ROWS > 1 && !(defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32)
#include "policy_rescale.h"

#if defined(__GNUC__)
#define POLICY_TILE_INLINE static inline __attribute__((always_inline))
#else
#define POLICY_TILE_INLINE static inline
#endif

/* Four rows x0..x3 (stride ldx) dotted with one weight row: the weights are widened once per
 * element for four products. */
#define POLICY_TILE_DOT4(WT)                                                                       \
    POLICY_TILE_INLINE void policy_tile_dot4_##WT(const WT *restrict w, const int16_t *restrict x, int32_t ldx, \
                                      int32_t n, int32_t bias, int32_t *restrict acc, int32_t lda)  \
    {                                                                                              \
        const int16_t *restrict x0 = x;                                                            \
        const int16_t *restrict x1 = x + ldx;                                                      \
        const int16_t *restrict x2 = x + 2 * ldx;                                                  \
        const int16_t *restrict x3 = x + 3 * ldx;                                                  \
        int32_t s0 = 0, s1 = 0, s2 = 0, s3 = 0;                                                    \
        for (int32_t i = 0; i < n; i++) {                                                          \
            const int32_t wi = w[i];                                                               \
            s0 += wi * x0[i];                                                                      \
            s1 += wi * x1[i];                                                                      \
            s2 += wi * x2[i];                                                                      \
            s3 += wi * x3[i];                                                                      \
        }                                                                                          \
        acc[0] = bias + s0;                                                                        \
        acc[lda] = bias + s1;                                                                      \
        acc[2 * lda] = bias + s2;                                                                  \
        acc[3 * lda] = bias + s3;                                                                  \
    }                                                                                              \
    POLICY_TILE_INLINE int32_t policy_tile_dot1_##WT(const WT *restrict w, const int16_t *restrict x, int32_t n, \
                                         int32_t bias)                                             \
    {                                                                                              \
        int32_t s = 0;                                                                             \
        for (int32_t i = 0; i < n; i++) {                                                          \
            s += (int32_t)w[i] * x[i];                                                             \
        }                                                                                          \
        return bias + s;                                                                           \
    }

POLICY_TILE_DOT4(int8_t)
POLICY_TILE_DOT4(int16_t)

/* acc[r][o] for r < nr, o < n_out: weight row o is read once and applied to four rows at a time. */
#define POLICY_TILE_ACC(WT, WPTR)                                                                  \
    POLICY_TILE_INLINE void policy_tile_acc_##WT(const policy_fc_q_params_t *p, const int16_t *x, int32_t ldx,  \
                                     int32_t nr, int32_t *acc, int32_t lda)                        \
    {                                                                                              \
        const int32_t n = p->n_in;                                                                 \
        for (int32_t o = 0; o < p->n_out; o++) {                                                   \
            const WT *w = WPTR + o * n;                                                            \
            int32_t r = 0;                                                                         \
            for (; r + 4 <= nr; r += 4) {                                                          \
                policy_tile_dot4_##WT(w, x + r * ldx, ldx, n, p->bias[o], acc + r * lda + o, lda); \
            }                                                                                      \
            for (; r < nr; r++) {                                                                  \
                acc[r * lda + o] = policy_tile_dot1_##WT(w, x + r * ldx, n, p->bias[o]);           \
            }                                                                                      \
        }                                                                                          \
    }

POLICY_TILE_ACC(int8_t, p->w)
POLICY_TILE_ACC(int16_t, p->w16)

/* y[o] = clamp(z_out + mbqm(acc[o], sign-selected multiplier)) for one row, written without
 * branches or conditional loads so that it vectorizes (AVX2: vpmuldq, vpsllvd/vpsravd).
 * Double rounding is policy_mbqm_double spelled out: x = acc * 2^left (proven in int32),
 * srdhm = bits 31..62 of x*m + 2^30 (the same bits whether the 64-bit shift is arithmetic or
 * logical), INT32_MIN*INT32_MIN -> INT32_MAX, then rdbpot by `right` (ties away from zero). */
POLICY_TILE_INLINE void policy_tile_requant(const policy_fc_q_params_t *p, const int32_t *restrict acc,
                                            int16_t *restrict y)
{
    const int16_t *restrict m_pos = p->m_pos;
    const int16_t *restrict m_neg = p->m_neg;
    const int8_t *restrict e_pos = p->e_pos;
    const int8_t *restrict e_neg = p->e_neg;
    const int32_t z = p->z_out;
    for (int32_t o = 0; o < p->n_out; o++) {
        const int32_t a = acc[o];
        const int32_t mp = m_pos[o], mn = m_neg[o], ep = e_pos[o], en = e_neg[o];
        const int32_t m = (a >= 0 ? mp : mn) * 65536; /* policy_mult */
        const int32_t e = a >= 0 ? ep : en;
#if POLICY_ROUNDING_SINGLE
        const int32_t v = policy_mbqm_single(a, m, e);
#else
        const int32_t left = e > 0 ? e : 0;
        const int32_t right = e > 0 ? 0 : -e;
        const int32_t x = (int32_t)((uint32_t)a << left);
        const int64_t ab = (int64_t)x * m + ((int64_t)1 << 30);
        int32_t t = (int32_t)(uint32_t)((uint64_t)ab >> 31);
        t = (x == INT32_MIN && m == INT32_MIN) ? INT32_MAX : t;
        const int32_t mask = (int32_t)((1u << right) - 1u);
        const int32_t thr = (mask >> 1) + (t < 0);
        const int32_t v = (t >> right) + ((t & mask) > thr);
#endif
        const int32_t q = z + v;
        y[o] = (int16_t)(q < POLICY_QMIN ? POLICY_QMIN : (q > POLICY_QMAX ? POLICY_QMAX : q));
    }
}

#if POLICY_TILE_SIMD
#include "policy_fc_tile_avx2.h"
#if POLICY_TILE_AVX512
#include "policy_fc_tile_avx512.h"
#endif
#include "policy_fc_packed.h"
#endif

int policy_net_wide(const policy_fc_q_params_t *layers, int32_t n_layers, const int16_t *q, int32_t ldq, int32_t nr,
                    int32_t *out, int32_t ldo)
{
#if POLICY_TILE_SIMD
    const int path = policy_simd_path();
    if (path == POLICY_SIMD_SCALAR || !out) {
        return path != POLICY_SIMD_SCALAR; /* out == NULL: the query */
    }
    switch (path) {
#if POLICY_TILE_AVX512
#if POLICY_TILE_VNNI
    case POLICY_SIMD_AVX512VNNI:
        policy_net_avx512vnni(layers, n_layers, q, ldq, nr, out, ldo);
        break;
#endif
    case POLICY_SIMD_AVX512BW:
        policy_net_avx512bw(layers, n_layers, q, ldq, nr, out, ldo);
        break;
#endif
    default:
        policy_net_avx2(layers, n_layers, q, ldq, nr, out, ldo);
        break;
    }
    return 1;
#else
    (void)layers, (void)n_layers, (void)q, (void)ldq, (void)nr, (void)out, (void)ldo;
    return 0;
#endif
}

int policy_net_one(const policy_fc_q_params_t *layers, int32_t n_layers, const int16_t *q, int32_t *out)
{
#if POLICY_TILE_SIMD
    const int path = policy_simd_path();
    if (path == POLICY_SIMD_SCALAR || !out) {
        return path != POLICY_SIMD_SCALAR; /* out == NULL: the query */
    }
    const policy_pk_net_t *net = policy_pk_net(path, layers, n_layers);
    if (!net) {
        return 0; /* being packed by another thread (or not packable): the caller's tile path */
    }
    switch (path) {
#if POLICY_TILE_AVX512
#if POLICY_TILE_VNNI
    case POLICY_SIMD_AVX512VNNI:
        policy_pk_one_avx512vnni(net, q, out);
        break;
#endif
    case POLICY_SIMD_AVX512BW:
        policy_pk_one_avx512bw(net, q, out);
        break;
#endif
    default:
        policy_pk_one_avx2(net, q, out);
        break;
    }
    return 1;
#else
    (void)layers, (void)n_layers, (void)q, (void)out;
    return 0;
#endif
}

int policy_packed_select(int on)
{
#if POLICY_TILE_SIMD
    return __atomic_exchange_n(&policy_pk_on, on != 0, __ATOMIC_RELAXED);
#else
    (void)on;
    return 0;
#endif
}

int policy_net_packed_rows(const policy_fc_q_params_t *layers, int32_t n_layers, const int16_t *q, int32_t ldq,
                           int32_t nr, int32_t *out, int32_t ldo)
{
#if POLICY_TILE_SIMD
    const int path = policy_simd_path();
    if (path == POLICY_SIMD_SCALAR) {
        return 0;
    }
    const policy_pk_net_t *net = policy_pk_net(path, layers, n_layers);
    if (!net || !out) {
        return net != 0; /* out == NULL: the query */
    }
    int32_t r = 0;
    /* tiles of POLICY_PK_TILE_MIN..32 rows: rows in lanes on the packed weights (avx2, avx512vnni) */
    while (nr - r >= POLICY_PK_TILE_MIN && (path == POLICY_SIMD_AVX2 || path == POLICY_SIMD_AVX512VNNI)) {
        const int32_t k = nr - r < POLICY_WIDE_ROWS ? nr - r : POLICY_WIDE_ROWS;
#if POLICY_TILE_AVX512 && POLICY_TILE_VNNI
        if (path == POLICY_SIMD_AVX512VNNI) {
            policy_pk_tile_avx512vnni(net, q + r * ldq, ldq, k, out + r * ldo, ldo);
        } else
#endif
        {
            policy_pk_tile_avx2(net, q + r * ldq, ldq, k, out + r * ldo, ldo);
        }
        r += k;
    }
    for (; r + 4 <= nr; r += 4) {
        switch (path) {
#if POLICY_TILE_AVX512
#if POLICY_TILE_VNNI
        case POLICY_SIMD_AVX512VNNI:
            policy_pk_four_avx512vnni(net, q + r * ldq, ldq, out + r * ldo, ldo);
            break;
#endif
        case POLICY_SIMD_AVX512BW:
            policy_pk_four_avx512bw(net, q + r * ldq, ldq, out + r * ldo, ldo);
            break;
#endif
        default:
            policy_pk_four_avx2(net, q + r * ldq, ldq, out + r * ldo, ldo);
            break;
        }
    }
    for (; r < nr; r++) {
        switch (path) {
#if POLICY_TILE_AVX512
#if POLICY_TILE_VNNI
        case POLICY_SIMD_AVX512VNNI:
            policy_pk_one_avx512vnni(net, q + r * ldq, out + r * ldo);
            break;
#endif
        case POLICY_SIMD_AVX512BW:
            policy_pk_one_avx512bw(net, q + r * ldq, out + r * ldo);
            break;
#endif
        default:
            policy_pk_one_avx2(net, q + r * ldq, out + r * ldo);
            break;
        }
    }
    return 1;
#else
    (void)layers, (void)n_layers, (void)q, (void)ldq, (void)nr, (void)out, (void)ldo;
    return 0;
#endif
}

void policy_fc_tile(const policy_fc_q_params_t *p, const int16_t *x, int32_t ldx, int32_t nr, int16_t *y,
                    int32_t ldy)
{
    int32_t acc[POLICY_TILE_ROWS * POLICY_MAX_WIDTH];
    const int32_t pad = ((p->n_out + 15) & ~15) < ldy ? ((p->n_out + 15) & ~15) : ldy;
    for (int32_t r = 0; r < nr; r++) { /* the next layer reads inputs in chunks of 16 */
        for (int32_t o = p->n_out; o < pad; o++) {
            y[r * ldy + o] = 0;
        }
    }
#if POLICY_TILE_SIMD
    if (policy_simd_path() != POLICY_SIMD_SCALAR) {
        policy_fc_rows_avx2(p, x, ldx, nr, y, ldy, 0, 0);
        return;
    }
#endif
    if (p->w16) {
        policy_tile_acc_int16_t(p, x, ldx, nr, acc, POLICY_MAX_WIDTH);
    } else {
        policy_tile_acc_int8_t(p, x, ldx, nr, acc, POLICY_MAX_WIDTH);
    }
    for (int32_t r = 0; r < nr; r++) {
        policy_tile_requant(p, acc + r * POLICY_MAX_WIDTH, y + r * ldy);
    }
}

void policy_fc_tile_acc(const policy_fc_q_params_t *p, const int16_t *x, int32_t ldx, int32_t nr, int32_t *acc,
                        int32_t lda)
{
#if POLICY_TILE_SIMD
    if (policy_simd_path() != POLICY_SIMD_SCALAR) {
        policy_fc_rows_avx2(p, x, ldx, nr, 0, 0, acc, lda);
        return;
    }
#endif
    if (p->w16) {
        policy_tile_acc_int16_t(p, x, ldx, nr, acc, lda);
    } else {
        policy_tile_acc_int8_t(p, x, ldx, nr, acc, lda);
    }
}

#else
typedef int policy_fc_tile_unused_t; /* ISO C forbids an empty translation unit */
#endif
