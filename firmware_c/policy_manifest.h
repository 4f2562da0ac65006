/* policy_manifest.h: host tools only (stdio): check the export set a tool belongs to before it runs.
 *
 * An export (export/build.py) installs one set: policy_weights.h, policy_model.json, libpolicy.so,
 * policy_eval, the drop-in library files (src/..., examples/..., export/dropin.py) and
 * policy_manifest.sha256, the sha256 of each in `sha256sum` format ("<64 hex>  <name>" per line, a
 * name or a path relative to the set), written last. policy_manifest_check() reads the manifest of the
 * tool's set folder, re-hashes every file it lists, and checks that the tool was compiled from the
 * set's very policy_weights.h. Any difference: a message naming the file and both hashes, and a
 * non-zero return (the tool exits 3).
 *
 * Compile-time inputs (export/build.py compile_c and the Makefile pass them):
 *   POLICY_HEADER_SHA256  "<64 hex>", the sha256 of the policy_weights.h compiled in. Without it the
 *                         check is compiled out (a tool built by hand from a bare header).
 *   POLICY_SET_DIR        "<folder>" of the set, for a tool built outside it (./policy_eval,
 *                         build/bench/policy_bench_<dtype>); default: the folder of argv[0] (the
 *                         policy_eval inside the set).
 * SHA-256 as FIPS 180-4 specifies it (the round constants are its cube-root fractions). C99, no heap. */
#ifndef POLICY_MANIFEST_H
#define POLICY_MANIFEST_H

#include <stdint.h>
#include <stdio.h>
#include <string.h>

#define POLICY_MANIFEST_NAME "policy_manifest.sha256"
#define POLICY_MANIFEST_PATH_MAX 4096

typedef struct {
    uint32_t h[8];
    uint64_t n_bytes;
    uint8_t block[64];
    size_t fill;
} policy_sha256_t;

static inline uint32_t policy_sha256_rotr(uint32_t x, unsigned n) { return (x >> n) | (x << (32u - n)); }

static inline void policy_sha256_block(policy_sha256_t *s, const uint8_t *b)
{
    static const uint32_t k[64] = {
        0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u, 0xab1c5ed5u,
        0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu, 0x9bdc06a7u, 0xc19bf174u,
        0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu, 0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau,
        0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u, 0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u,
        0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu, 0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u,
        0xa2bfe8a1u, 0xa81a664bu, 0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u,
        0x19a4c116u, 0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
        0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u, 0xc67178f2u};
    uint32_t w[64], v[8];
    unsigned t;
    for (t = 0; t < 16u; ++t) {
        w[t] = (uint32_t)b[4 * t] << 24 | (uint32_t)b[4 * t + 1] << 16 | (uint32_t)b[4 * t + 2] << 8 | b[4 * t + 3];
    }
    for (t = 16; t < 64u; ++t) {
        const uint32_t s0 = policy_sha256_rotr(w[t - 15], 7) ^ policy_sha256_rotr(w[t - 15], 18) ^ (w[t - 15] >> 3);
        const uint32_t s1 = policy_sha256_rotr(w[t - 2], 17) ^ policy_sha256_rotr(w[t - 2], 19) ^ (w[t - 2] >> 10);
        w[t] = w[t - 16] + s0 + w[t - 7] + s1;
    }
    memcpy(v, s->h, sizeof v);
    for (t = 0; t < 64u; ++t) {
        const uint32_t e = v[4], a = v[0];
        const uint32_t t1 = v[7] + (policy_sha256_rotr(e, 6) ^ policy_sha256_rotr(e, 11) ^ policy_sha256_rotr(e, 25)) +
                            ((e & v[5]) ^ (~e & v[6])) + k[t] + w[t];
        const uint32_t t2 = (policy_sha256_rotr(a, 2) ^ policy_sha256_rotr(a, 13) ^ policy_sha256_rotr(a, 22)) +
                            ((a & v[1]) ^ (a & v[2]) ^ (v[1] & v[2]));
        memmove(v + 1, v, 7 * sizeof v[0]);
        v[4] += t1;
        v[0] = t1 + t2;
    }
    for (t = 0; t < 8u; ++t) {
        s->h[t] += v[t];
    }
}

static inline void policy_sha256_init(policy_sha256_t *s)
{
    static const uint32_t h0[8] = {0x6a09e667u, 0xbb67ae85u, 0x3c6ef372u, 0xa54ff53au,
                                   0x510e527fu, 0x9b05688cu, 0x1f83d9abu, 0x5be0cd19u};
    memcpy(s->h, h0, sizeof h0);
    s->n_bytes = 0;
    s->fill = 0;
}

static inline void policy_sha256_update(policy_sha256_t *s, const uint8_t *p, size_t n)
{
    s->n_bytes += n;
    while (n > 0) {
        const size_t take = (64u - s->fill) < n ? (64u - s->fill) : n;
        memcpy(s->block + s->fill, p, take);
        s->fill += take;
        p += take;
        n -= take;
        if (s->fill == 64u) {
            policy_sha256_block(s, s->block);
            s->fill = 0;
        }
    }
}

/* hex: 65 bytes (64 digits + NUL) */
static inline void policy_sha256_hex(policy_sha256_t *s, char hex[65])
{
    const uint64_t bits = s->n_bytes * 8u;
    uint8_t pad[72] = {0x80};
    const size_t npad = (s->fill < 56u ? 56u : 120u) - s->fill;
    uint8_t len[8];
    unsigned i;
    for (i = 0; i < 8u; ++i) {
        len[i] = (uint8_t)(bits >> (56u - 8u * i));
    }
    policy_sha256_update(s, pad, npad);
    policy_sha256_update(s, len, 8);
    for (i = 0; i < 32u; ++i) {
        static const char digits[] = "0123456789abcdef";
        const uint8_t byte = (uint8_t)(s->h[i / 4] >> (24u - 8u * (i % 4)));
        hex[2 * i] = digits[byte >> 4];
        hex[2 * i + 1] = digits[byte & 15u];
    }
    hex[64] = '\0';
}

/* sha256 of a file as hex; 0 ok, -1 unreadable */
static inline int policy_sha256_file(const char *path, char hex[65])
{
    uint8_t buf[8192];
    size_t n;
    policy_sha256_t s;
    FILE *f = fopen(path, "rb");
    if (!f) {
        return -1;
    }
    policy_sha256_init(&s);
    while ((n = fread(buf, 1, sizeof buf, f)) > 0) {
        policy_sha256_update(&s, buf, n);
    }
    n = (size_t)ferror(f);
    fclose(f);
    if (n) {
        return -1;
    }
    policy_sha256_hex(&s, hex);
    return 0;
}

#ifdef POLICY_HEADER_SHA256
/* A manifest name: a file name, or a relative path of them ("src/policy.c"): [A-Za-z0-9_.-] parts
 * joined by single '/', none of them "." or "..", no leading or trailing '/'. */
static inline int policy_manifest_name_ok(const char *name)
{
    const char *part = name;
    for (;; ++name) {
        const char c = *name;
        if (c == '/' || c == '\0') {
            const size_t n = (size_t)(name - part);
            if (n == 0 || (n == 1 && part[0] == '.') || (n == 2 && part[0] == '.' && part[1] == '.')) {
                return 0;
            }
            if (c == '\0') {
                return 1;
            }
            part = name + 1;
        } else if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' ||
                     c == '.' || c == '-')) {
            return 0;
        }
    }
}

static inline int policy_manifest_join(char *out, const char *dir, const char *name)
{
    const int n = snprintf(out, POLICY_MANIFEST_PATH_MAX, "%s/%s", dir, name);
    return n > 0 && n < POLICY_MANIFEST_PATH_MAX;
}
#endif

/* 0 when the tool's set checks (or the check is compiled out), else a message on stderr and 3. */
static inline int policy_manifest_check(const char *tool, const char *argv0)
{
#ifndef POLICY_HEADER_SHA256
    (void)tool;
    (void)argv0;
    return 0;
#else
    char dir[POLICY_MANIFEST_PATH_MAX], path[POLICY_MANIFEST_PATH_MAX], line[512], hex[65];
    int header_listed = 0;
    long lineno = 0;
    FILE *f;
#ifdef POLICY_SET_DIR
    (void)argv0;
    if (strlen(POLICY_SET_DIR) >= sizeof dir) {
        fprintf(stderr, "%s: POLICY_SET_DIR too long\n", tool);
        return 3;
    }
    strcpy(dir, POLICY_SET_DIR);
#else
    {
        const char *slash = argv0 ? strrchr(argv0, '/') : NULL;
        const size_t n = slash ? (size_t)(slash - argv0) : 0;
        if (!slash || n >= sizeof dir) {
            fprintf(stderr, "%s: run it by its path (e.g. build/firmware/int8/policy_eval): it checks the "
                            "manifest of the folder it lies in\n", tool);
            return 3;
        }
        memcpy(dir, argv0, n);
        dir[n] = '\0';
        if (n == 0) {
            strcpy(dir, "/");
        }
    }
#endif
    if (!policy_manifest_join(path, dir, POLICY_MANIFEST_NAME) || !(f = fopen(path, "r"))) {
        fprintf(stderr, "%s: %s/" POLICY_MANIFEST_NAME ": missing: not a complete export (interrupted, or made "
                        "before manifests): rerun `make export`\n", tool, dir);
        return 3;
    }
    while (fgets(line, sizeof line, f)) {
        char *name = line + 66;
        size_t len = strlen(line);
        lineno++;
        while (len > 0 && (line[len - 1] == '\n' || line[len - 1] == '\r')) {
            line[--len] = '\0';
        }
        if (len < 67 || strspn(line, "0123456789abcdef") != 64 || line[64] != ' ' ||
            (line[65] != ' ' && line[65] != '*') || !policy_manifest_name_ok(name)) {
            fprintf(stderr, "%s: %s/" POLICY_MANIFEST_NAME ":%ld: not `<sha256>  <file name>`\n", tool, dir, lineno);
            fclose(f);
            return 3;
        }
        if (!policy_manifest_join(path, dir, name) || policy_sha256_file(path, hex) != 0) {
            fprintf(stderr, "%s: %s: missing or unreadable, the manifest lists it: the set is incomplete; "
                            "rerun `make export`\n", tool, path);
            fclose(f);
            return 3;
        }
        if (strncmp(hex, line, 64) != 0) {
            fprintf(stderr, "%s: %s: sha256 %.16s..., the manifest says %.16s...: the file changed after the "
                            "export; rerun `make export`\n", tool, path, hex, line);
            fclose(f);
            return 3;
        }
        if (strcmp(name, "policy_weights.h") == 0) {
            header_listed = 1;
            if (strncmp(line, POLICY_HEADER_SHA256, 64) != 0) {
                fprintf(stderr, "%s: built from a policy_weights.h with sha256 %.16s..., the set in %s has "
                                "%.16s...: rebuild the tool (make %s, or make export)\n",
                        tool, POLICY_HEADER_SHA256, dir, line, tool);
                fclose(f);
                return 3;
            }
        }
    }
    fclose(f);
    if (!header_listed) {
        fprintf(stderr, "%s: %s/" POLICY_MANIFEST_NAME " does not list policy_weights.h: rerun `make export`\n",
                tool, dir);
        return 3;
    }
    return 0;
#endif
}

#endif
