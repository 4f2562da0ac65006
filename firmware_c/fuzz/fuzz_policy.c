/*
 * fuzz_policy.c - libFuzzer harness over the public C API (policy.h), one binary per dtype build.
 *
 * Build (firmware_c/fuzz/run_fuzz.py does this; `make fuzz` runs it):
 *   clang -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all \
 *         -I build/firmware/<dtype> -I firmware_c -o fuzz_policy_<dtype> \
 *         firmware_c/fuzz/fuzz_policy.c firmware_c/policy*.c -lm
 *
 * Input layout (short inputs are zero-padded, so every byte string is a valid input):
 *   [0..4)     uint32 little-endian xorshift32 state for the stochastic entries (0 allowed)
 *   [4..76)    18 float32 LE: observation for the float entries (px, degrees; any bit pattern:
 *              NaN, +-inf, huge, negative, denormal)
 *   [4..40)    the same bytes read as 18 int16 LE: observation for the raw entries (any values)
 *   [76..)     extra rows: every further 72 bytes is one float row and its first 36 bytes one
 *              raw row, fed to the batch entries with the head row (at most FUZZ_MAX_ROWS rows)
 *
 * Invariants checked (any violation aborts with a message, which libFuzzer reports as a crash):
 *   I1 status in the enum; OK statuses only (the arguments are valid); action in [0, N_OUTPUTS)
 *   I2 action == argmax(out), ties -> lowest index; float32 build: finite outputs
 *   I3 status OK iff the input was inside its domain (computed independently here)
 *   I4 raw entry on x == raw entry on the sanitized equivalent of x (same outputs, status OK)
 *   I5 float entry == raw entry on policy_raw_from_f32(x) (integer builds; the raw vector is in
 *      its domain); float32 build: raw entry on r == float entry on (r_d, r_phi / 100)
 *   I6 determinism: a second call gives identical bytes (outputs, action, status, rng state)
 *   I7 stochastic: state 0 -> POLICY_ERR_RNG_STATE with nothing written; else the state advances
 *      by exactly one xorshift32 step, probabilities sum to 65536 +- N_OUTPUTS, each <= 65536,
 *      the argmax action has the largest probability, the sampled action's probability is
 *      reachable (> 0 unless it rounded down), and the float entry equals the raw one (I5)
 *   I8 batch entries equal the single-row calls row by row; aggregate status is the worst row's
 *   I9 NULL arguments -> POLICY_ERR_NULL and nothing written; policy_status_str never NULL
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "policy.h"

#define FUZZ_MAX_ROWS 4
#define FUZZ_ROW_BYTES (4 * POLICY_N_INPUTS)
#define FUZZ_HEAD_BYTES (4 + FUZZ_ROW_BYTES)

#define CHECK(cond, ...)                                                                           \
    do {                                                                                           \
        if (!(cond)) {                                                                             \
            fprintf(stderr, "%s:%d: invariant violated: %s\n  ", __FILE__, __LINE__, #cond);    \
            fprintf(stderr, __VA_ARGS__);                                                          \
            fprintf(stderr, "\n  build: dtype %s, rounding %s\n", POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME); \
            abort();                                                                               \
        }                                                                                          \
    } while (0)

#if POLICY_DTYPE_FLOAT32
#define IS_FLOAT_BUILD 1
#else
#define IS_FLOAT_BUILD 0
#endif

static uint32_t rd_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static float rd_f32(const uint8_t *p)
{
    const uint32_t u = rd_u32(p);
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

static int16_t rd_i16(const uint8_t *p)
{
    const uint16_t u = (uint16_t)(p[0] | p[1] << 8);
    int16_t v;
    memcpy(&v, &u, sizeof v);
    return v;
}

static uint32_t xorshift32_ref(uint32_t x)
{
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    return x;
}

static int status_ok(policy_status_t s)
{
    return s == POLICY_OK || s == POLICY_OK_SANITIZED;
}

static uint8_t argmax_ref(const policy_out_t out[POLICY_N_OUTPUTS])
{
    uint8_t best = 0;
    for (uint8_t o = 1; o < POLICY_N_OUTPUTS; o++) {
        if (out[o] > out[best]) {
            best = o;
        }
    }
    return best;
}

/* The raw domain (policy.h): ranges [0, d_max] px, phi (-18000, 18000] cdeg. */
static int raw_in_domain(const int16_t r[POLICY_N_INPUTS])
{
    for (int i = 0; i < POLICY_N_RANGES; i++) {
        if (r[i] < 0 || r[i] > POLICY_D_MAX_PX) {
            return 0;
        }
    }
    return r[POLICY_N_RANGES] > -POLICY_PHI_RAW_MAX && r[POLICY_N_RANGES] <= POLICY_PHI_RAW_MAX;
}

/* Independent sanitization of a raw vector (clamp ranges, wrap phi once). */
static void raw_sanitize_ref(const int16_t in[POLICY_N_INPUTS], int16_t out[POLICY_N_INPUTS])
{
    for (int i = 0; i < POLICY_N_RANGES; i++) {
        out[i] = in[i] < 0 ? 0 : (in[i] > POLICY_D_MAX_PX ? (int16_t)POLICY_D_MAX_PX : in[i]);
    }
    int32_t p = in[POLICY_N_RANGES];
    if (p > POLICY_PHI_RAW_MAX) {
        p -= 2 * POLICY_PHI_RAW_MAX;
    } else if (p <= -POLICY_PHI_RAW_MAX) {
        p += 2 * POLICY_PHI_RAW_MAX;
    }
    out[POLICY_N_RANGES] = (int16_t)p;
}

/* The float domain (policy.h): ranges [0, d_max] (not NaN), phi finite in (-180, 180]. */
static int f32_in_domain(const float x[POLICY_N_INPUTS])
{
    for (int i = 0; i < POLICY_N_RANGES; i++) {
        if (!(x[i] >= 0.0f && x[i] <= (float)POLICY_D_MAX_PX)) {
            return 0;
        }
    }
    const float p = x[POLICY_N_RANGES];
    return p > -180.0f && p <= 180.0f;
}

static void check_outputs(const char *what, policy_status_t st, uint8_t action,
                          const policy_out_t out[POLICY_N_OUTPUTS])
{
    CHECK(status_ok(st), "%s: status %d (%s)", what, (int)st, policy_status_str(st));
    CHECK(action < POLICY_N_OUTPUTS, "%s: action %u", what, (unsigned)action);
    CHECK(action == argmax_ref(out), "%s: action %u is not the argmax %u", what, (unsigned)action,
          (unsigned)argmax_ref(out));
#if IS_FLOAT_BUILD
    for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
        CHECK(isfinite(out[o]), "%s: output %d is %g", what, o, (double)out[o]);
    }
#endif
}

/* I1-I4, I6 on one raw row; returns the status, fills action/out. */
static policy_status_t check_raw(const int16_t r[POLICY_N_INPUTS], uint8_t *action,
                                 policy_out_t out[POLICY_N_OUTPUTS])
{
    policy_out_t out2[POLICY_N_OUTPUTS], out3[POLICY_N_OUTPUTS];
    uint8_t a2 = 0xEE, a3 = 0xEE, a4 = 0xEE;
    *action = 0xEE;
    const policy_status_t st = policy_forward_raw(r, action, out);
    check_outputs("policy_forward_raw", st, *action, out);
    CHECK((st == POLICY_OK) == raw_in_domain(r), "raw status %s but in_domain=%d (phi %d)",
          policy_status_str(st), raw_in_domain(r), (int)r[POLICY_N_RANGES]);
    /* I6 determinism */
    const policy_status_t st2 = policy_forward_raw(r, &a2, out2);
    CHECK(st2 == st && a2 == *action && memcmp(out, out2, sizeof out2) == 0, "second call differs");
    /* decide entry agrees */
    const policy_status_t st4 = policy_decide_raw(r, &a4);
    CHECK(st4 == st && a4 == *action, "policy_decide_raw %s/%u vs forward %s/%u", policy_status_str(st4),
          (unsigned)a4, policy_status_str(st), (unsigned)*action);
    /* out-only call agrees */
    memset(out2, 0, sizeof out2);
    CHECK(policy_forward_raw(r, 0, out2) == st && memcmp(out, out2, sizeof out2) == 0, "out-only call differs");
    /* I4 sanitized equivalent */
    int16_t s[POLICY_N_INPUTS];
    raw_sanitize_ref(r, s);
    const policy_status_t st3 = policy_forward_raw(s, &a3, out3);
    CHECK(st3 == POLICY_OK, "sanitized input still gives %s", policy_status_str(st3));
    CHECK(a3 == *action && memcmp(out, out3, sizeof out3) == 0, "raw result differs from its sanitized equivalent");
    return st;
}

/* I1-I3, I5, I6 on one float row. */
static policy_status_t check_f32(const float x[POLICY_N_INPUTS], uint8_t *action, policy_out_t out[POLICY_N_OUTPUTS])
{
    policy_out_t out2[POLICY_N_OUTPUTS];
    uint8_t a2 = 0xEE, a4 = 0xEE;
    *action = 0xEE;
    const policy_status_t st = policy_forward_f32(x, action, out);
    check_outputs("policy_forward_f32", st, *action, out);
    CHECK((st == POLICY_OK) == f32_in_domain(x), "float status %s but in_domain=%d (phi %a)",
          policy_status_str(st), f32_in_domain(x), (double)x[POLICY_N_RANGES]);
    const policy_status_t st2 = policy_forward_f32(x, &a2, out2);
    CHECK(st2 == st && a2 == *action && memcmp(out, out2, sizeof out2) == 0, "second float call differs");
    CHECK(policy_decide_f32(x, &a4) == st && a4 == *action, "policy_decide_f32 differs");

    int16_t raw[POLICY_N_INPUTS], raw2[POLICY_N_INPUTS];
    const policy_status_t sr = policy_raw_from_f32(x, raw);
    CHECK(sr == st, "policy_raw_from_f32 status %s vs forward_f32 %s", policy_status_str(sr), policy_status_str(st));
    CHECK(raw_in_domain(raw), "policy_raw_from_f32 left phi %d / a range outside the raw domain", (int)raw[POLICY_N_RANGES]);
    CHECK(policy_raw_from_f32(x, raw2) == sr && memcmp(raw, raw2, sizeof raw) == 0, "raw_from_f32 not deterministic");
#if !IS_FLOAT_BUILD
    /* I5: integer builds decide on exactly the converted raw vector */
    policy_out_t out3[POLICY_N_OUTPUTS];
    uint8_t a3 = 0xEE;
    const policy_status_t st3 = policy_forward_raw(raw, &a3, out3);
    CHECK(st3 == POLICY_OK, "converted raw vector gives %s", policy_status_str(st3));
    CHECK(a3 == *action && memcmp(out, out3, sizeof out3) == 0, "float entry differs from the raw entry on its raw vector");
#endif
    return st;
}

#if IS_FLOAT_BUILD
/* I5 for the float32 build: raw entry on an in-domain r == float entry on (r_d, r_phi / 100). */
static void check_raw_vs_f32(const int16_t r[POLICY_N_INPUTS])
{
    int16_t s[POLICY_N_INPUTS];
    float x[POLICY_N_INPUTS];
    policy_out_t o1[POLICY_N_OUTPUTS], o2[POLICY_N_OUTPUTS];
    uint8_t a1 = 0xEE, a2 = 0xEE;
    raw_sanitize_ref(r, s);
    for (int i = 0; i < POLICY_N_RANGES; i++) {
        x[i] = (float)s[i];
    }
    x[POLICY_N_RANGES] = (float)s[POLICY_N_RANGES] / (float)POLICY_PHI_RAW_PER_DEG;
    const policy_status_t s1 = policy_forward_raw(s, &a1, o1);
    const policy_status_t s2 = policy_forward_f32(x, &a2, o2);
    CHECK(s1 == POLICY_OK && s2 == POLICY_OK, "in-domain raw/float give %s/%s", policy_status_str(s1), policy_status_str(s2));
    CHECK(a1 == a2 && memcmp(o1, o2, sizeof o1) == 0, "float32 build: raw entry differs from the float entry");
}
#endif

static void check_probs(const char *what, uint8_t action, const uint32_t p[POLICY_N_OUTPUTS], uint8_t amax)
{
    uint64_t sum = 0;
    uint32_t pmax = 0;
    for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
        CHECK(p[o] <= 65536u, "%s: probs_q16[%d] = %u > 65536", what, o, p[o]);
        sum += p[o];
        pmax = p[o] > pmax ? p[o] : pmax;
    }
    CHECK(sum + POLICY_N_OUTPUTS >= 65536u && sum <= 65536u + POLICY_N_OUTPUTS, "%s: probabilities sum to %llu",
          what, (unsigned long long)sum);
    CHECK(p[amax] == pmax, "%s: argmax action %u has probability %u < max %u", what, (unsigned)amax, p[amax], pmax);
    CHECK(action < POLICY_N_OUTPUTS, "%s: sampled action %u", what, (unsigned)action);
}

/* I7 on one row pair (raw r, float x) with state s0. */
static void check_sample(const int16_t r[POLICY_N_INPUTS], const float x[POLICY_N_INPUTS], uint32_t s0,
                         uint8_t amax_raw, uint8_t amax_f32)
{
    uint32_t st = s0, st2 = s0;
    uint8_t a = 0xEE, a2 = 0xEE;
    uint32_t p[POLICY_N_OUTPUTS], p2[POLICY_N_OUTPUTS];
    memset(p, 0xAB, sizeof p);
    policy_status_t s = policy_sample_raw(r, &st, &a, p);
    if (s0 == 0) {
        CHECK(s == POLICY_ERR_RNG_STATE, "state 0 gave %s", policy_status_str(s));
        CHECK(st == 0 && a == 0xEE && p[0] == 0xABABABABu, "state 0: something was written");
    } else {
        CHECK(status_ok(s), "policy_sample_raw: %s", policy_status_str(s));
        CHECK((s == POLICY_OK) == raw_in_domain(r), "sample_raw status %s", policy_status_str(s));
        CHECK(st == xorshift32_ref(s0), "state %u -> %u, expected %u", s0, st, xorshift32_ref(s0));
        check_probs("policy_sample_raw", a, p, amax_raw);
        CHECK(policy_sample_raw(r, &st2, &a2, p2) == s && st2 == st && a2 == a && memcmp(p, p2, sizeof p) == 0,
              "second sample_raw call differs");
        uint32_t st3 = s0;
        uint8_t a3 = 0xEE;
        CHECK(policy_sample_raw(r, &st3, &a3, 0) == s && a3 == a && st3 == st, "probs_q16 = NULL changes the draw");
    }
    st = s0;
    a = 0xEE;
    memset(p, 0xAB, sizeof p);
    s = policy_sample_f32(x, &st, &a, p);
    if (s0 == 0) {
        CHECK(s == POLICY_ERR_RNG_STATE, "f32 state 0 gave %s", policy_status_str(s));
        CHECK(st == 0 && a == 0xEE && p[0] == 0xABABABABu, "f32 state 0: something was written");
        return;
    }
    CHECK(status_ok(s), "policy_sample_f32: %s", policy_status_str(s));
    CHECK((s == POLICY_OK) == f32_in_domain(x), "sample_f32 status %s", policy_status_str(s));
    CHECK(st == xorshift32_ref(s0), "f32 state advanced wrongly");
    check_probs("policy_sample_f32", a, p, amax_f32);
#if !IS_FLOAT_BUILD
    int16_t raw[POLICY_N_INPUTS];
    (void)policy_raw_from_f32(x, raw);
    st2 = s0;
    a2 = 0xEE;
    CHECK(policy_sample_raw(raw, &st2, &a2, p2) == POLICY_OK && a2 == a && memcmp(p, p2, sizeof p) == 0,
          "sample_f32 differs from sample_raw on its raw vector");
#endif
}

static void check_nulls(const int16_t r[POLICY_N_INPUTS], const float x[POLICY_N_INPUTS], uint32_t s0)
{
    uint8_t a = 0xEE;
    uint32_t st = s0 ? s0 : 1u;
    policy_out_t out[POLICY_N_OUTPUTS];
    int16_t raw[POLICY_N_INPUTS];
    CHECK(policy_decide_raw(0, &a) == POLICY_ERR_NULL && a == 0xEE, "decide_raw(NULL obs)");
    CHECK(policy_decide_raw(r, 0) == POLICY_ERR_NULL, "decide_raw(NULL action)");
    CHECK(policy_forward_raw(r, 0, 0) == POLICY_ERR_NULL, "forward_raw(NULL, NULL)");
    CHECK(policy_forward_raw(0, &a, out) == POLICY_ERR_NULL && a == 0xEE, "forward_raw(NULL obs)");
    CHECK(policy_sample_raw(r, 0, &a, 0) == POLICY_ERR_NULL && a == 0xEE, "sample_raw(NULL state)");
    CHECK(policy_sample_raw(r, &st, 0, 0) == POLICY_ERR_NULL && st == (s0 ? s0 : 1u), "sample_raw(NULL action)");
    CHECK(policy_sample_raw(0, &st, &a, 0) == POLICY_ERR_NULL && a == 0xEE, "sample_raw(NULL obs)");
    CHECK(policy_raw_from_f32(x, 0) == POLICY_ERR_NULL, "raw_from_f32(NULL raw)");
    CHECK(policy_raw_from_f32(0, raw) == POLICY_ERR_NULL, "raw_from_f32(NULL obs)");
    CHECK(policy_decide_f32(0, &a) == POLICY_ERR_NULL && a == 0xEE, "decide_f32(NULL)");
    CHECK(policy_decide_f32(x, 0) == POLICY_ERR_NULL, "decide_f32(NULL action)");
    CHECK(policy_forward_f32(x, 0, 0) == POLICY_ERR_NULL, "forward_f32(NULL, NULL)");
    CHECK(policy_sample_f32(x, 0, &a, 0) == POLICY_ERR_NULL && a == 0xEE, "sample_f32(NULL state)");
    CHECK(policy_forward_raw_batch(0, 1, &a, 0) == POLICY_ERR_NULL, "raw_batch(NULL obs)");
    CHECK(policy_forward_raw_batch(r, 1, 0, 0) == POLICY_ERR_NULL, "raw_batch(NULL, NULL)");
    CHECK(policy_decide_raw_batch(r, 1, 0) == POLICY_ERR_NULL, "decide_raw_batch(NULL actions)");
    CHECK(policy_forward_f32_batch(0, 1, &a, 0) == POLICY_ERR_NULL, "f32_batch(NULL obs)");
    CHECK(policy_decide_f32_batch(x, 1, 0) == POLICY_ERR_NULL, "decide_f32_batch(NULL actions)");
    CHECK(policy_forward_raw_batch(0, 0, 0, 0) == POLICY_OK && policy_forward_f32_batch(0, 0, 0, 0) == POLICY_OK,
          "n == 0 must be a no-op returning POLICY_OK");
    CHECK(a == 0xEE, "an ERR_NULL call wrote the action");
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    uint8_t head[FUZZ_HEAD_BYTES];
    memset(head, 0, sizeof head);
    memcpy(head, data, size < sizeof head ? size : sizeof head);

    const uint32_t s0 = rd_u32(head);
    float x[POLICY_N_INPUTS];
    int16_t r[POLICY_N_INPUTS];
    for (int i = 0; i < POLICY_N_INPUTS; i++) {
        x[i] = rd_f32(head + 4 + 4 * i);
        r[i] = rd_i16(head + 4 + 2 * i);
    }

    uint8_t a_raw, a_f32;
    policy_out_t o_raw[POLICY_N_OUTPUTS], o_f32[POLICY_N_OUTPUTS];
    (void)check_raw(r, &a_raw, o_raw);
    (void)check_f32(x, &a_f32, o_f32);
#if IS_FLOAT_BUILD
    check_raw_vs_f32(r);
#endif
    check_sample(r, x, s0, a_raw, a_f32);
    check_nulls(r, x, s0);

    /* status strings: any value, including out of the enum */
    const policy_status_t any = (policy_status_t)(head[4] % 8);
    const char *name = policy_status_str(any);
    CHECK(name != 0 && name[0] != '\0', "policy_status_str(%d)", (int)any);
    if ((unsigned)any >= (unsigned)POLICY_STATUS_COUNT) {
        CHECK(strcmp(name, "POLICY_STATUS_UNKNOWN") == 0, "policy_status_str(%d) = %s", (int)any, name);
    }

    /* I8 batch: row 0 is the head row, then the extra rows */
    if (size > FUZZ_HEAD_BYTES) {
        size_t n = 1 + (size - FUZZ_HEAD_BYTES) / FUZZ_ROW_BYTES;
        n = n > FUZZ_MAX_ROWS ? FUZZ_MAX_ROWS : n;
        /* exactly-sized heap copies so ASan sees any read past the last row */
        float *xb = malloc(n * sizeof(float) * POLICY_N_INPUTS);
        int16_t *rb = malloc(n * sizeof(int16_t) * POLICY_N_INPUTS);
        uint8_t *ab = malloc(n);
        policy_out_t *ob = malloc(n * sizeof(policy_out_t) * POLICY_N_OUTPUTS);
        CHECK(xb && rb && ab && ob, "out of memory");
        memcpy(xb, x, sizeof x);
        memcpy(rb, r, sizeof r);
        for (size_t k = 1; k < n; k++) {
            const uint8_t *p = data + FUZZ_HEAD_BYTES + (k - 1) * FUZZ_ROW_BYTES;
            for (int i = 0; i < POLICY_N_INPUTS; i++) {
                xb[k * POLICY_N_INPUTS + (size_t)i] = rd_f32(p + 4 * i);
                rb[k * POLICY_N_INPUTS + (size_t)i] = rd_i16(p + 2 * i);
            }
        }
        for (int pass = 0; pass < 2; pass++) {
            const policy_status_t sb = pass == 0 ? policy_forward_raw_batch(rb, n, ab, ob)
                                                 : policy_forward_f32_batch(xb, n, ab, ob);
            int any_san = 0;
            for (size_t k = 0; k < n; k++) {
                uint8_t a1 = 0xEE;
                policy_out_t o1[POLICY_N_OUTPUTS];
                const policy_status_t s1 = pass == 0 ? policy_forward_raw(rb + k * POLICY_N_INPUTS, &a1, o1)
                                                     : policy_forward_f32(xb + k * POLICY_N_INPUTS, &a1, o1);
                check_outputs(pass == 0 ? "batch row (raw)" : "batch row (f32)", s1, a1, o1);
                any_san |= s1 == POLICY_OK_SANITIZED;
                CHECK(ab[k] == a1 && memcmp(ob + k * POLICY_N_OUTPUTS, o1, sizeof o1) == 0,
                      "batch pass %d row %zu differs from the single call", pass, k);
            }
            CHECK(sb == (any_san ? POLICY_OK_SANITIZED : POLICY_OK), "batch pass %d status %s (any sanitized %d)",
                  pass, policy_status_str(sb), any_san);
            uint8_t *ab2 = malloc(n);
            CHECK(ab2, "out of memory");
            const policy_status_t sd = pass == 0 ? policy_decide_raw_batch(rb, n, ab2) : policy_decide_f32_batch(xb, n, ab2);
            CHECK(sd == sb && memcmp(ab, ab2, n) == 0, "decide batch pass %d differs", pass);
            free(ab2);
        }
        free(xb);
        free(rb);
        free(ab);
        free(ob);
    }
    return 0;
}
