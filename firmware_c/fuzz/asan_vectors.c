/*
 * asan_vectors.c - the C under AddressSanitizer + UndefinedBehaviorSanitizer on vectors whose
 * expected outputs the numpy emulator wrote (firmware_c/fuzz/asan_check.py; `make asan`).
 *
 *   asan_vectors VECTORS.txt    -> one line per entry kind: "OK" / "NOT OK" with the count, the
 *                                  max |difference| and the first mismatch; exit 0 iff all OK
 *
 * VECTORS.txt, one vector per line (integers decimal; floats as the hex of their IEEE bits):
 *   R obs_i16[18] status action out[N_OUT]             policy_forward_raw (+ batch of all R rows)
 *   F obs_f32bits[18] status action out[N_OUT]          policy_forward_f32
 *   S obs_i16[18] state status action new_state probs_q16[N_OUT]   policy_sample_raw
 * out: int32 in integer builds (tolerance 0), float32 bits in the float32 build (tolerance
 * FLOAT_TOL absolute + relative, written next to it; the action is then compared only where the
 * reference's top-two margin exceeds twice the tolerance).
 * Lines starting with '#' are comments. Built with the project's strict warnings and
 * -fsanitize=address,undefined -fno-sanitize-recover=all: any sanitizer report aborts the run.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "policy.h"

#define FLOAT_TOL 1e-4 /* |c - emulator| <= FLOAT_TOL * (1 + |emulator|): float32 sum order differs */
#define MAX_ROWS 200000

typedef struct tally {
    const char *name;
    long n;
    long bad;
    double max_diff;
    char first[600];
} tally_t;

static int parse_long(char **p, long *v)
{
    char *end;
    *v = strtol(*p, &end, 0);
    if (end == *p) {
        return 0;
    }
    *p = end;
    return 1;
}

static int parse_ulong(char **p, unsigned long *v)
{
    char *end;
    *v = strtoul(*p, &end, 0);
    if (end == *p) {
        return 0;
    }
    *p = end;
    return 1;
}

static float bits_f32(unsigned long u)
{
    const uint32_t b = (uint32_t)u;
    float f;
    memcpy(&f, &b, sizeof f);
    return f;
}

static void note(tally_t *t, long lineno, double diff, int ok, const char *fmt_exp, const char *fmt_act)
{
    t->n++;
    if (diff > t->max_diff) {
        t->max_diff = diff;
    }
    if (!ok) {
        if (t->bad == 0) {
            snprintf(t->first, sizeof t->first, "line %ld: expected %s, actual %s", lineno, fmt_exp, fmt_act);
        }
        t->bad++;
    }
}

static void fmt_out(char *buf, size_t n, long st, long act, const double *out)
{
    int k = snprintf(buf, n, "status %ld action %ld out", st, act);
    for (int o = 0; o < POLICY_N_OUTPUTS && k > 0 && (size_t)k < n; o++) {
        k += snprintf(buf + k, n - (size_t)k, " %.9g", out[o]);
    }
}

/* Compare one call's result with the expected one; returns the max |diff| of the outputs. */
static void compare(tally_t *t, long lineno, long est, long eact, const double *eout, policy_status_t st,
                    uint8_t act, const policy_out_t *out)
{
    double d = 0.0, aout[POLICY_N_OUTPUTS];
    int ok = (long)st == est;
#if POLICY_DTYPE_FLOAT32
    double best = -INFINITY, second = -INFINITY, tol_max = 0.0;
    for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
        const double tol = FLOAT_TOL * (1.0 + fabs(eout[o]));
        const double di = fabs((double)out[o] - eout[o]);
        aout[o] = (double)out[o];
        ok &= di <= tol && !isnan((double)out[o]);
        d = di > d ? di : d;
        tol_max = tol > tol_max ? tol : tol_max;
        if (eout[o] > best) {
            second = best;
            best = eout[o];
        } else if (eout[o] > second) {
            second = eout[o];
        }
    }
    if (best - second > 2.0 * tol_max) {
        ok &= (long)act == eact;
    }
#else
    for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
        const double di = fabs((double)out[o] - eout[o]);
        aout[o] = (double)out[o];
        ok &= di == 0.0;
        d = di > d ? di : d;
    }
    ok &= (long)act == eact;
#endif
    char e[256], a[256];
    fmt_out(e, sizeof e, est, eact, eout);
    fmt_out(a, sizeof a, (long)st, (long)act, aout);
    note(t, lineno, d, ok, e, a);
}

static int report(const tally_t *t)
{
    printf("%-6s %s  (%ld vectors, %ld mismatches, max |diff| %.3g)%s%s\n", t->name, t->bad ? "NOT OK" : "OK", t->n,
           t->bad, t->max_diff, t->bad ? "\n       first: " : "", t->bad ? t->first : "");
    return t->bad == 0;
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s VECTORS.txt (written by firmware_c/fuzz/asan_check.py; run `make asan`)\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "r");
    if (!f) {
        fprintf(stderr, "%s:%d: cannot open %s (run `make asan`, which writes it)\n", __FILE__, __LINE__, argv[1]);
        return 2;
    }
    tally_t traw = {"raw", 0, 0, 0.0, ""}, tf32 = {"f32", 0, 0, 0.0, ""}, tsmp = {"sample", 0, 0, 0.0, ""},
            tbat = {"batch", 0, 0, 0.0, ""};
    /* every R row again through the batch entry, in one call, from an exactly sized heap block */
    int16_t *bobs = malloc(sizeof(int16_t) * POLICY_N_INPUTS * MAX_ROWS);
    long *best = malloc(sizeof(long) * MAX_ROWS);
    double *bout = malloc(sizeof(double) * POLICY_N_OUTPUTS * MAX_ROWS);
    long *blines = malloc(sizeof(long) * MAX_ROWS);
    long *bact = malloc(sizeof(long) * MAX_ROWS);
    size_t nb = 0;
    if (!bobs || !best || !bout || !blines || !bact) {
        fprintf(stderr, "%s:%d: out of memory\n", __FILE__, __LINE__);
        return 2;
    }
    char line[4096];
    long lineno = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        char *p = line + 1;
        const char kind = line[0];
        if (kind == '#' || kind == '\n' || kind == '\0') {
            continue;
        }
        long v, est, eact;
        unsigned long u;
        int16_t obs[POLICY_N_INPUTS];
        float fobs[POLICY_N_INPUTS];
        int ok = 1;
        for (int i = 0; i < POLICY_N_INPUTS; i++) {
            if (kind == 'F') {
                ok &= parse_ulong(&p, &u);
                fobs[i] = bits_f32(u);
            } else {
                ok &= parse_long(&p, &v);
                obs[i] = (int16_t)v;
            }
        }
        unsigned long state = 0, new_state = 0;
        if (kind == 'S') {
            ok &= parse_ulong(&p, &state);
        }
        ok &= parse_long(&p, &est) && parse_long(&p, &eact);
        if (kind == 'S') {
            ok &= parse_ulong(&p, &new_state);
        }
        double eout[POLICY_N_OUTPUTS];
        for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
            if (POLICY_DTYPE_FLOAT32 && kind != 'S') {
                ok &= parse_ulong(&p, &u);
                eout[o] = (double)bits_f32(u);
            } else {
                ok &= parse_long(&p, &v);
                eout[o] = (double)v;
            }
        }
        if (!ok || (kind != 'R' && kind != 'F' && kind != 'S')) {
            fprintf(stderr, "%s:%ld: malformed vector line (kind %c): regenerate it with `make asan`\n", argv[1], lineno, kind);
            return 2;
        }
        policy_out_t out[POLICY_N_OUTPUTS];
        uint8_t act = 0xEE;
        if (kind == 'R') {
            const policy_status_t st = policy_forward_raw(obs, &act, out);
            compare(&traw, lineno, est, eact, eout, st, act, out);
            if (nb < MAX_ROWS) {
                memcpy(bobs + nb * POLICY_N_INPUTS, obs, sizeof obs);
                best[nb] = est;
                bact[nb] = eact;
                blines[nb] = lineno;
                memcpy(bout + nb * POLICY_N_OUTPUTS, eout, sizeof eout);
                nb++;
            }
        } else if (kind == 'F') {
            const policy_status_t st = policy_forward_f32(fobs, &act, out);
            compare(&tf32, lineno, est, eact, eout, st, act, out);
        } else {
            uint32_t s = (uint32_t)state;
            uint32_t probs[POLICY_N_OUTPUTS];
            memset(probs, 0, sizeof probs); /* an error status must leave them untouched (zero) */
            const policy_status_t st = policy_sample_raw(obs, &s, &act, probs);
            double d = 0.0, aout[POLICY_N_OUTPUTS];
            int good = (long)st == est && (long)act == eact && s == (uint32_t)new_state;
            for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
                aout[o] = (double)probs[o];
                const double di = fabs(aout[o] - eout[o]);
                d = di > d ? di : d;
                good &= di == 0.0;
            }
            char e[256], a[256];
            fmt_out(e, sizeof e, est, eact, eout);
            fmt_out(a, sizeof a, (long)st, (long)act, aout);
            note(&tsmp, lineno, d, good, e, a);
        }
    }
    fclose(f);
    if (nb > 0) {
        int16_t *obs = malloc(sizeof(int16_t) * POLICY_N_INPUTS * nb);
        uint8_t *acts = malloc(nb);
        policy_out_t *outs = malloc(sizeof(policy_out_t) * POLICY_N_OUTPUTS * nb);
        if (!obs || !acts || !outs) {
            fprintf(stderr, "%s:%d: out of memory\n", __FILE__, __LINE__);
            return 2;
        }
        memcpy(obs, bobs, sizeof(int16_t) * POLICY_N_INPUTS * nb);
        const policy_status_t st = policy_forward_raw_batch(obs, nb, acts, outs);
        long any = 0;
        for (size_t r = 0; r < nb; r++) {
            any |= best[r];
            compare(&tbat, blines[r], best[r], bact[r], bout + r * POLICY_N_OUTPUTS, (policy_status_t)best[r],
                    acts[r], outs + r * POLICY_N_OUTPUTS);
        }
        if ((long)st != any) {
            tbat.bad++;
            snprintf(tbat.first, sizeof tbat.first, "batch status %d, expected %ld", (int)st, any);
        }
        free(obs);
        free(acts);
        free(outs);
    }
    free(bobs);
    free(best);
    free(bout);
    free(blines);
    free(bact);
    printf("asan_vectors: dtype %s, rounding %s, model %.12s\n", POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME, POLICY_MODEL_SHA256);
    int all = 1;
    all &= report(&traw);
    all &= report(&tbat);
    all &= report(&tf32);
    if (tsmp.n > 0) {
        all &= report(&tsmp);
    }
    if (!all) {
        printf("NOT OK: rerun with `make asan`; compare with `python -m export.check`\n");
    }
    return all ? 0 : 1;
}
