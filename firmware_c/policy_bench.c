/*
 * policy_bench.c - host benchmark: time per decision of the C policy (one binary per dtype build).
 *
 * Inputs: POLICY_N_INPUTS per row (18 sensors, then POLICY_N_PREV one-hot blocks of a short-memory
 * model): a fixed set of observations in the input domain (xorshift32, --seed, default 1: ranges in
 * [0, d_max] px with 30% at d_max, phi in (-18000, 18000] cdeg, each previous action uniform in
 * {none, ahead, left, right}, none = an all-zero block), or --obs FILE: raw int16 little-endian rows
 * (n, POLICY_N_INPUTS) as written by host_sim/bench.py, so the C runs on the very inputs the Python
 * paths ran on.
 *
 * Timing: one warm-up pass, then --passes passes over the observations, each cut into batches of
 * --batch rows; every batch is timed (CLOCK_MONOTONIC) and gives one ns/decision sample. Reported:
 * median and p99 over all batch samples (the median is the figure; the machine is shared and noisy),
 * the mean, the best, decisions/s = 1e9 / median. Two entries are timed:
 *   single  policy_decide_raw (--f32: policy_decide_f32) called once per row
 *   batch   policy_decide_raw_batch (--f32: policy_decide_f32_batch), one call per batch
 *
 * Checks (the only reasons for a non-zero exit, never speed):
 *   - every pass of both entries gives the same actions as policy_forward_raw/_f32 row by row
 *     (the reference path), else exit 1 with the first differing row;
 *   - --expect-checksum C: the checksum must equal C (e.g. the numpy emulator's), else exit 1;
 *   - at start-up, the export set it was compiled from checks against its manifest, else exit 3.
 * Checksum: sum over rows of (index+1)*action, one pass (uint64), so a speed figure can be traced
 * to the actions it produced. Prints a table and one parseable line (BENCH ...), or with --json one
 * JSON object, both with the CPU model (/proc/cpuinfo) and the host SIMD path the entries ran
 * (policy_simd_path: the environment's POLICY_SIMD, --simd, else the best the CPU has; "reference"
 * for a -DPOLICY_TILE_ROWS=1 build).
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "policy.h"
#include "policy_manifest.h"
#include "policy_kernels.h" /* the host SIMD dispatch: policy_simd_* */

#define BENCH_DEFAULT_N 4096L
#define BENCH_MAX_N 1000000L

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

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* q-quantile (0..1) of sorted v[0..n): nearest rank. */
static double quantile(const double *v, size_t n, double q)
{
    size_t k = (size_t)(q * (double)n + 0.999999);
    k = k < 1 ? 1 : (k > n ? n : k);
    return v[k - 1];
}

static void usage(FILE *f)
{
    fprintf(f,
            "usage: policy_bench [--json] [--f32] [--passes N] [--batch B] [--n N] [--seed S]\n"
            "                    [--obs FILE] [--expect-checksum C] [--simd PATH] [--help]\n"
            "  Times the C policy of this build (dtype %s, rounding %s, model sha256 %.12s).\n"
            "  single: policy_decide_raw once per row; batch: policy_decide_raw_batch per batch\n"
            "  (--f32: the float entries policy_decide_f32 / policy_decide_f32_batch, px and degrees).\n"
            "  --n N        number of fixed-seed observations (default %ld; ignored with --obs)\n"
            "  --seed S     xorshift32 seed of the observations (default 1, nonzero)\n"
            "  --obs FILE   raw int16 little-endian rows (n, %d) instead (px, centidegrees, one-hots)\n"
            "  --passes N   timed passes after one warm-up pass (default 50)\n"
            "  --batch B    rows per timed batch (default 256): one ns/decision sample per batch\n"
            "  --expect-checksum C  exit 1 unless the checksum equals C\n"
            "  --simd PATH  host SIMD path: scalar, avx2, avx512bw, avx512vnni or auto (default: the\n"
            "               environment's POLICY_SIMD, else auto = the best this CPU and build have);\n"
            "               exit 2 if the CPU or the build lacks it. The path run is printed.\n"
            "  --json       one JSON object instead of the table + BENCH line\n"
            "  Reports ns/decision median and p99 over the batch samples (also mean, best),\n"
            "  decisions/s (1e9/median) and the checksum sum((i+1)*action) of one pass.\n"
            "  Exit 0 ok, 1 wrong results (entries disagree with policy_forward_*, or checksum\n"
            "  mismatch), 2 usage / input error, 3 its export set fails its manifest check\n"
            "  (policy_manifest.h). Never fails on speed.\n",
            POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME, POLICY_MODEL_SHA256, BENCH_DEFAULT_N, POLICY_N_INPUTS);
}

typedef struct bench_stats {
    double median, p99, mean, best;
} bench_stats_t;

static bench_stats_t stats_of(double *v, size_t n)
{
    bench_stats_t s;
    double sum = 0.0;
    qsort(v, n, sizeof *v, cmp_double);
    for (size_t i = 0; i < n; i++) {
        sum += v[i];
    }
    s.median = n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
    s.p99 = quantile(v, n, 0.99);
    s.mean = sum / (double)n;
    s.best = v[0];
    return s;
}

static int parse_long(const char *s, long lo, long hi, long *out)
{
    char *end = 0;
    const long v = strtol(s, &end, 10);
    if (!s[0] || *end || v < lo || v > hi) {
        return 0;
    }
    *out = v;
    return 1;
}

static int16_t *load_obs(const char *path, long *n_out)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "policy_bench: %s: cannot open (write it with `python -m host_sim.bench`)\n", path);
        return 0;
    }
    long bytes = -1;
    if (fseek(f, 0, SEEK_END) == 0) {
        bytes = ftell(f);
    }
    rewind(f);
    const long row = (long)(POLICY_N_INPUTS * sizeof(int16_t));
    if (bytes <= 0 || bytes % row != 0 || bytes / row > BENCH_MAX_N) {
        fprintf(stderr, "policy_bench: %s: %ld bytes is not 1..%ld rows of %d int16\n", path, bytes, BENCH_MAX_N,
                POLICY_N_INPUTS);
        fclose(f);
        return 0;
    }
    const long n = bytes / row;
    int16_t *obs = malloc((size_t)bytes);
    unsigned char *buf = malloc((size_t)bytes);
    if (!obs || !buf || fread(buf, 1, (size_t)bytes, f) != (size_t)bytes) {
        fprintf(stderr, "policy_bench: %s: read failed\n", path);
        free(obs);
        free(buf);
        fclose(f);
        return 0;
    }
    fclose(f);
    for (long i = 0; i < n * POLICY_N_INPUTS; i++) { /* little-endian, independent of the host */
        const uint16_t u = (uint16_t)(buf[2 * i] | (buf[2 * i + 1] << 8));
        obs[i] = (int16_t)(u >= 0x8000u ? (int32_t)u - 65536 : (int32_t)u);
    }
    free(buf);
    *n_out = n;
    return obs;
}

/* the export set this build was compiled from must check against its manifest (exit 3 otherwise) */
static int bench_check_set(const char *argv0)
{
    return policy_manifest_check("policy_bench", argv0) == 0;
}

/* The CPU model (/proc/cpuinfo "model name"), "unknown" elsewhere; quotes and backslashes dropped. */
static void cpu_model(char *buf, size_t size)
{
    snprintf(buf, size, "unknown");
    FILE *f = fopen("/proc/cpuinfo", "r");
    char line[512];
    while (f && fgets(line, sizeof line, f)) {
        if (strncmp(line, "model name", 10) == 0 && strchr(line, ':')) {
            const char *v = strchr(line, ':') + 1;
            size_t k = 0;
            for (v += *v == ' '; *v && *v != '\n' && k + 1 < size; v++) {
                if (*v != '"' && *v != '\\') {
                    buf[k++] = *v;
                }
            }
            buf[k] = 0;
            break;
        }
    }
    if (f) {
        fclose(f);
    }
}

#if POLICY_TILE_ROWS > 1
/* A path name -> its number (auto -> POLICY_SIMD_AUTO); -2 for another name. */
static int simd_parse(const char *name)
{
    if (strcmp(name, "auto") == 0) {
        return POLICY_SIMD_AUTO;
    }
    for (int p = 0; p < POLICY_SIMD_COUNT; p++) {
        if (strcmp(name, policy_simd_name(p)) == 0) {
            return p;
        }
    }
    return -2;
}
#endif

int main(int argc, char **argv)
{
    int json = 0, f32 = 0, have_expect = 0;
    long passes = 50, batch = 256, n = BENCH_DEFAULT_N, seed = 1;
    unsigned long long expect = 0;
    const char *obs_path = 0;
    const char *simd = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const int has_val = i + 1 < argc;
        if (strcmp(a, "--json") == 0) {
            json = 1;
        } else if (strcmp(a, "--f32") == 0) {
            f32 = 1;
        } else if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage(stdout);
            return 0;
        } else if (has_val && strcmp(a, "--passes") == 0 && parse_long(argv[i + 1], 1, 1000000L, &passes)) {
            i++;
        } else if (has_val && strcmp(a, "--batch") == 0 && parse_long(argv[i + 1], 1, BENCH_MAX_N, &batch)) {
            i++;
        } else if (has_val && strcmp(a, "--n") == 0 && parse_long(argv[i + 1], 1, BENCH_MAX_N, &n)) {
            i++;
        } else if (has_val && strcmp(a, "--seed") == 0 && parse_long(argv[i + 1], 1, 0xFFFFFFFFL, &seed)) {
            i++;
        } else if (has_val && strcmp(a, "--obs") == 0) {
            obs_path = argv[++i];
        } else if (has_val && strcmp(a, "--simd") == 0) {
            simd = argv[++i];
        } else if (has_val && strcmp(a, "--expect-checksum") == 0) {
            char *end = 0;
            expect = strtoull(argv[++i], &end, 10);
            if (!argv[i][0] || *end) {
                usage(stderr);
                return 2;
            }
            have_expect = 1;
        } else {
            fprintf(stderr, "policy_bench: bad argument %s\n", a);
            usage(stderr);
            return 2;
        }
    }

    if (!bench_check_set(argv[0])) {
        return 3;
    }
    /* the SIMD path: --simd, else POLICY_SIMD (read by the library at first use; checked here) */
    const char *env_simd = getenv("POLICY_SIMD");
#if POLICY_TILE_ROWS > 1
    if (env_simd && env_simd[0] && simd_parse(env_simd) == -2) {
        fprintf(stderr, "policy_bench: POLICY_SIMD=%s: not a path (scalar, avx2, avx512bw, avx512vnni, auto)\n",
                env_simd);
        return 2;
    }
    if (simd) {
        const int want = simd_parse(simd);
        if (want == -2 || policy_simd_select(want) < 0) {
            fprintf(stderr, "policy_bench: --simd %s: %s\n", simd,
                    want == -2 ? "not a path (scalar, avx2, avx512bw, avx512vnni, auto)"
                               : "this CPU or this build lacks it (see --help)");
            return 2;
        }
    }
    const char *simd_path = policy_simd_name(policy_simd_path());
#else
    if (simd && strcmp(simd, "scalar") != 0 && strcmp(simd, "auto") != 0) {
        fprintf(stderr, "policy_bench: --simd %s: this build (-DPOLICY_TILE_ROWS=1) has the reference path only\n",
                simd);
        return 2;
    }
    const char *simd_path = "reference";
#endif
    char cpu[256];
    cpu_model(cpu, sizeof cpu);

    int16_t *obs_raw = 0;
    if (obs_path) {
        obs_raw = load_obs(obs_path, &n);
        if (!obs_raw) {
            return 2;
        }
    } else {
        obs_raw = calloc((size_t)n * POLICY_N_INPUTS, sizeof(int16_t)); /* one-hot blocks start all 0 (none) */
        if (!obs_raw) {
            return 2;
        }
        uint32_t s = (uint32_t)seed;
#if POLICY_KIND_GENERIC
        static const int16_t lo[POLICY_N_INPUTS] = POLICY_IN_RAW_LO_INIT, hi[POLICY_N_INPUTS] = POLICY_IN_RAW_HI_INIT;
        for (long r = 0; r < n; r++) { /* generic: uniform over each input's raw domain */
            int16_t *o = obs_raw + r * POLICY_N_INPUTS;
            for (int i = 0; i < POLICY_N_INPUTS; i++) {
                const uint32_t span = (uint32_t)((int32_t)hi[i] - (int32_t)lo[i]) + 1u;
                o[i] = (int16_t)((int32_t)lo[i] + (int32_t)((bench_next(&s) >> 8) % span));
            }
        }
#else
        for (long r = 0; r < n; r++) {
            int16_t *o = obs_raw + r * POLICY_N_INPUTS;
            for (int i = 0; i < POLICY_N_RANGES; i++) {
                const uint32_t u = bench_next(&s);
                o[i] = (int16_t)(u % 10u < 3u ? POLICY_D_MAX_PX : (int32_t)(u >> 8) % (POLICY_D_MAX_PX + 1));
            }
#if POLICY_HAS_PHI
            o[POLICY_PHI_INDEX] = (int16_t)(17999 - (int32_t)(bench_next(&s) % 35999u)); /* (-18000, 18000] */
#endif
#if POLICY_HAS_GOAL_DIST
            o[POLICY_GOAL_INDEX] = (int16_t)(bench_next(&s) % (POLICY_GOAL_DIST_MAX_PX + 1u));
#endif
            for (int j = 0; j < POLICY_N_PREV; j++) { /* a_{t-1-j}: 0..2, or 3 = none (block stays 0) */
                const uint32_t a = bench_next(&s) % 4u;
                if (a < 3u) {
                    o[POLICY_N_SENSORS + 3 * j + (int)a] = 1;
                }
            }
        }
#endif
    }
    float *obs_f32 = malloc((size_t)n * POLICY_N_INPUTS * sizeof(float));
    uint8_t *ref = malloc((size_t)n), *act = malloc((size_t)n);
    const long n_batches = (n + batch - 1) / batch;
    double *t_single = malloc((size_t)(passes * n_batches) * sizeof(double));
    double *t_batch = malloc((size_t)(passes * n_batches) * sizeof(double));
    if (!obs_f32 || !ref || !act || !t_single || !t_batch) {
        fprintf(stderr, "policy_bench: out of memory for n=%ld passes=%ld\n", n, passes);
        return 2;
    }
#if POLICY_KIND_GENERIC
    static const float in_scale[POLICY_N_INPUTS] = POLICY_IN_SCALE_INIT; /* raw -> x: center + raw / 2^p */
    static const float in_center[POLICY_N_INPUTS] = POLICY_IN_CENTER_INIT;
    for (long i = 0; i < n * POLICY_N_INPUTS; i++) {
        obs_f32[i] = in_center[i % POLICY_N_INPUTS] + (float)obs_raw[i] / in_scale[i % POLICY_N_INPUTS];
    }
#else
    for (long i = 0; i < n * POLICY_N_INPUTS; i++) {
        obs_f32[i] = (POLICY_HAS_PHI && i % POLICY_N_INPUTS == POLICY_PHI_INDEX)
                         ? (float)obs_raw[i] / (float)POLICY_PHI_RAW_PER_DEG : (float)obs_raw[i];
    }
#endif

    /* Reference path: policy_forward_* row by row. */
    unsigned long sanitized = 0;
    for (long r = 0; r < n; r++) {
        policy_out_t out[POLICY_N_OUTPUTS];
        const policy_status_t st = f32 ? policy_forward_f32(obs_f32 + r * POLICY_N_INPUTS, &ref[r], out)
                                       : policy_forward_raw(obs_raw + r * POLICY_N_INPUTS, &ref[r], out);
        if (st != POLICY_OK && st != POLICY_OK_SANITIZED) {
            fprintf(stderr, "policy_bench: row %ld: %s\n", r, policy_status_str(st));
            return 1;
        }
        sanitized += st == POLICY_OK_SANITIZED;
    }

    long bad_row = -1;
    const char *bad_entry = "";
    for (int entry = 0; entry < 2; entry++) { /* 0 single, 1 batch */
        double *t = entry ? t_batch : t_single;
        for (long p = -1; p < passes; p++) { /* p == -1: warm-up, not recorded */
            memset(act, 0xFF, (size_t)n);
            for (long b = 0; b < n_batches; b++) {
                const long r0 = b * batch, r1 = r0 + batch < n ? r0 + batch : n;
                const double t0 = bench_now_ns();
                if (entry == 0) {
                    for (long r = r0; r < r1; r++) {
                        if (f32) {
                            (void)policy_decide_f32(obs_f32 + r * POLICY_N_INPUTS, &act[r]);
                        } else {
                            (void)policy_decide_raw(obs_raw + r * POLICY_N_INPUTS, &act[r]);
                        }
                    }
                } else if (f32) {
                    (void)policy_decide_f32_batch(obs_f32 + r0 * POLICY_N_INPUTS, (size_t)(r1 - r0), act + r0);
                } else {
                    (void)policy_decide_raw_batch(obs_raw + r0 * POLICY_N_INPUTS, (size_t)(r1 - r0), act + r0);
                }
                const double dt = bench_now_ns() - t0;
                if (p >= 0) {
                    t[p * n_batches + b] = dt / (double)(r1 - r0);
                }
            }
            for (long r = 0; r < n && bad_row < 0; r++) {
                if (act[r] != ref[r]) {
                    bad_row = r;
                    bad_entry = entry ? "batch" : "single";
                }
            }
        }
    }

    unsigned long long checksum = 0;
    unsigned long counts[POLICY_N_OUTPUTS] = {0};
    for (long r = 0; r < n; r++) {
        checksum += (unsigned long long)(r + 1) * ref[r];
        counts[ref[r] < POLICY_N_OUTPUTS ? ref[r] : 0]++;
    }
    const bench_stats_t ss = stats_of(t_single, (size_t)(passes * n_batches));
    const bench_stats_t sb = stats_of(t_batch, (size_t)(passes * n_batches));
    const int ok_ref = bad_row < 0, ok_sum = !have_expect || checksum == expect;
    const int ok = ok_ref && ok_sum;
    const char *entry = f32 ? "policy_decide_f32" : "policy_decide_raw";

    if (json) {
        printf("{\"bench\": \"policy\", \"entry\": \"%s\", \"dtype\": \"%s\", \"rounding\": \"%s\", "
               "\"model_sha256\": \"%s\", \"inputs\": \"%s\", \"n_obs\": %ld, \"passes\": %ld, \"batch\": %ld, "
               "\"samples\": %ld, \"ns_per_decision_median\": %.2f, \"ns_per_decision_p99\": %.2f, "
               "\"ns_per_decision_mean\": %.2f, \"ns_per_decision_best\": %.2f, \"decisions_per_s\": %.0f, "
               "\"batch_ns_per_decision_median\": %.2f, \"batch_ns_per_decision_p99\": %.2f, "
               "\"batch_decisions_per_s\": %.0f, \"checksum\": %llu, \"sanitized_rows\": %lu, "
               "\"actions\": [",
               entry, POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME, POLICY_MODEL_SHA256, obs_path ? "file" : "seed", n,
               passes, batch, passes * n_batches, ss.median, ss.p99, ss.mean, ss.best, 1e9 / ss.median, sb.median,
               sb.p99, 1e9 / sb.median, checksum, sanitized);
        for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
            printf("%s%lu", o ? ", " : "", counts[o]);
        }
        printf("], \"match_reference\": %s, \"checksum_expected\": ", ok_ref ? "true" : "false");
        if (have_expect) {
            printf("%llu", expect);
        } else {
            printf("null");
        }
        printf(", \"ok\": %s, \"weight_bytes\": %d, \"scratch_bytes\": %d, \"simd_path\": \"%s\", "
               "\"simd_env\": \"%s\", \"cpu\": \"%s\"}\n",
               ok ? "true" : "false", POLICY_WEIGHT_BYTES, POLICY_SCRATCH_BYTES, simd_path,
               env_simd && !strchr(env_simd, '"') && !strchr(env_simd, '\\') ? env_simd : "", cpu);
    } else {
        printf("policy_bench: dtype %s, rounding %s, model %.12s, %s\n", POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME,
               POLICY_MODEL_SHA256, f32 ? "float entries (px, deg)" : "raw entries (px, cdeg)");
        printf("  cpu           %s; SIMD path %s", cpu, simd_path);
        if (env_simd) {
            printf(" (POLICY_SIMD=%s)", env_simd);
        }
        printf("\n");
        printf("  observations  %ld (%s), %ld passes x %ld batches of <= %ld rows, 1 warm-up pass\n", n,
               obs_path ? obs_path : "fixed seed", passes, n_batches, batch);
        printf("  %-28s %10s %10s %10s %10s %12s\n", "entry", "median ns", "p99 ns", "mean ns", "best ns",
               "decisions/s");
        printf("  %-28s %10.1f %10.1f %10.1f %10.1f %12.0f\n", entry, ss.median, ss.p99, ss.mean, ss.best,
               1e9 / ss.median);
        printf("  %-28s %10.1f %10.1f %10.1f %10.1f %12.0f\n", f32 ? "policy_decide_f32_batch" : "policy_decide_raw_batch",
               sb.median, sb.p99, sb.mean, sb.best, 1e9 / sb.median);
        printf("  actions       ");
        for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
            printf("%s%d:%lu", o ? " " : "", o, counts[o]);
        }
        printf("  (%lu rows sanitized)\n", sanitized);
        printf("  reference     %s\n", ok_ref ? "OK (single and batch == policy_forward_* on every row, every pass)"
                                              : "NOT OK");
        if (have_expect) {
            printf("  checksum      %llu, expected %llu: %s\n", checksum, expect, ok_sum ? "OK" : "NOT OK");
        }
        printf("  footprint     %d B constants, %d B scratch\n", POLICY_WEIGHT_BYTES, POLICY_SCRATCH_BYTES);
        printf("BENCH entry=%s dtype=%s rounding=%s simd=%s n=%ld ns_per_decision=%.1f p99=%.1f "
               "batch_ns_per_decision=%.1f decisions_per_s=%.0f checksum=%llu ok=%d\n",
               entry, POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME, simd_path, n, ss.median, ss.p99, sb.median,
               1e9 / ss.median, checksum, ok);
    }
    if (!ok_ref) {
        fprintf(stderr, "policy_bench: NOT OK: %s entry row %ld gave a different action than policy_forward_%s "
                        "(obs row %ld); run `make test` (tests/test_firmware.py)\n",
                bad_entry, bad_row, f32 ? "f32" : "raw", bad_row);
    }
    if (!ok_sum) {
        fprintf(stderr, "policy_bench: NOT OK: checksum %llu != expected %llu: the C decided differently from the "
                        "reference that computed the expectation (run `make test-parity`)\n",
                checksum, expect);
    }
    free(obs_raw);
    free(obs_f32);
    free(ref);
    free(act);
    free(t_single);
    free(t_batch);
    return ok ? 0 : 1;
}
