/*
 * policy_eval.c - host tool: CSV rows of observations on stdin -> one line per row on stdout:
 *   action,out_0,...,out_{n-1}
 * (out: the last layer's raw outputs: int32 accumulators in integer builds, float logits in
 * the float32 build, printed with 9 significant digits).
 *
 * Input rows: POLICY_N_INPUTS numbers d1..d17,phi (+ for a short-memory build the 3 x POLICY_N_PREV
 * one-hots 0/1 of the previous actions); one more column, the dataset label, is ignored; a first
 * line that does not start with a number, e.g. the dataset header, is skipped.
 *   default  floats in px and degrees  -> policy_forward_f32
 *   --raw    integers in px and centidegrees -> policy_forward_raw
 * Exit status: 0 ok, 1 bad input line (the message names the line), 2 usage.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "policy.h"

static void usage(FILE *f)
{
    fprintf(f, "usage: policy_eval [--raw] < rows.csv\n"
               "  reads rows d1..d17,phi%s[,label] (px, degrees; --raw: px, centidegrees as integers)\n"
               "  writes per row: action,out_0,...,out_%d (the last layer's raw outputs)\n"
               "  build: dtype %s, rounding %s, %d inputs (%d previous actions), model sha256 %s\n",
            POLICY_N_PREV > 0 ? ",<3 x n_prev one-hots 0/1>" : "", POLICY_N_OUTPUTS - 1, POLICY_DTYPE_NAME,
            POLICY_ROUNDING_NAME, POLICY_N_INPUTS, POLICY_N_PREV, POLICY_MODEL_SHA256);
}

int main(int argc, char **argv)
{
    int raw_mode = 0;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--raw") == 0) {
            raw_mode = 1;
        } else if (strcmp(argv[i], "--help") == 0 || strcmp(argv[i], "-h") == 0) {
            usage(stdout);
            return 0;
        } else {
            usage(stderr);
            return 2;
        }
    }
    char line[4096];
    long lineno = 0;
    while (fgets(line, sizeof line, stdin)) {
        lineno++;
        char *p = line;
        while (*p == ' ' || *p == '\t') {
            p++;
        }
        if (*p == '\n' || *p == '\r' || *p == '\0') {
            continue;
        }
        if (lineno == 1 && !(*p == '-' || *p == '+' || *p == '.' || (*p >= '0' && *p <= '9'))) {
            continue; /* header */
        }
        float obs[POLICY_N_INPUTS];
        int16_t raw[POLICY_N_INPUTS];
        for (int i = 0; i < POLICY_N_INPUTS; i++) {
            char *end;
            if (raw_mode) {
                long v = strtol(p, &end, 10);
                if (v < INT16_MIN || v > INT16_MAX) {
                    end = p;
                }
                raw[i] = (int16_t)v;
            } else {
                obs[i] = strtof(p, &end);
            }
            if (end == p) {
                fprintf(stderr, "policy_eval: stdin:%ld: column %d is not a %s\n", lineno, i + 1,
                        raw_mode ? "16-bit integer" : "number");
                return 1;
            }
            p = end;
            while (*p == ' ' || *p == '\t') {
                p++;
            }
            if (i < POLICY_N_INPUTS - 1) {
                if (*p != ',') {
                    fprintf(stderr, "policy_eval: stdin:%ld: expected %d columns\n", lineno, POLICY_N_INPUTS);
                    return 1;
                }
                p++;
            }
        }
        uint8_t action = 0;
        policy_out_t out[POLICY_N_OUTPUTS];
        const policy_status_t st = raw_mode ? policy_forward_raw(raw, &action, out)
                                            : policy_forward_f32(obs, &action, out);
        if (st != POLICY_OK && st != POLICY_OK_SANITIZED) {
            fprintf(stderr, "policy_eval: stdin:%ld: %s\n", lineno, policy_status_str(st));
            return 1;
        }
        printf("%u", (unsigned)action);
        for (int o = 0; o < POLICY_N_OUTPUTS; o++) {
#if POLICY_DTYPE_FLOAT32
            printf(",%.9g", (double)out[o]);
#else
            printf(",%ld", (long)out[o]);
#endif
        }
        putchar('\n');
    }
    return 0;
}
