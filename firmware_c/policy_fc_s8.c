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
 *     of quads, int16 inputs (a first layer) 4; one copy of the loop per output type: for int8
 *     outputs with double rounding the whole layer loop in assembly with one requantization for
 *     every row (policy_fc_q_rows_s8 below), else the block's requantizations in C, inline for
 *     int8 outputs, in a loop for int16 outputs), 2 at -Os (10 registers, a smaller frame and less
 *     code; one copy for every kernel). int16 builds build the loop for int16 inputs only.
 *   Cortex-M0/M0+/M23 (Thumb-1): 2 rows per block. LDRSB / LDRSH take only a register offset, so one
 *     negative index, counted up to zero by the ADDS that ends the iteration, addresses the input
 *     and both rows from their end pointers: 9 instructions per 2 multiply-accumulates (int8; at -O2
 *     two inputs per iteration, 17 per 4), 10 for int16 inputs (their base steps by one as well).
 *   elsewhere (hosts with -DPOLICY_TILE_ROWS=1, Cortex-M3): portable C, one row unrolled by 4, the
 *     products added one at a time.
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
/* The portable path: one row, unrolled by 4, each product added to acc in turn (two temporaries: no
 * spill in the Cortex-M3's layer loop). */
static int32_t policy_dot_s8(const int8_t *w, const int8_t *x, int32_t n, int32_t acc)
{
    int32_t i = 0;
    for (; i + 4 <= n; i += 4) {
        acc += (int32_t)w[i] * (int32_t)x[i];
        acc += (int32_t)w[i + 1] * (int32_t)x[i + 1];
        acc += (int32_t)w[i + 2] * (int32_t)x[i + 2];
        acc += (int32_t)w[i + 3] * (int32_t)x[i + 3];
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
        acc += (int32_t)w[i] * (int32_t)x[i];
        acc += (int32_t)w[i + 1] * (int32_t)x[i + 1];
        acc += (int32_t)w[i + 2] * (int32_t)x[i + 2];
        acc += (int32_t)w[i + 3] * (int32_t)x[i + 3];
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
#if POLICY_FC_DSP && defined(POLICY_DTYPE_INT16) && POLICY_DTYPE_INT16 && defined(__GNUC__) && !defined(__clang__)
/* Cortex-M4 -Os, int16 builds: the requantization's constants kept in the row loop (below), 12 B less
 * code (int8 builds: 6 B more, not taken) */
#define POLICY_FC_LOOP_ATTR __attribute__((optimize("no-move-loop-invariants")))
#endif
#else
#define POLICY_FC_ROWS 1
#if defined(__OPTIMIZE_SIZE__) && defined(__GNUC__) && !defined(__clang__)
/* -Os: gcc hoists the requantization's constants 0 and 1 out of the row loop into two registers, which
 * the dot product then lacks: kept in the loop, the Cortex-M3's frame is 16 B smaller (int8) and the
 * code 8 B. */
#define POLICY_FC_LOOP_ATTR __attribute__((optimize("no-move-loop-invariants")))
#endif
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
#if POLICY_FC_ROWS == 4 && !POLICY_ROUNDING_SINGLE && defined(__GNUC__)
/* Cortex-M4 -O2, int8 outputs, double rounding: the whole layer loop in assembly, so that one copy of
 * the requantization serves every row (a C loop around the 13-register dot product spills, and
 * unrolled its four copies cost 180 B more). Registers, per block of up to 4 rows:
 *   dot products  r0-r3 a0-a3, r4 xp, r5 w0, r6 w2, r7 quads, r8/r9 inputs, r10/r11 temps, r12 s,
 *                 lr p (POLICY_S8_ROWS4_ASM: rows w0 + s, w0, w2 + s, w2 into a1, a0, a3, a2);
 *   requantization  r0 the row's accumulator (then a1..a3 move down one), r4 bias, r5 m_pos, r6 e_pos
 *                 (post-incremented), r7 / r8 the m_neg / e_neg offsets from them, r9 y, r10 the rows
 *                 left - 1 (bits 8 and up) and z (bits 0-7: SXTAB adds it), r11 / r12 / lr temps.
 * Frame: the 9 saved registers and 5 words (p, x, out, x16, o): 56 B, the static bound's figure (no .su:
 * host_sim/footprint.py reads it from the image). Per row (27 instructions + 3 moves): with left =
 * max(e, 0), right = left - e (policy_mbqm16_wide),
 *   v = ((acc << left) * m + 2^14) >> 15                     SMULL, ADDS / ADC, two shifts
 *   rdbpot(v, right) = (v >> right) + inc, inc the carry of (v << (32 - right)) + 2^31 + (v >> 31):
 *     the remainder's bits at the top (0 for right = 0: LSL by 32), so the carry is set iff
 *     rem >= 2^(right-1) (v >= 0) or rem > 2^(right-1) (v < 0), policy_rdbpot's rem > thr;
 *   then z (SXTAB), the clamp (SSAT) and the store. */
#define POLICY_FC_S8_ASM 1
#define POLICY_S8_ROW_ASM(a, w, ld)       \
    "ldr r11, [" w ld "\n\t"              \
    "sxtb16 r10, r11\n\t"                 \
    "smlad " a ", r10, r8, " a "\n\t"     \
    "sxtb16 r11, r11, ror #8\n\t"         \
    "smlad " a ", r11, r9, " a "\n\t"
#define POLICY_S8_ROWS4_ASM                                                                    \
    POLICY_S8_ROW_ASM("r1", "r5", ", r12]") POLICY_S8_ROW_ASM("r0", "r5", "], #4")             \
    POLICY_S8_ROW_ASM("r3", "r6", ", r12]") POLICY_S8_ROW_ASM("r2", "r6", "], #4")
#define POLICY_S8_X8_ASM       \
    "ldr r9, [r4], #4\n\t"     \
    "sxtb16 r8, r9\n\t"        \
    "sxtb16 r9, r9, ror #8\n\t"
__asm__(".pushsection .text.policy_fc_q_rows_s8,\"ax\",%progbits\n\t"
        ".syntax unified\n\t"
        ".thumb\n\t"
        ".p2align 2\n\t"
        ".global policy_fc_q_rows_s8\n\t"
        ".type policy_fc_q_rows_s8, %function\n\t"
        ".thumb_func\n"
        "policy_fc_q_rows_s8:\n\t"
        "push {r4-r11, lr}\n\t"
        "sub sp, #20\n\t"
        "ldr r4, [r0, #4]\n\t" /* n_out */
        "cmp r4, #0\n\t"
        "ble 9f\n\t"
        "stm sp, {r0-r3}\n\t" /* [sp] p, +4 x, +8 out, +12 x16, +16 o */
        "movs r7, #0\n\t"
        "str r7, [sp, #16]\n\t"
        "mov lr, r0\n"
        /* a block: lr = p, r7 = o */
        "1:\n\t"
        "ldm lr, {r8, r10, r11}\n\t" /* n, n_out, w */
        "sub r10, r10, r7\n\t"     /* rows left */
        "mla r5, r7, r8, r11\n\t"  /* w0 = w + o n */
        "mov r6, r5\n\t"
        "cmp r10, #1\n\t"
        "ite gt\n\t"
        "movgt r12, r8\n\t"        /* s = n: rows 0, 1 */
        "movle r12, #0\n\t"        /* one row: s = 0 */
        "cmp r10, #3\n\t"
        "it ge\n\t"
        "addge r6, r5, r8\n\t"     /* 3 rows: w2 = row 1 (rows 0, 1, 1, 2) */
        "it gt\n\t"
        "addgt r6, r6, r8\n\t"     /* 4: w2 = row 2 */
        "movs r0, #0\n\t"
        "movs r1, #0\n\t"
        "movs r2, #0\n\t"
        "movs r3, #0\n\t"
        "ldr r4, [sp, #4]\n\t"     /* xp = x */
        "asrs r7, r8, #2\n\t"      /* quads */
        "beq 5f\n\t"
        "ldr r10, [sp, #12]\n\t"
        "cmp r10, #0\n\t"
        "beq 3f\n"
        /* int16 inputs: one quad per iteration; (x0, x1), (x2, x3) -> r8 = (x0, x2), r9 = (x1, x3) */
        "2:\n\t"
        "ldr r8, [r4], #4\n\t"
        "ldr r10, [r4], #4\n\t"
        "pkhtb r9, r10, r8, asr #16\n\t"
        "pkhbt r8, r8, r10, lsl #16\n\t" POLICY_S8_ROWS4_ASM
        "subs r7, #1\n\t"
        "bne 2b\n\t"
        "b 5f\n"
        /* int8 inputs: two quads per iteration, entered at the second for an odd count */
        "3:\n\t"
        "ands r10, r7, #1\n\t"
        "add r7, r7, #1\n\t"
        "lsr r7, r7, #1\n\t"
        "bne 4f\n"
        "33:\n\t" POLICY_S8_X8_ASM POLICY_S8_ROWS4_ASM "4:\n\t" POLICY_S8_X8_ASM POLICY_S8_ROWS4_ASM
        "subs r7, #1\n\t"
        "bne 33b\n"
        /* the inputs past the last multiple of 4 */
        "5:\n\t"
        "ldr r11, [lr, #0]\n\t"
        "ands r11, r11, #3\n\t"
        "beq 7f\n\t"
        "ldr r10, [sp, #12]\n"
        "6:\n\t"
        "cmp r10, #0\n\t"
        "ite ne\n\t"
        "ldrshne r8, [r4], #2\n\t"
        "ldrsbeq r8, [r4], #1\n\t"
        "ldrsb r9, [r5, r12]\n\t"
        "mla r1, r9, r8, r1\n\t"
        "ldrsb r9, [r5], #1\n\t"
        "mla r0, r9, r8, r0\n\t"
        "ldrsb r9, [r6, r12]\n\t"
        "mla r3, r9, r8, r3\n\t"
        "ldrsb r9, [r6], #1\n\t"
        "mla r2, r9, r8, r2\n\t"
        "subs r11, #1\n\t"
        "bne 6b\n"
        /* the requantization: r0 = row o's accumulator, a1..a3 the next rows' */
        "7:\n\t"
        "ldr r7, [sp, #16]\n\t"    /* o */
        "ldr r10, [lr, #4]\n\t"
        "sub r10, r10, r7\n\t"
        "cmp r10, #3\n\t"
        "it eq\n\t"
        "moveq r2, r3\n\t"         /* 3 rows: a0, a1, a3 */
        "cmp r10, #4\n\t"
        "it gt\n\t"
        "movgt r10, #4\n\t"
        "add r9, lr, #16\n\t"
        "ldm r9, {r4, r5, r6, r8, r11, r12}\n\t" /* bias, m_pos, e_pos, m_neg, e_neg, z_out */
        "sub r10, r10, #1\n\t"
        "lsl r10, r10, #8\n\t"
        "bfi r10, r12, #0, #8\n\t"
        "sub r8, r8, r5\n\t"
        "sub r11, r11, r6\n\t"
        "add r4, r4, r7, lsl #2\n\t"
        "add r5, r5, r7, lsl #1\n\t"
        "add r6, r6, r7\n\t"
        "ldr r9, [sp, #8]\n\t"
        "add r9, r9, r7\n\t"       /* y = out + o */
        "sub r7, r8, #2\n\t"       /* from m_pos + k + 1 to m_neg + k */
        "sub r8, r11, #1\n"        /* from e_pos + k + 1 to e_neg + k */
        "8:\n\t"
        "ldr r11, [r4], #4\n\t"
        "adds r0, r0, r11\n\t"     /* the sign picks the multiplier */
        "ldrsh r12, [r5], #2\n\t"
        "ldrsb lr, [r6], #1\n\t"
        "itt mi\n\t"
        "ldrshmi r12, [r5, r7]\n\t"
        "ldrsbmi lr, [r6, r8]\n\t"
        "bic r11, lr, lr, asr #31\n\t" /* left */
        "sub lr, r11, lr\n\t"          /* right */
        "lsl r0, r0, r11\n\t"
        "smull r11, r12, r0, r12\n\t"
        "adds r11, r11, #16384\n\t"
        "adc r12, r12, #0\n\t"
        "lsr r11, r11, #15\n\t"
        "orr r11, r11, r12, lsl #17\n\t" /* v */
        "rsb r12, lr, #32\n\t"
        "lsl r0, r11, r12\n\t"
        "mov r12, #0x80000000\n\t"
        "add r12, r12, r11, asr #31\n\t"
        "asr r11, r11, lr\n\t"
        "adds r0, r0, r12\n\t"
        "adc r11, r11, #0\n\t"
        "sxtab r11, r11, r10\n\t"
        "ssat r11, #8, r11\n\t"
        "strb r11, [r9], #1\n\t"
        "mov r0, r1\n\t"
        "mov r1, r2\n\t"
        "mov r2, r3\n\t"
        "subs r10, r10, #256\n\t"
        "bpl 8b\n\t"
        /* the next block */
        "ldr lr, [sp, #0]\n\t"
        "ldr r7, [sp, #16]\n\t"
        "ldr r10, [lr, #4]\n\t"
        "adds r7, r7, #4\n\t"
        "str r7, [sp, #16]\n\t"
        "cmp r7, r10\n\t"
        "blt 1b\n"
        "9:\n\t"
        "add sp, #20\n\t"
        "pop {r4-r11, pc}\n\t"
        ".size policy_fc_q_rows_s8, . - policy_fc_q_rows_s8\n\t"
        ".popsection");
#else
#define POLICY_FC_S8_ASM 0
#endif

#if !POLICY_FC_S8_ASM
POLICY_FC_LOOP_ATTR void policy_fc_q_rows_s8(const policy_fc_q_params_t *p, const void *x, void *out, int32_t x16)
{
    policy_fc_rows(p, x, out, x16 ? POLICY_FC_IN_S16 | POLICY_FC_OUT_S8 : POLICY_FC_OUT_S8);
}
#endif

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
