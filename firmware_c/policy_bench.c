/*
 * policy_bench.c - host benchmark: time per decision of the C policy.
 *
 * Generates a fixed set of observations in the input domain (xorshift32, seed 1: ranges in
 * [0, d_max] px with 30% at d_max, phi in (-18000, 18000] cdeg), then times passes of
 * policy_decide_raw (or policy_decide_f32 with --f32) over them. Prints a table and one
 * parseable line (BENCH ...), or with --json one JSON object; the checksum is the sum of
 * (index+1)*action over one pass, so a speed claim can be traced to the outputs.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "policy.h"

#define BENCH_N_OBS 4096

static uint32_t bench_next(uint32_t *s)
{
    uint32_t x = *s;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    *s = x;
    return x;
}

static double bench_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static void usage(FILE *f)
{
    fprintf(f, "usage: policy_bench [--json] [--f32] [--passes N] [--help]\n"
               "  times policy_decide_raw (--f32: policy_decide_f32) over %d fixed observations,\n"
               "  N passes (default 50, after one warm-up pass); prints ns/decision and a checksum\n"
               "  of the actions (sum of (i+1)*action over one pass).\n"
               "  build: dtype %s, rounding %s, model sha256 %.12s\n",
            BENCH_N_OBS, POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME, POLICY_MODEL_SHA256);
}

static int16_t obs_raw[BENCH_N_OBS][POLICY_N_INPUTS];
static float obs_f32[BENCH_N_OBS][POLICY_N_INPUTS];

int main(int argc, char **argv)
{
    int json = 0, f32 = 0;
    long passes = 50;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--json") == 0) {
            json = 1;
        } else if (strcmp(argv[i], "--f32") == 0) {
            f32 = 1;
        } else if (strcmp(argv[i], "--passes") == 0 && i + 1 < argc) {
            passes = strtol(argv[++i], 0, 10);
            if (passes < 1) {
                usage(stderr);
                return 2;
            }
        } else if (strcmp(argv[i], "--help") == 0 || strcmp(argv[i], "-h") == 0) {
            usage(stdout);
            return 0;
        } else {
            usage(stderr);
            return 2;
        }
    }
    uint32_t s = 1;
    for (int r = 0; r < BENCH_N_OBS; r++) {
        for (int i = 0; i < POLICY_N_RANGES; i++) {
            const uint32_t u = bench_next(&s);
            obs_raw[r][i] = (int16_t)(u % 10u < 3u ? POLICY_D_MAX_PX : (int32_t)(u >> 8) % (POLICY_D_MAX_PX + 1));
            obs_f32[r][i] = (float)obs_raw[r][i];
        }
        obs_raw[r][POLICY_N_RANGES] = (int16_t)(17999 - (int32_t)(bench_next(&s) % 35999u)); /* (-18000, 18000] */
        obs_f32[r][POLICY_N_RANGES] = (float)obs_raw[r][POLICY_N_RANGES] / 100.0f;
    }
    static uint8_t act[BENCH_N_OBS];
    unsigned long checksum = 0;
    double best = 1e300, total = 0.0;
    for (long p = -1; p < passes; p++) {
        const double t0 = bench_now_ns();
        for (int r = 0; r < BENCH_N_OBS; r++) {
            if (f32) {
                (void)policy_decide_f32(obs_f32[r], &act[r]);
            } else {
                (void)policy_decide_raw(obs_raw[r], &act[r]);
            }
        }
        const double dt = bench_now_ns() - t0;
        if (p >= 0) {
            total += dt;
            best = dt < best ? dt : best;
        }
    }
    unsigned long counts[POLICY_N_OUTPUTS] = {0};
    for (int r = 0; r < BENCH_N_OBS; r++) {
        checksum += (unsigned long)(r + 1) * act[r];
        counts[act[r]]++;
    }
    const double mean_ns = total / (double)passes / BENCH_N_OBS;
    const double best_ns = best / BENCH_N_OBS;
    const char *entry = f32 ? "policy_decide_f32" : "policy_decide_raw";
    if (json) {
        printf("{\"bench\": \"policy\", \"entry\": \"%s\", \"dtype\": \"%s\", \"rounding\": \"%s\", "
               "\"model_sha256\": \"%s\", \"n_obs\": %d, \"passes\": %ld, \"ns_per_decision_mean\": %.1f, "
               "\"ns_per_decision_best\": %.1f, \"checksum\": %lu, \"weight_bytes\": %d, \"scratch_bytes\": %d}\n",
               entry, POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME, POLICY_MODEL_SHA256, BENCH_N_OBS, passes, mean_ns,
               best_ns, checksum, POLICY_WEIGHT_BYTES, POLICY_SCRATCH_BYTES);
        return 0;
    }
    printf("policy_bench: %s, dtype %s, rounding %s, model %.12s\n", entry, POLICY_DTYPE_NAME,
           POLICY_ROUNDING_NAME, POLICY_MODEL_SHA256);
    printf("  observations      %d x %ld passes\n", BENCH_N_OBS, passes);
    printf("  ns/decision mean  %.1f\n  ns/decision best  %.1f\n", mean_ns, best_ns);
    printf("  actions           ");
    for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
        printf("%s%d:%lu", o ? " " : "", o, counts[o]);
    }
    printf("\n  footprint         %d B constants, %d B scratch\n", POLICY_WEIGHT_BYTES, POLICY_SCRATCH_BYTES);
    printf("BENCH entry=%s dtype=%s rounding=%s ns_per_decision=%.1f best=%.1f checksum=%lu\n", entry,
           POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME, mean_ns, best_ns, checksum);
    return 0;
}
