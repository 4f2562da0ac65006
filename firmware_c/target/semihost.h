/* Minimal ARM semihosting for the qemu test images (no newlib stdio).
 *
 * Every call is a `bkpt 0xAB` with the operation in r0 and a parameter in r1
 * (ARM "Semihosting for AArch32 and AArch64", v2). qemu serves them when run with
 * `-semihosting-config enable=on,target=native`. Only two operations are used:
 *   SYS_WRITE0        (0x04): write a NUL-terminated string to the host's stdout
 *   SYS_EXIT_EXTENDED (0x20): stop the emulator, reason ADP_Stopped_ApplicationExit,
 *                             with an exit status qemu passes on as its own.
 * The output helpers buffer a line (or more) per trap so a few thousand vector
 * lines cost a few thousand traps, not a hundred thousand.
 */
#ifndef TARGET_SEMIHOST_H
#define TARGET_SEMIHOST_H

#include <stdint.h>

void sh_puts(const char *s);              /* buffered; no newline added */
void sh_putc(char c);                     /* buffered */
void sh_put_u32(uint32_t v);              /* decimal */
void sh_put_i32(int32_t v);               /* decimal, leading '-' if negative */
void sh_put_i64(int64_t v);               /* decimal */
void sh_put_hex32(uint32_t v);            /* 8 lowercase hex digits, no prefix */
void sh_flush(void);                      /* hand the buffer to the host */
__attribute__((noreturn)) void sh_exit(int status); /* flush, then SYS_EXIT_EXTENDED */

#endif
