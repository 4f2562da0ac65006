/*
 * policy_fc_s8.c - fully connected layers with int8 per-channel weights: the one layer loop of the
 * integer kernels, int8 activations (policy_fc_s8, policy_fc_acc_s8; this file) and int16 activations
 * (policy_fc_s16, policy_fc_acc_s16, policy_fc_s16_s8: entries in policy_fc_s16.c).
 *
 *   acc[o] = bias[o] + sum_i w[o,i] * x[i]            int32 (no overflow: bound proven by the generator)
 *   y[o]   = clamp(z_out + mbqm(acc[o], acc[o] >= 0 ? m_pos[o], e_pos[o] : m_neg[o], e_neg[o]),
 *                  QMIN, QMAX)                         fused ReLU / LeakyReLU / PReLU / linear
 *            QMIN, QMAX = -128, 127 (int8 outputs) or -32768, 32767 (int16, z_out = 0)
 * Rounding: policy_mbqm (policy_rescale.h, through policy_mbqm16), the mode named in policy_weights.h.
 * Layout: w (n_out, n_in) row-major; x (n_in,); y (n_out,). x and y must not alias.
 *
 * One loop over blocks of output rows, the dot products inline in it: each block reads the inputs
 * once and widens them once for all its rows (a short last block repeats a row rather than read
 * past the weights). Only the order of the int32 additions differs between the bodies below; every
 * partial sum is bounded by |bias| + sum_i |w_i x_i|, which the generator proves < 2^31, so no order
 * overflows and all give the same acc:
 *   Cortex-M4/M7/M33 (DSP extension): per 4 inputs one LDR and two SXTB16 (int8: bytes 0, 2, and
 *     with the instruction's ROR #8 bytes 1, 3, as int16 pairs), or two LDR and PKHBT/PKHTB (int16:
 *     (x0, x1), (x2, x3) -> (x0, x2), (x1, x3)); per row one LDR, SXTB16, SXTB16 ROR #8 and two
 *     SMLAD. 4 rows per block at -O2 (13 registers; 23 / 24 instructions per 16 multiply-
 *     accumulates; int8 inputs 8 per loop iteration, the loop entered in its middle for an odd count
 *     of quads, int16 inputs (a first layer) 4; one copy of the loop per output type, the block's
 *     four requantizations inline for int8 outputs, in a loop for int16 outputs), 2 at -Os (10
 *     registers, a smaller frame and less code; one copy for every kernel). int16 builds build the
 *     loop for int16 inputs only.
 *   Cortex-M0/M0+/M23 (Thumb-1): 2 rows per block. LDRSB / LDRSH take only a register offset, so one
 *     negative index, counted up to zero by the ADDS that ends the iteration, addresses the input
 *     and both rows from their end pointers: 9 instructions per 2 multiply-accumulates (int8; at -O2
 *     two inputs per iteration, 17 per 4), 10 for int16 inputs (their base steps by one as well).
 *   elsewhere (hosts with -DPOLICY_TILE_ROWS=1, Cortex-M3): portable C, one row unrolled by 4.
 * -DPOLICY_NO_ASM (or -DPOLICY_NO_DSP for the DSP bodies) selects the portable C on any core.
 */
#include "policy_kernels.h"
#include "policy_rescale.h"

/* The assembly needs up to 13 free registers: optimized builds only (-O0 keeps a frame pointer and
 * every variable in memory, and takes the portable C). */
#if defined(__ARM_FEATURE_DSP) && __ARM_FEATURE_DSP && !defined(POLICY_NO_DSP) && !defined(POLICY_FAST_DOT) && \
    !defined(POLICY_NO_ASM) && defined(__OPTIMIZE__)
#define POLICY_FC_DSP 1
#else
#define POLICY_FC_DSP 0
#endif
#if !POLICY_FC_DSP && defined(__ARM_ARCH_ISA_THUMB) && __ARM_ARCH_ISA_THUMB == 1 && !defined(POLICY_NO_ASM) && \
    defined(__OPTIMIZE__)
#define POLICY_FC_T1 1
#else
#define POLICY_FC_T1 0
#endif

#if POLICY_FC_DSP
/* Four inputs for rows w0 and w0 + s (s = n, or 0 to run one row twice); w0 and xp advance by 4. */
#define POLICY_S8_QUAD_DSP                     \
    "ldr %[x13], [%[xp]], #4\n\t"              \
    "sxtb16 %[x02], %[x13]\n\t"                \
    "sxtb16 %[x13], %[x13], ror #8\n\t"        \
    "ldr %[u], [%[w0], %[s]]\n\t"              \
    "sxtb16 %[t], %[u]\n\t"                    \
    "smlad %[a1], %[t], %[x02], %[a1]\n\t"     \
    "sxtb16 %[u], %[u], ror #8\n\t"            \
    "smlad %[a1], %[u], %[x13], %[a1]\n\t"     \
    "ldr %[u], [%[w0]], #4\n\t"                \
    "sxtb16 %[t], %[u]\n\t"                    \
    "smlad %[a0], %[t], %[x02], %[a0]\n\t"     \
    "sxtb16 %[u], %[u], ror #8\n\t"            \
    "smlad %[a0], %[u], %[x13], %[a0]\n\t"
#define POLICY_S8_DSP_OPERANDS                                                                   \
    : [a0] "+r"(a0), [a1] "+r"(a1), [xp] "+r"(xp), [w0] "+r"(w0), [q] "+r"(q), [x02] "=&r"(xa), \
      [x13] "=&r"(xb), [t] "=&r"(t), [u] "=&r"(u)                                              \
    : [s] "r"(s)                                                                                 \
    : "cc", "memory"

/* Four inputs for rows w0 and w0 + s (s = n, or 0 to run one row twice); w0 advances by 4, xp by 8.
 * xa, xb take (x0, x1), (x2, x3); then xa = (x0, x2) and t = (x1, x3); xb and u are the rows' temps. */
#define POLICY_S16_QUAD_DSP                          \
    "ldr %[xa], [%[xp]], #4\n\t"                     \
    "ldr %[xb], [%[xp]], #4\n\t"                     \
    "pkhtb %[t], %[xb], %[xa], asr #16\n\t"          \
    "pkhbt %[xa], %[xa], %[xb], lsl #16\n\t"         \
    "ldr %[u], [%[w0], %[s]]\n\t"                    \
    "sxtb16 %[xb], %[u]\n\t"                         \
    "smlad %[a1], %[xb], %[xa], %[a1]\n\t"           \
    "sxtb16 %[u], %[u], ror #8\n\t"                  \
    "smlad %[a1], %[u], %[t], %[a1]\n\t"             \
    "ldr %[u], [%[w0]], #4\n\t"                      \
    "sxtb16 %[xb], %[u]\n\t"                         \
    "smlad %[a0], %[xb], %[xa], %[a0]\n\t"           \
    "sxtb16 %[u], %[u], ror #8\n\t"                  \
    "smlad %[a0], %[u], %[t], %[a0]\n\t"
#define POLICY_S16_DSP_OPERANDS                                                                  \
    : [a0] "+r"(a0), [a1] "+r"(a1), [xp] "+r"(xp), [w0] "+r"(w0), [q] "+r"(q), [xa] "=&r"(xa), \
      [xb] "=&r"(xb), [t] "=&r"(t), [u] "=&r"(u)                                               \
    : [s] "r"(s)                                                                               \
    : "cc", "memory"

#if defined(__OPTIMIZE_SIZE__)
/* -Os: rows w and w + n (r = 2) or w alone (r = 1, in both) -> *r0, *r1 = sum_i w[k n + i] x[i] over
 * the inputs up to the last multiple of 4 (the layer loop adds the rest); x int8 or (x16) int16. */
static inline __attribute__((always_inline)) void policy_dot2(const policy_fc_q_params_t *p, int32_t o,
                                                              const void *x, int32_t x16, int32_t *r0, int32_t *r1)
{
    const int32_t n = p->n_in;
    int32_t a0 = 0, a1 = 0, xa, xb, t, u;
    const char *xp = (const char *)x;
    const int8_t *w0 = p->w + o * n;
    const int32_t s = p->n_out - o > 1 ? n : 0;
    int32_t q = n >> 2;
    if (q > 0) {
        if (x16) {
            __asm__("1:\n\t" POLICY_S16_QUAD_DSP "subs %[q], %[q], #1\n\t"
                    "bne 1b" POLICY_S16_DSP_OPERANDS);
        } else {
            __asm__("1:\n\t" POLICY_S8_QUAD_DSP "subs %[q], %[q], #1\n\t"
                    "bne 1b" POLICY_S8_DSP_OPERANDS);
        }
    }
    /* the inputs past the last multiple of 4 (n read again: fewer values live across the loop, a
     * smaller frame), one loop for both types */
    for (int32_t i = 0; i < (p->n_in & 3); i++) {
        const int32_t xi = x16 ? ((const int16_t *)(const void *)xp)[i] : ((const int8_t *)xp)[i];
        a0 += w0[i] * xi;
        a1 += w0[s + i] * xi;
    }
    *r0 = a0;
    *r1 = a1;
}
#else
/* -O2: rows w, w + n, w + 2n, w + 3n (r = 1..4; with fewer the loop repeats rows instead of reading
 * past the weights) -> acc[0..3] = sum_i w[k n + i] x[i], x int8 or (x16) int16. Rows 1 and 3 at rows 0
 * and 2 + s; 13 registers; 23 (int8) or 24 (int16) instructions per 16 multiply-accumulates, plus 2
 * per iteration for the loop: int8 8 inputs per iteration, int16 4. */
#define POLICY_ROW_DSP(a, w, off, pinc)            \
    "ldr %[u], [%[" w "]" off "]" pinc "\n\t"      \
    "sxtb16 %[t], %[u]\n\t"                        \
    "smlad %[" a "], %[t], %[xa], %[" a "]\n\t"    \
    "sxtb16 %[u], %[u], ror #8\n\t"                \
    "smlad %[" a "], %[u], %[xb], %[" a "]\n\t"
#define POLICY_ROWS4_DSP                                                                     \
    POLICY_ROW_DSP("a1", "w0", ", %[s]", "") POLICY_ROW_DSP("a0", "w0", "", ", #4")          \
    POLICY_ROW_DSP("a3", "w2", ", %[s]", "") POLICY_ROW_DSP("a2", "w2", "", ", #4")
/* the next 4 inputs: int16 (x0, x1), (x2, x3) -> xa = (x0, x2), xb = (x1, x3); int8 bytes 0, 2 -> xa,
 * bytes 1, 3 -> xb */
#define POLICY_X16_DSP                         \
    "ldr %[xa], [%[xp]], #4\n\t"              \
    "ldr %[t], [%[xp]], #4\n\t"               \
    "pkhtb %[xb], %[t], %[xa], asr #16\n\t"   \
    "pkhbt %[xa], %[xa], %[t], lsl #16\n\t"
#define POLICY_X8_DSP                          \
    "ldr %[xb], [%[xp]], #4\n\t"              \
    "sxtb16 %[xa], %[xb]\n\t"                 \
    "sxtb16 %[xb], %[xb], ror #8\n\t"
#define POLICY_LOOP_END "subs %[q], %[q], #1\n\tbne 1b"
#define POLICY_DOT4_OPERANDS                                                                         \
    : [a0] "+r"(a0), [a1] "+r"(a1), [a2] "+r"(a2), [a3] "+r"(a3), [xp] "+r"(xp), [w0] "+r"(w0),    \
      [w2] "+r"(w2), [q] "+r"(q), [xa] "=&r"(xa), [xb] "=&r"(xb), [t] "=&r"(t), [u] "=&r"(u)         \
    : [s] "r"(s)                                                                                     \
    : "cc", "memory"
/* The int8 loop is entered Duff-style: with q = n >> 2 quads, (q + 1) >> 1 iterations of 2 quads,
 * the first one entered at its second quad when q is odd (one copy of the body for every n; 4 quads
 * per iteration would save 2 instructions per 4 quads, about 580 per decision of the shipped shape,
 * for 184 B more code). The int16 loop (the first layer only) runs one quad per iteration. */
#define POLICY_DUFF_ENTRY_DSP                 \
    "ands %[t], %[q], #1\n\t"                  \
    "add %[q], %[q], #1\n\t"                   \
    "lsr %[q], %[q], #1\n\t"                   \
    "bne 11f\n\t"
static inline __attribute__((always_inline)) void policy_dot4(const int8_t *w, const void *x, int32_t x16, int32_t n,
                                                              int32_t r, int32_t acc[4])
{
    int32_t a0 = 0, a1 = 0, a2 = 0, a3 = 0, xa, xb, t, u;
    const char *xp = (const char *)x;
    const int8_t *w0 = w, *w2 = w + (r == 4 ? 2 * n : r == 3 ? n : 0);
    const int32_t s = r > 1 ? n : 0;
    int32_t q = n >> 2; /* quads */
    if (q > 0) {
        if (x16) {
            __asm__("1:\n\t" POLICY_X16_DSP POLICY_ROWS4_DSP POLICY_LOOP_END POLICY_DOT4_OPERANDS);
        } else {
            __asm__(POLICY_DUFF_ENTRY_DSP "1:\n\t" POLICY_X8_DSP POLICY_ROWS4_DSP "11:\n\t" POLICY_X8_DSP POLICY_ROWS4_DSP
                        POLICY_LOOP_END POLICY_DOT4_OPERANDS);
        }
    }
    for (int32_t i = 0; i < (n & 3); i++) { /* the inputs past the last multiple of 4 */
        const int32_t xi = x16 ? ((const int16_t *)(const void *)xp)[i] : ((const int8_t *)xp)[i];
        a0 += w0[i] * xi;
        a1 += w0[s + i] * xi;
        a2 += w2[i] * xi;
        a3 += w2[s + i] * xi;
    }
    acc[0] = a0;
    acc[1] = a1;
    acc[2] = r == 3 ? a3 : a2;
    acc[3] = a3;
}
#endif
#elif POLICY_FC_T1
/* One input for rows w0 and w1 at the negative index i (the ADDS sets Z when i reaches 0). */
#define POLICY_S8_COL_T1                  \
    "ldrsb %[xi], [%[xe], %[i]]\n\t"      \
    "ldrsb %[t], [%[w0], %[i]]\n\t"       \
    "muls %[t], %[xi], %[t]\n\t"          \
    "add %[a0], %[t]\n\t"                 \
    "ldrsb %[t], [%[w1], %[i]]\n\t"       \
    "muls %[t], %[xi], %[t]\n\t"          \
    "add %[a1], %[t]\n\t"                 \
    "adds %[i], #1\n\t"
/* gcc passes Thumb-1 inline assembly in divided syntax: switch to unified and back. */
#define POLICY_S8_T1_LOOP(body)                                                                       \
    __asm__(".syntax unified\n"                                                                       \
            "1:\n\t" body "bne 1b\n\t"                                                                \
            ".syntax divided"                                                                         \
            : [a0] "+r"(a0), [a1] "+r"(a1), [i] "+l"(i), [xi] "=&l"(xi), [t] "=&l"(t)                 \
            : [xe] "l"(x + n), [w0] "l"(w + n), [w1] "l"(w1 + n)                                      \
            : "cc", "memory")

/* Rows w and w + n (r = 2) or w alone (r = 1, in both) -> *r0, *r1 = sum_i w[k n + i] x[i]. */
static inline void policy_dot2_s8(const int8_t *w, const int8_t *x, int32_t n, int32_t r, int32_t *r0,
                                  int32_t *r1)
{
    int32_t a0 = 0, a1 = 0, xi, t;
    int32_t i = -n; /* the ends: x[c] = (x + n)[c - n] */
    const int8_t *w1 = r > 1 ? w + n : w;
#if !defined(__OPTIMIZE_SIZE__)
    if (n & 1) { /* one input first, then pairs */
        a0 = w[0] * x[0];
        a1 = w1[0] * x[0];
        i++;
    }
    if (i != 0) {
        POLICY_S8_T1_LOOP(POLICY_S8_COL_T1 POLICY_S8_COL_T1);
    }
#else
    if (i != 0) {
        POLICY_S8_T1_LOOP(POLICY_S8_COL_T1);
    }
#endif
    *r0 = a0;
    *r1 = a1;
}

/* gcc passes Thumb-1 inline assembly in divided syntax: switch to unified and back. */
static inline void policy_dot2_s16(const int8_t *w, const int16_t *x, int32_t n, int32_t r, int32_t *r0,
                                   int32_t *r1)
{
    int32_t a0 = 0, a1 = 0, xi, t;
    int32_t i = -n;
    const char *xb = (const char *)x + n; /* x[c] at xb + c (after c steps) + i */
    const int8_t *w1 = r > 1 ? w + n : w;
    if (i != 0) {
        __asm__(".syntax unified\n"
                "1:\n\t"
                "ldrsh %[xi], [%[xb], %[i]]\n\t"
                "ldrsb %[t], [%[w0], %[i]]\n\t"
                "muls %[t], %[xi], %[t]\n\t"
                "add %[a0], %[t]\n\t"
                "ldrsb %[t], [%[w1], %[i]]\n\t"
                "muls %[t], %[xi], %[t]\n\t"
                "add %[a1], %[t]\n\t"
                "adds %[xb], #1\n\t"
                "adds %[i], #1\n\t"
                "bne 1b\n\t"
                ".syntax divided"
                : [a0] "+r"(a0), [a1] "+r"(a1), [i] "+l"(i), [xb] "+l"(xb), [xi] "=&l"(xi), [t] "=&l"(t)
                : [w0] "l"(w + n), [w1] "l"(w1 + n)
                : "cc", "memory");
    }
    *r0 = a0;
    *r1 = a1;
}
#elif defined(POLICY_FAST_DOT)
/* Host builds only (make policy_bench: build/bench/policy_bench_<dtype>_fast): plain reductions
 * with restrict, which gcc/clang turn into a widening multiply-add (pmaddwd) at -O3. */
static int32_t policy_dot_s8(const int8_t *restrict w, const int8_t *restrict x, int32_t n, int32_t acc)
{
    int32_t s = 0;
    for (int32_t i = 0; i < n; i++) {
        s += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc + s;
}

static int32_t policy_dot_s16(const int8_t *restrict w, const int16_t *restrict x, int32_t n, int32_t acc)
{
    int32_t s = 0;
    for (int32_t i = 0; i < n; i++) {
        s += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc + s;
}
#else
/* The portable path: one row, unrolled by 4. */
static int32_t policy_dot_s8(const int8_t *w, const int8_t *x, int32_t n, int32_t acc)
{
    int32_t i = 0;
    for (; i + 4 <= n; i += 4) {
        acc += (int32_t)w[i] * (int32_t)x[i] + (int32_t)w[i + 1] * (int32_t)x[i + 1] +
               (int32_t)w[i + 2] * (int32_t)x[i + 2] + (int32_t)w[i + 3] * (int32_t)x[i + 3];
    }
    for (; i < n; i++) {
        acc += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc;
}

static int32_t policy_dot_s16(const int8_t *w, const int16_t *x, int32_t n, int32_t acc)
{
    int32_t i = 0;
    for (; i + 4 <= n; i += 4) {
        acc += (int32_t)w[i] * (int32_t)x[i] + (int32_t)w[i + 1] * (int32_t)x[i + 1] +
               (int32_t)w[i + 2] * (int32_t)x[i + 2] + (int32_t)w[i + 3] * (int32_t)x[i + 3];
    }
    for (; i < n; i++) {
        acc += (int32_t)w[i] * (int32_t)x[i];
    }
    return acc;
}
#endif

#if POLICY_FC_DSP && !defined(__OPTIMIZE_SIZE__)
#define POLICY_FC_ROWS 4
/* gcc's induction-variable rewriting gives every row-derived address of the layer loop its own
 * register, which the 13 of the dot products leave only on the stack: kept out, the frame is
 * 16 B smaller (firmware_c/target/README.md: the stack bound). */
#if defined(__GNUC__) && !defined(__clang__)
#define POLICY_FC_LOOP_ATTR __attribute__((optimize("no-ivopts")))
#endif
#elif POLICY_FC_DSP || POLICY_FC_T1
#define POLICY_FC_ROWS 2
#else
#define POLICY_FC_ROWS 1
#endif
#ifndef POLICY_FC_LOOP_ATTR
#define POLICY_FC_LOOP_ATTR
#endif

/* v (requantized, the zero point added) clamped to int8 / int16 into out[o]. */
static inline __attribute__((always_inline)) void policy_fc_store(void *out, int32_t kind, int32_t o, int32_t v)
{
#if defined(__ARM_FEATURE_SAT) && __ARM_FEATURE_SAT /* Cortex-M3 and up: the clamp is one SSAT */
    if (kind == POLICY_FC_OUT_S8) {
        ((int8_t *)out)[o] = (int8_t)__builtin_arm_ssat(v, 8);
    } else {
        ((int16_t *)out)[o] = (int16_t)__builtin_arm_ssat(v, 16);
    }
#else
    if (kind == POLICY_FC_OUT_S8) {
        ((int8_t *)out)[o] = (int8_t)policy_clamp_i32(v, -128, 127);
    } else {
        ((int16_t *)out)[o] = (int16_t)policy_clamp_i32(v, -32768, 32767);
    }
#endif
}

#if POLICY_FC_ROWS == 4
/* Row k of a block: a (bias included) requantized with the row's multiplier of a's sign, z added,
 * clamped into y[k] (y, mpos, ... at the block's first row). */
static inline __attribute__((always_inline)) void policy_fc_put2(int32_t kind, void *y, int32_t k, int32_t a,
                                                                 const int16_t *mpos, const int8_t *epos,
                                                                 const policy_fc_q_params_t *p, int32_t o, int32_t z)
{
    const int neg = a < 0;
    policy_fc_store(y, kind, k,
                    z + policy_mbqm16(a, neg ? p->m_neg[o + k] : mpos[k], neg ? p->e_neg[o + k] : epos[k]));
}
#endif

/* Row o: its accumulator a (bias included) into out: int32 (POLICY_FC_OUT_ACC), or requantized (the
 * fused activation picks the multiplier by the sign) and clamped to int8 / int16. */
static inline __attribute__((always_inline)) void policy_fc_put(const policy_fc_q_params_t *p, void *out,
                                                                int32_t kind, int32_t o, int32_t a)
{
    if (kind == POLICY_FC_OUT_ACC) {
        ((int32_t *)out)[o] = a;
        return;
    }
    const int neg = a < 0;
    policy_fc_store(out, kind, o,
                    p->z_out + policy_mbqm16(a, neg ? p->m_neg[o] : p->m_pos[o], neg ? p->e_neg[o] : p->e_pos[o]));
}

/* The layer loop: mode = POLICY_FC_OUT_* | POLICY_FC_IN_S16 (int16 inputs). Inlined with a constant
 * mode where the build specializes (Cortex-M4 at -O2), else one copy for every kernel. */
/* int16 builds: every layer has int16 inputs, so the layer loop is built for int16 inputs only (no
 * int8-input code in their images); their int8-input entries policy_fc_s8 / policy_fc_acc_s8, which
 * such a build does not call, take the plain loop policy_fc_rows_x8 below. */
#if defined(POLICY_DTYPE_INT16) && POLICY_DTYPE_INT16
#define POLICY_FC_X8_IN 0
#else
#define POLICY_FC_X8_IN 1
#endif

static inline __attribute__((always_inline)) void policy_fc_rows(const policy_fc_q_params_t *p, const void *x,
                                                                 void *out, int32_t mode)
{
    const int32_t x16 = POLICY_FC_X8_IN ? mode & POLICY_FC_IN_S16 : POLICY_FC_IN_S16, kind = mode & 3;
    for (int32_t o = 0; o < p->n_out; o += POLICY_FC_ROWS) {
#if !(POLICY_FC_ROWS == 2 && POLICY_FC_DSP) /* (the 2-row DSP loop reads them itself) */
        const int32_t n = p->n_in;
        const int8_t *w = p->w + o * n;
#endif
#if POLICY_FC_ROWS == 4
        const int32_t r = p->n_out - o < 4 ? p->n_out - o : 4; /* rows in this block */
        int32_t acc[4];
        policy_dot4(w, x, x16, n, r, acc);
        int32_t a0 = acc[0], a1 = acc[1];
        const int32_t *bias = p->bias + o;
        const int16_t *mpos = p->m_pos + o;
        const int8_t *epos = p->e_pos + o;
        const int32_t z = p->z_out;
        void *const y = kind == POLICY_FC_OUT_S8 ? (void *)((int8_t *)out + o) : (void *)((int16_t *)out + o);
        if (kind == POLICY_FC_OUT_S16) { /* the int16 build (no instruction target): one copy, a loop */
            int32_t b0 = acc[0], b1 = acc[1], b2 = acc[2], b3 = acc[3];
            for (int32_t k = 0; k < r; k++) {
                policy_fc_put2(kind, y, k, b0 + bias[k], mpos, epos, p, o, z);
                b0 = b1;
                b1 = b2;
                b2 = b3;
                __asm__("" : "+r"(k)); /* opaque: the loop stays a loop */
            }
            continue;
        }
#pragma GCC unroll 1
        for (int32_t k = 0; k < r; k += 2) { /* int8 outputs: rows k, k + 1 (gcc makes four copies) */
            policy_fc_put2(kind, y, k, a0 + bias[k], mpos, epos, p, o, z);
            if (k + 1 < r) {
                policy_fc_put2(kind, y, k + 1, a1 + bias[k + 1], mpos, epos, p, o, z);
            }
            a0 = acc[2];
            a1 = acc[3];
        }
#elif POLICY_FC_ROWS == 2
        int32_t a0, a1;
#if POLICY_FC_DSP
        policy_dot2(p, o, x, x16, &a0, &a1);
        const int32_t r = p->n_out - o < 2 ? 1 : 2; /* rows in this block */
#else
        const int32_t r = p->n_out - o < 2 ? 1 : 2; /* rows in this block */
        if (x16) {
            policy_dot2_s16(w, (const int16_t *)x, n, r, &a0, &a1);
        } else {
            policy_dot2_s8(w, (const int8_t *)x, n, r, &a0, &a1);
        }
#endif
        for (int32_t k = 0; k < r; k++) { /* one copy of the requantization */
            policy_fc_put(p, out, kind, o + k, a0 + p->bias[o + k]);
            a0 = a1;
        }
#else
        const int32_t a = x16 ? policy_dot_s16(w, (const int16_t *)x, n, p->bias[o])
                              : policy_dot_s8(w, (const int8_t *)x, n, p->bias[o]);
        policy_fc_put(p, out, kind, o, a);
#endif
    }
}

#if POLICY_FC_ROWS == 4
/* Cortex-M4 -O2: one copy per output kind (a build links the ones its layers use: int8 or int16
 * outputs, and the accumulators of the last layer), no kind test per row. The last layer is small:
 * its accumulators take the portable one-row loop. */
POLICY_FC_LOOP_ATTR void policy_fc_q_rows_s8(const policy_fc_q_params_t *p, const void *x, void *out, int32_t x16)
{
    policy_fc_rows(p, x, out, x16 ? POLICY_FC_IN_S16 | POLICY_FC_OUT_S8 : POLICY_FC_OUT_S8);
}

POLICY_FC_LOOP_ATTR void policy_fc_q_rows_s16(const policy_fc_q_params_t *p, const int16_t *x, int16_t *out)
{
    policy_fc_rows(p, x, out, POLICY_FC_IN_S16 | POLICY_FC_OUT_S16);
}

/* The accumulators of the last layer (small): the portable one-row loop. */
static inline __attribute__((always_inline)) void policy_fc_acc_rows(const policy_fc_q_params_t *p, const void *x,
                                                                     int32_t *out, int32_t x16)
{
    const int32_t n = p->n_in;
    const int8_t *w = p->w;
    for (int32_t o = 0; o < p->n_out; o++, w += n) {
        int32_t a = p->bias[o];
        for (int32_t i = 0; i < n; i++) {
            a += w[i] * (x16 ? ((const int16_t *)x)[i] : ((const int8_t *)x)[i]);
        }
        out[o] = a;
    }
}

void policy_fc_q_rows_acc(const policy_fc_q_params_t *p, const void *x, void *out, int32_t x16)
{
    policy_fc_acc_rows(p, x, (int32_t *)out, POLICY_FC_X8_IN ? x16 : 1); /* (policy_fc_acc_s8: its own copy) */
}
#else
/* One copy of the loop for every kernel (flash): the output kind is tested per row. */
/* flatten: the requantization inline here even where the int8-input fallback of an int16 build is a
 * second caller (gcc would call it out of line from both; the fallback is linked only if used) */
POLICY_FC_LOOP_ATTR __attribute__((flatten)) static void policy_fc_rows_any(const policy_fc_q_params_t *p,
                                                                            const void *x, void *out, int32_t mode)
{
    policy_fc_rows(p, x, out, mode);
}

void policy_fc_q_rows_s8(const policy_fc_q_params_t *p, const void *x, void *out, int32_t x16)
{
    policy_fc_rows_any(p, x, out, x16 ? POLICY_FC_IN_S16 : POLICY_FC_OUT_S8); /* int8 out: POLICY_FC_OUT_S8 = 0 */
}

void policy_fc_q_rows_s16(const policy_fc_q_params_t *p, const int16_t *x, int16_t *out)
{
    policy_fc_rows_any(p, x, out, POLICY_FC_IN_S16 | POLICY_FC_OUT_S16);
}

void policy_fc_q_rows_acc(const policy_fc_q_params_t *p, const void *x, void *out, int32_t x16)
{
    policy_fc_rows_any(p, x, out, x16 ? POLICY_FC_IN_S16 | POLICY_FC_OUT_ACC : POLICY_FC_OUT_ACC);
}
#endif

#if !POLICY_FC_X8_IN
/* int16 builds: int8 inputs, one row at a time (linked only if policy_fc_s8 / policy_fc_acc_s8 are). */
static void policy_fc_rows_x8(const policy_fc_q_params_t *p, const int8_t *x, void *out, int32_t kind)
{
    const int32_t n = p->n_in;
    for (int32_t o = 0; o < p->n_out; o++) {
        int32_t a = p->bias[o];
        for (int32_t i = 0; i < n; i++) {
            a += p->w[o * n + i] * x[i];
        }
        policy_fc_put(p, out, kind, o, a);
    }
}
#endif

void policy_fc_s8(const policy_fc_q_params_t *p, const int8_t *x, int8_t *y)
{
#if POLICY_FC_X8_IN
    policy_fc_q_rows_s8(p, x, y, 0);
#else
    policy_fc_rows_x8(p, x, y, POLICY_FC_OUT_S8);
#endif
}

void policy_fc_acc_s8(const policy_fc_q_params_t *p, const int8_t *x, int32_t *acc)
{
#if !POLICY_FC_X8_IN
    policy_fc_rows_x8(p, x, acc, POLICY_FC_OUT_ACC);
#elif POLICY_FC_ROWS == 4
    policy_fc_acc_rows(p, x, acc, 0);
#else
    policy_fc_q_rows_acc(p, x, acc, 0);
#endif
}
