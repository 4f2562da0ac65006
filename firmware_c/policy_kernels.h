/*
 * policy_kernels.h - layer parameter structs and kernel prototypes (internal to the firmware).
 * One kernel per file: policy_fc_s8.c, policy_fc_s16.c, policy_fc_f32.c.
 */
#ifndef POLICY_KERNELS_H
#define POLICY_KERNELS_H

#include <stdint.h>

#include "policy.h"

/* A quantized fully connected layer (integer builds).
 *   w      (n_out, n_in) row-major int8, symmetric, [-127, 127]
 *   w16    the same in int16, [-32767, 32767], for a first layer with int16 weights
 *          (POLICY_FIRST_W16; then w is NULL, else w16 is NULL)
 *   bias   (n_out,) int32, the input zero points folded in: acc = bias + sum_i w[o,i] x[i]
 *   m_pos/e_pos, m_neg/e_neg  (n_out,) requantization multipliers for acc >= 0 / acc < 0, m as
 *          int16 m16 with M = m16 * 2^16 (policy_mult; contract v2: 15 significant bits)
 *          (the fused activation: ReLU m_neg = 0, LeakyReLU m_neg ~ alpha m_pos, linear equal);
 *          NULL for the last layer, whose int32 accumulators are the output.
 *   z_out  output zero point (int8 builds; 0 in int16 builds) */
typedef struct policy_fc_q_params {
    int32_t n_in;
    int32_t n_out;
    const int8_t *w;
    const int16_t *w16;
    const int32_t *bias;
    const int16_t *m_pos;
    const int8_t *e_pos;
    const int16_t *m_neg;
    const int8_t *e_neg;
    int32_t z_out;
} policy_fc_q_params_t;

#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
/* A float fully connected layer: y = b + W x, then y < 0 ? alpha[o] y : y. */
typedef struct policy_fc_f32_params {
    int32_t n_in;
    int32_t n_out;
    const float *w;     /* (n_out, n_in) row-major */
    const float *bias;  /* (n_out,) */
    const float *alpha; /* (n_out,) slope for y < 0 (1 linear, 0 ReLU) */
} policy_fc_f32_params_t;
#endif

/* int8 activations: x (n_in,) in [-128, 127] -> y (n_out,) in [-128, 127]. */
void policy_fc_s8(const policy_fc_q_params_t *p, const int8_t *x, int8_t *y);
/* int8 activations, last layer: x (n_in,) -> acc (n_out,) int32. */
void policy_fc_acc_s8(const policy_fc_q_params_t *p, const int8_t *x, int32_t *acc);
/* int16 activations (z = 0), int8 weights: x (n_in,) -> y (n_out,) in [-32768, 32767]. */
void policy_fc_s16(const policy_fc_q_params_t *p, const int16_t *x, int16_t *y);
void policy_fc_acc_s16(const policy_fc_q_params_t *p, const int16_t *x, int32_t *acc);
/* int16 inputs (the first layer of the int8 build) -> int8 outputs in [-128, 127]. */
void policy_fc_s16_s8(const policy_fc_q_params_t *p, const int16_t *x, int8_t *y);
/* int16 weights and inputs (a first layer with POLICY_FIRST_W16) -> int8 / int16 outputs / int32 acc. */
void policy_fc_w16_s8(const policy_fc_q_params_t *p, const int16_t *x, int8_t *y);
void policy_fc_w16_s16(const policy_fc_q_params_t *p, const int16_t *x, int16_t *y);
void policy_fc_acc_w16(const policy_fc_q_params_t *p, const int16_t *x, int32_t *acc);

/* The layer loop behind the five kernels above with int8 weights (policy_fc_s8.c): x int8 (x16 0)
 * or int16 (x16 1) -> out: the requantized outputs as int8 (_s8), or the int32 accumulators (_acc);
 * _s16: int16 inputs -> int16 outputs (the int16 build's layers). In an int16 build (POLICY_DTYPE_INT16)
 * every layer has int16 inputs and the loop is built for them alone: x16 must be 1 there (the int8-input
 * entries policy_fc_s8 / policy_fc_acc_s8 of such a build take a plain loop of their own). */
enum { POLICY_FC_OUT_S8 = 0, POLICY_FC_OUT_S16 = 1, POLICY_FC_OUT_ACC = 2, POLICY_FC_IN_S16 = 4 };
void policy_fc_q_rows_s8(const policy_fc_q_params_t *p, const void *x, void *out, int32_t x16);
void policy_fc_q_rows_s16(const policy_fc_q_params_t *p, const int16_t *x, int16_t *out);
void policy_fc_q_rows_acc(const policy_fc_q_params_t *p, const void *x, void *out, int32_t x16);

/* Rows per tile of the host batch path (policy_fc_tile.c): 1 on Cortex-M, where every entry runs
 * the one-row kernels above (the reference path; -DPOLICY_TILE_ROWS=1 selects it on a host too). */
#ifndef POLICY_TILE_ROWS
#if defined(__ARM_ARCH_PROFILE) && __ARM_ARCH_PROFILE == 'M'
#define POLICY_TILE_ROWS 1
#else
#define POLICY_TILE_ROWS 8
#endif
#endif
#if POLICY_TILE_ROWS < 1 || POLICY_TILE_ROWS > 64
#error "POLICY_TILE_ROWS must be 1..64"
#endif
#if POLICY_TILE_ROWS > 1
/* Host SIMD paths (policy_fc_tile.c). x86-64 with GCC/clang builds the AVX2 and AVX-512 kernels
 * (-DPOLICY_TILE_SIMD=0: the portable C only; -DPOLICY_TILE_AVX512=0: no AVX-512 kernel;
 * -DPOLICY_TILE_VNNI=0: no AVX512-VNNI kernel) and picks one path per process, at the first call
 * that needs it: the environment variable POLICY_SIMD (scalar | avx2 | avx512bw | avx512vnni |
 * auto; a path the CPU or the build lacks gives the best available below it; unset or another
 * value: auto), else the best the CPU has. policy_simd_select() forces a path later (tests, benches).
 * What each path runs:
 *   scalar      portable C (the tile kernel below; float32: policy_fc_f32 row by row)
 *   avx2        int: batches and single rows on packed weights (policy_fc_packed.h, vpmaddwd 8 outputs
 *               x 2 inputs); float32: batches rows in lanes, 8 per ymm
 *   avx512bw    int: packed, vpmaddwd 16 x 2; float32: 16 rows per zmm
 *   avx512vnni  int: packed, vpdpwssd 16 x 2 (int16 activations), vpdpbusd 16 x 4 (int8); not in
 *               the float32 build (its top path is avx512bw)
 *   (packed kernels off, policy_packed_select(0): batches policy_net_avx2 / _avx512bw / _avx512vnni,
 *   rows in lanes; single rows a tile of one row)
 * Every path gives the same integers (int builds) / the same floats (float32: the reference's
 * summation order in every lane). */
#define POLICY_SIMD_AUTO (-1)
#define POLICY_SIMD_SCALAR 0
#define POLICY_SIMD_AVX2 1
#define POLICY_SIMD_AVX512BW 2
#define POLICY_SIMD_AVX512VNNI 3
#define POLICY_SIMD_COUNT 4
#if !defined(POLICY_TILE_SIMD)
#if defined(__GNUC__) && defined(__x86_64__)
#define POLICY_TILE_SIMD 1
#else
#define POLICY_TILE_SIMD 0
#endif
#endif
#ifndef POLICY_TILE_AVX512
#define POLICY_TILE_AVX512 1
#endif
#ifndef POLICY_TILE_VNNI
#define POLICY_TILE_VNNI 1
#endif
/* The path in effect (resolved once, on the first call). */
int policy_simd_path(void);
/* Force a path (POLICY_SIMD_AUTO: the best available) for every later call of the process; returns
 * the path now in effect, or -1 (nothing changed) if the CPU or the build lacks it. Not meant to
 * race with calls on other threads (each call reads the path once; a switch mid-batch is harmless:
 * every path gives the same results). */
int policy_simd_select(int path);
/* 1 if this build and this CPU can run the path. */
int policy_simd_available(int path);
/* "scalar", "avx2", "avx512bw", "avx512vnni"; "unknown" for another value. */
const char *policy_simd_name(int path);
#endif

#if POLICY_TILE_ROWS > 1 && !(defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32)
/* Row stride of the tile buffers: POLICY_MAX_WIDTH rounded up to 16; entries past a row's width
 * are zero (the AVX2 kernel reads inputs in chunks of 16). */
#define POLICY_TILE_LD (((POLICY_MAX_WIDTH) + 15) / 16 * 16)
/* nr (1..POLICY_TILE_ROWS) rows at once, activations int16 (int8 values in the int8 build):
 * x (nr, ldx) -> y (nr, ldy) clamped to [POLICY_QMIN, POLICY_QMAX], y[r][n_out..ldy rounded to 16)
 * zeroed; _acc: -> acc (nr, lda) int32. x rows must be zero from n_in up to the next multiple of 16.
 * Bit-identical to the one-row kernels (same integer sums, same rescale). */
void policy_fc_tile(const policy_fc_q_params_t *p, const int16_t *x, int32_t ldx, int32_t nr, int16_t *y,
                    int32_t ldy);
void policy_fc_tile_acc(const policy_fc_q_params_t *p, const int16_t *x, int32_t ldx, int32_t nr, int32_t *acc,
                        int32_t lda);
/* The wide host path: the whole network on nr (1..POLICY_WIDE_ROWS) rows at once, rows in lanes
 * (avx2: policy_fc_tile_avx2.h policy_net_avx2; avx512bw / avx512vnni: policy_fc_tile_avx512.h):
 * q (nr, ldq) int16 layer-0 inputs, zero from n_in up to the next even index -> out (nr, ldo) int32
 * last-layer accumulators. Returns 0 (nothing done) on the scalar path: the caller runs
 * policy_fc_tile. out == NULL only asks. Bit-identical to the one-row kernels. */
#define POLICY_WIDE_ROWS 32
int policy_net_wide(const policy_fc_q_params_t *layers, int32_t n_layers, const int16_t *q, int32_t ldq, int32_t nr,
                    int32_t *out, int32_t ldo);
/* The one-row host path: the whole network on one row on the path's packed weights (policy_fc_packed.h:
 * avx2 8 outputs x 2 inputs per vpmaddwd; avx512bw 16 x 2; avx512vnni vpdpwssd on int16 activations,
 * vpdpbusd 16 x 4 on the int8 build's int8 ones): q (n_in) int16 layer-0 inputs (no padding) -> out
 * (n_out of the last layer) int32 accumulators. Returns 0 (nothing done) on the scalar path, with the
 * packed kernels off (policy_packed_select) or while another thread packs the weights: the caller
 * runs a tile of one row. out == NULL only asks whether the path is a SIMD one. Bit-identical to the
 * one-row kernels. */
int policy_net_one(const policy_fc_q_params_t *layers, int32_t n_layers, const int16_t *q, int32_t *out);
/* The packed batch path: nr rows q (nr, ldq) int16 layer-0 inputs (no padding) -> out (nr, ldo) int32
 * last-layer accumulators on the packed weights (policy_fc_packed.h): on avx2 / avx512vnni tiles of
 * 8..32 rows in lanes (policy_pk_tile_*), then (and on avx512bw) four rows per pass, a rest of 1..3
 * rows by the one-row kernel. Returns 0 (nothing done) on the scalar path or while the
 * path's weights are being packed by another thread (the caller runs another path); out == NULL
 * only asks (and packs). Bit-identical to the one-row kernels. */
int policy_net_packed_rows(const policy_fc_q_params_t *layers, int32_t n_layers, const int16_t *q, int32_t ldq,
                           int32_t nr, int32_t *out, int32_t ldo);
/* on 0: the one-row and batch entries leave the packed kernels (policy_net_one and
 * policy_net_packed_rows return 0: the batch entries take the wide / tile kernels, single rows a tile
 * of one row) until policy_packed_select(1); returns the previous setting (1 at start; 0 in a build
 * without SIMD). For the tests and benches of those kernels; every setting gives the same results. */
int policy_packed_select(int on);
#endif

#if defined(POLICY_DTYPE_FLOAT32) && POLICY_DTYPE_FLOAT32
/* float32: x (n_in,) -> y (n_out,). */
void policy_fc_f32(const policy_fc_f32_params_t *p, const float *x, float *y);

/* float32 build only: the network on sanitized float inputs (px, degrees) -> logits. */
void policy_net_f32(const float x[POLICY_N_INPUTS], float out[POLICY_N_OUTPUTS]);
/* float32 build only: nr rows x (nr, ldx) of sanitized float inputs through layers -> out (nr, ldo)
 * logits, the same floats as policy_net_f32 row by row on every path (policy_fc_f32.c: rows in lanes
 * on the avx2 / avx512bw paths, in tiles of 32 rows; one row or the scalar path: policy_net_f32). */
#if POLICY_TILE_ROWS > 1
/* policy_net_f32_rows on the build's layers (policy.c): x (nr, POLICY_N_INPUTS) -> out (nr, POLICY_N_OUTPUTS),
 * nr 1..POLICY_F32_CHUNK per call from the batch entries. */
#define POLICY_F32_CHUNK 32
void policy_net_f32_batch(const float *x, int32_t nr, float *out);
void policy_net_f32_rows(const policy_fc_f32_params_t *layers, int32_t n_layers, const float *x, int32_t ldx,
                         int32_t nr, float *out, int32_t ldo);
#endif
#endif

/* Argmax over the outputs, ties -> lowest index. */
uint8_t policy_argmax(const policy_out_t out[POLICY_N_OUTPUTS]);

/* The stochastic head on computed outputs (policy.c): one xorshift32 step of *rng_state (nonzero),
 * then the build's softmax draw (integer Q16 weights, or expf in the float32 build); probs_q16 may
 * be NULL. Shared by policy_sample_* and policy_step_sample_*. */
uint8_t policy_sample_head(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t *rng_state,
                           uint32_t probs_q16[POLICY_N_OUTPUTS]);
/* The same draw without the probabilities (the escape step's): it links no division. */
uint8_t policy_sample_draw(const policy_out_t out[POLICY_N_OUTPUTS], uint32_t *rng_state);
#if !POLICY_KIND_GENERIC
/* The second half of every step entry (policy.c): with a shield (3-output models) the ahead shield
 * on action a given ranges (POLICY_N_BEAMS px values) and the preference out[1] >= out[2], then the memory push;
 * returns the executed action. Separate from the draw, so the argmax entries never reference
 * policy_sample_head and a step-only link leaves the sampling head and its tables out. */
uint8_t policy_step_commit(policy_memory_t *mem, const policy_shield_t *shield, const int16_t *ranges, uint8_t a,
                           const policy_out_t out[POLICY_N_OUTPUTS]);
#if POLICY_N_OUTPUTS == 3
/* The argument check of policy_step_sample_raw / _f32 (policy.c): POLICY_ERR_NULL if a pointer is
 * NULL, POLICY_ERR_RNG_STATE if *rng_state is 0, else POLICY_OK. */
policy_status_t policy_step_sample_args(const policy_memory_t *mem, const void *sensors, const uint32_t *rng_state,
                                        const uint8_t *action);
#endif
#endif /* !POLICY_KIND_GENERIC */

#endif /* POLICY_KERNELS_H */
