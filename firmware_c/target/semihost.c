/* Minimal ARM semihosting: buffered SYS_WRITE0 output and SYS_EXIT_EXTENDED. See semihost.h. */
#include "semihost.h"

#define SYS_WRITE0 0x04u
#define SYS_EXIT_EXTENDED 0x20u
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u

static uint32_t sh_call(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

/* Harness state, not policy state: the policy itself has no mutable globals. */
static char sh_buf[1024];
static uint32_t sh_len;

void sh_flush(void)
{
    if (sh_len == 0u) {
        return;
    }
    sh_buf[sh_len] = '\0';
    (void)sh_call(SYS_WRITE0, sh_buf);
    sh_len = 0u;
}

void sh_putc(char c)
{
    if (sh_len >= sizeof sh_buf - 1u) {
        sh_flush();
    }
    sh_buf[sh_len++] = c;
}

void sh_puts(const char *s)
{
    while (*s != '\0') {
        sh_putc(*s++);
    }
}

static void put_u64(uint64_t v)
{
    char tmp[21];
    int n = 0;
    do {
        /* 64-bit division comes from libgcc (__aeabi_uldivmod); harness only, never timed. */
        uint64_t q = v / 10u;
        tmp[n++] = (char)('0' + (int)(v - q * 10u));
        v = q;
    } while (v != 0u);
    while (n > 0) {
        sh_putc(tmp[--n]);
    }
}

void sh_put_u32(uint32_t v) { put_u64(v); }

void sh_put_i32(int32_t v) { sh_put_i64(v); }

void sh_put_i64(int64_t v)
{
    if (v < 0) {
        sh_putc('-');
        put_u64((uint64_t)0 - (uint64_t)v);
    } else {
        put_u64((uint64_t)v);
    }
}

void sh_put_hex32(uint32_t v)
{
    static const char digits[] = "0123456789abcdef";
    for (int sh = 28; sh >= 0; sh -= 4) {
        sh_putc(digits[(v >> sh) & 0xFu]);
    }
}

void sh_exit(int status)
{
    uint32_t block[2];
    sh_flush();
    block[0] = ADP_STOPPED_APPLICATION_EXIT;
    block[1] = (uint32_t)status;
    for (;;) {
        (void)sh_call(SYS_EXIT_EXTENDED, block);
    }
}
