/*
 * policy_eval.c - host tool: CSV rows of observations on stdin -> one line per row on stdout:
 *   action,out_0,...,out_{n-1},status
 * (out: the last layer's raw outputs: int32 accumulators in integer builds, float logits in
 * the float32 build, printed with 9 significant digits; status: "ok", or "sanitized" when the C
 * returned POLICY_OK_SANITIZED: an input was outside the domain (NaN, Inf, range < 0 or > d_max,
 * a memory entry not 0/1) and was mapped as firmware_c/README.md documents).
 *
 * Input rows: exactly POLICY_N_INPUTS numbers: d1..dN[,phi][,goal_dist] of the sensor layout (+ for a short-memory build the
 * 3 x POLICY_N_PREV one-hots 0/1 of the previous actions; a generic build: its x_0..x_{n-1}), or one more column, the dataset label,
 * which must be a number and is ignored. Every cell is one number and nothing else (spaces and tabs
 * around it allowed); nan, inf, infinity (any case, signed) are numbers. Lines end in LF, CRLF or
 * CR and may be of any length; blank lines are skipped; a NUL byte is refused. The first non-blank
 * line is a header (skipped) only when none of its cells is a number, e.g. the dataset header.
 *   default  floats in px and degrees  -> policy_forward_f32
 *   --raw    integers in px and centidegrees -> policy_forward_raw
 * Every rejection names the line and the column: "policy_eval: stdin:LINE: column COL: ...".
 * Before it reads, the tool checks its export set's manifest (policy_manifest.h).
 * Exit status: 0 ok, 1 bad input line, 2 usage, 3 the set does not check (the message says why).
 *
 * Built with -DPOLICY_EVAL_NO_MAIN, the file provides only the line reader and the parser (read_line,
 * policy_eval_parse_line):
 * firmware_c/fuzz/fuzz_eval_parser.c fuzzes it.
 */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "policy.h"
#include "policy_manifest.h"

/* one parsed row */
typedef struct {
    float obs[POLICY_N_INPUTS];
    int16_t raw[POLICY_N_INPUTS];
} policy_eval_row_t;

enum { EVAL_ROW = 0, EVAL_HEADER = 1, EVAL_BLANK = 2, EVAL_BAD = -1 };

static int eval_is_space(char c) { return c == ' ' || c == '\t'; }

/* s[0..n) one cell (no comma, no NUL): 1 when it is exactly one number (float, or with raw an int16) */
static int eval_cell(char *s, size_t n, int raw_mode, float *f, int16_t *r, const char **why)
{
    char *end;
    char save;
    while (n > 0 && eval_is_space(*s)) {
        s++;
        n--;
    }
    while (n > 0 && eval_is_space(s[n - 1])) {
        n--;
    }
    if (n == 0) {
        *why = "empty cell";
        return 0;
    }
    save = s[n];
    s[n] = '\0'; /* the caller's buffer: the byte after the cell is a comma, a space or the NUL it owns */
    errno = 0;
    if (raw_mode) {
        const long v = strtol(s, &end, 10);
        if (end != s + n) {
            *why = "not an integer";
        } else if (errno == ERANGE || v < INT16_MIN || v > INT16_MAX) {
            *why = "outside the 16-bit range -32768..32767";
            end = s;
        } else {
            *r = (int16_t)v;
        }
    } else {
        *f = strtof(s, &end); /* out of float range: +-inf or 0 (ERANGE), which the C sanitizes/uses */
        if (end != s + n) {
            *why = "not a number";
        }
    }
    s[n] = save;
    return end == s + n;
}

/*
 * Parse one line s[0..n) (its line end removed; it may hold NUL bytes; the buffer needs one writable
 * byte at s[n]). first: it is the first non-blank line, which may be a header.
 * Returns EVAL_ROW (row filled), EVAL_HEADER, EVAL_BLANK, or EVAL_BAD with *col (1-based) and *why set.
 */
static int policy_eval_parse_line(char *s, size_t n, int raw_mode, int first, policy_eval_row_t *row,
                                  int *col, const char **why)
{
    size_t i, start = 0;
    int c = 0, numeric = 0, bad_col = 0;
    const char *bad_why = NULL;
    for (i = 0; i < n && eval_is_space(s[i]); ++i) {
    }
    if (i == n) {
        return EVAL_BLANK;
    }
    for (i = 0; i < n; ++i) {
        if (s[i] == '\0') {
            int k = 1;
            size_t j;
            for (j = 0; j < i; ++j) {
                k += s[j] == ',';
            }
            *col = k;
            *why = "NUL byte";
            return EVAL_BAD;
        }
    }
    s[n] = '\0';
    for (i = 0; i <= n; ++i) {
        if (i == n || s[i] == ',') {
            float f = 0.0f;
            int16_t r = 0;
            const char *w = NULL;
            const int ok = eval_cell(s + start, i - start, raw_mode && c < POLICY_N_INPUTS, &f, &r, &w);
            if (ok) {
                numeric = 1;
                if (c < POLICY_N_INPUTS) {
                    row->obs[c] = f;
                    row->raw[c] = r;
                }
            } else if (!bad_col) {
                bad_col = c + 1;
                bad_why = w;
            }
            c++;
            start = i + 1;
        }
    }
    if (first && !numeric) {
        return EVAL_HEADER;
    }
    if (c != POLICY_N_INPUTS && c != POLICY_N_INPUTS + 1) {
        *col = c < POLICY_N_INPUTS ? c : POLICY_N_INPUTS + 2;
        *why = c < POLICY_N_INPUTS ? "too few columns" : "too many columns";
        return EVAL_BAD;
    }
    if (bad_col) {
        *col = bad_col;
        *why = bad_why;
        return EVAL_BAD;
    }
    return EVAL_ROW;
}

/* the next line of f into *buf (grown as needed), its line end (LF, CRLF, CR) removed; -1 at EOF */
static long read_line(FILE *f, char **buf, size_t *cap)
{
    size_t n = 0;
    int ch;
    int any = 0;
    while ((ch = getc(f)) != EOF) {
        any = 1;
        if (ch == '\n') {
            break;
        }
        if (ch == '\r') {
            const int nx = getc(f);
            if (nx != '\n' && nx != EOF) {
                ungetc(nx, f);
            }
            break;
        }
        if (n + 2 > *cap) {
            const size_t nc = *cap ? *cap * 2 : 256;
            char *nb = (char *)realloc(*buf, nc);
            if (!nb) {
                fprintf(stderr, "policy_eval: out of memory for a line of %zu bytes\n", n);
                exit(1);
            }
            *buf = nb;
            *cap = nc;
        }
        (*buf)[n++] = (char)ch;
    }
    if (!any) {
        return -1;
    }
    if (*cap < n + 1) {
        char *nb = (char *)realloc(*buf, n + 1);
        if (!nb) {
            exit(1);
        }
        *buf = nb;
        *cap = n + 1;
    }
    return (long)n;
}

#ifndef POLICY_EVAL_NO_MAIN
#if !POLICY_KIND_GENERIC && POLICY_HAS_PHI
#define POLICY_EVAL_PHI ",phi"
#else
#define POLICY_EVAL_PHI ""
#endif
#if !POLICY_KIND_GENERIC && POLICY_HAS_GOAL_DIST
#define POLICY_EVAL_GOAL ",goal_dist"
#else
#define POLICY_EVAL_GOAL ""
#endif
static void usage(FILE *f)
{
    fprintf(f, "usage: policy_eval [--raw] < rows.csv\n"
#if POLICY_KIND_GENERIC
               "  reads rows x_0..x_%d%s[,label] (the generic contract's inputs; --raw: raw units x * 2^p as\n"
               "  integers, POLICY_IN_SCALE_INIT):\n"
#else
               "  reads rows d1..d%d" POLICY_EVAL_PHI POLICY_EVAL_GOAL "%s[,label] (px, degrees; --raw: px, centidegrees as\n"
               "  integers):\n"
#endif
               "  exactly %d or %d columns, one number each (nan/inf allowed: sanitized); LF, CRLF or CR\n"
               "  line ends; a first line with no number in it is a header\n"
               "  writes per row: action,out_0,...,out_%d,status (the last layer's raw outputs; status ok\n"
               "  or sanitized)\n"
               "  checks its export's policy_manifest.sha256 first (exit 3 if the set does not check)\n"
               "  build: dtype %s, rounding %s, %d inputs (%d previous actions), model sha256 %s\n",
#if POLICY_KIND_GENERIC
            POLICY_N_INPUTS - 1,
#else
            POLICY_N_RANGES,
#endif
            POLICY_N_PREV > 0 ? ",<3 x n_prev one-hots 0/1>" : "", POLICY_N_INPUTS, POLICY_N_INPUTS + 1,
            POLICY_N_OUTPUTS - 1, POLICY_DTYPE_NAME, POLICY_ROUNDING_NAME, POLICY_N_INPUTS, POLICY_N_PREV,
            POLICY_MODEL_SHA256);
}

int main(int argc, char **argv)
{
    int raw_mode = 0, seen_first = 0;
    char *line = NULL;
    size_t cap = 0;
    long n, lineno = 0;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--raw") == 0) {
            raw_mode = 1;
        } else if (strcmp(argv[i], "--help") == 0 || strcmp(argv[i], "-h") == 0) {
            usage(stdout);
            return 0;
        } else {
            fprintf(stderr, "policy_eval: unknown argument %s\n", argv[i]);
            usage(stderr);
            return 2;
        }
    }
    if (policy_manifest_check("policy_eval", argv[0]) != 0) {
        return 3;
    }
    while ((n = read_line(stdin, &line, &cap)) >= 0) {
        policy_eval_row_t row;
        int col = 0;
        const char *why = "";
        int kind;
        lineno++;
        kind = policy_eval_parse_line(line, (size_t)n, raw_mode, !seen_first, &row, &col, &why);
        if (kind == EVAL_BLANK) {
            continue;
        }
        seen_first = 1;
        if (kind == EVAL_HEADER) {
            continue;
        }
        if (kind == EVAL_BAD) {
            fprintf(stderr, "policy_eval: stdin:%ld: column %d: %s (expected %d columns%s, one %s each)\n", lineno,
                    col, why, POLICY_N_INPUTS, ", or one more: the label", raw_mode ? "16-bit integer" : "number");
            free(line);
            return 1;
        }
        uint8_t action = 0;
        policy_out_t out[POLICY_N_OUTPUTS];
        const policy_status_t st = raw_mode ? policy_forward_raw(row.raw, &action, out)
                                            : policy_forward_f32(row.obs, &action, out);
        if (st != POLICY_OK && st != POLICY_OK_SANITIZED) {
            fprintf(stderr, "policy_eval: stdin:%ld: %s\n", lineno, policy_status_str(st));
            free(line);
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
        printf(",%s\n", st == POLICY_OK_SANITIZED ? "sanitized" : "ok");
    }
    free(line);
    if (ferror(stdin)) {
        fprintf(stderr, "policy_eval: stdin: read error after line %ld\n", lineno);
        return 1;
    }
    return 0;
}
#endif
