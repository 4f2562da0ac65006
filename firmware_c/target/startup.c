/* Reset and fault handling for the qemu test images (Cortex-M0/M3/M4F).
 *
 * Vector table at 0x00000000 (qemu's mps2 boards and the micro:bit start with VTOR = 0):
 * word 0 the initial stack pointer, word 1 the reset handler. Reset copies .data from
 * flash to RAM, zeroes .bss, enables the FPU through CPACR when the image is built for
 * one (before any floating-point instruction can run), calls main() and hands its return
 * value to the host as the emulator's exit status. A fault prints its name and exits
 * with status 100+n, so a crash never looks like success and never hangs the runner.
 */
#include <stdint.h>

#include "semihost.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack; /* from the linker script */
int main(void);

void Reset_Handler(void);
void Fault_Handler(void);

__attribute__((noreturn)) void Reset_Handler(void)
{
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
#if defined(__ARM_FP)
    /* CPACR (0xE000ED88): full access to CP10 and CP11, the single-precision FPU. */
    *(volatile uint32_t *)0xE000ED88u |= (0xFu << 20);
    __asm__ volatile("dsb\n\tisb" ::: "memory");
#endif
    sh_exit(main());
}

void Fault_Handler(void)
{
#if defined(STARTUP_LEAN)
    /* footprint image: no number formatting, so the harness pulls in no library code */
    sh_exit(100);
#else
    uint32_t ipsr;
    __asm__ volatile("mrs %0, ipsr" : "=r"(ipsr));
    sh_puts("\nFAULT exception ");
    sh_put_u32(ipsr & 0x1FFu);
    sh_puts(" (2 NMI, 3 HardFault, 4 MemManage, 5 BusFault, 6 UsageFault)\n");
    sh_exit(100 + (int)(ipsr & 0x1FFu));
#endif
}

typedef void (*vector_t)(void);

/* Cortex-M exceptions 0..15; no device interrupts are enabled by the images. */
__attribute__((section(".isr_vector"), used)) const vector_t vector_table[16] = {
    (vector_t)(uintptr_t)&_estack, /* initial SP */
    Reset_Handler,
    Fault_Handler, /* NMI */
    Fault_Handler, /* HardFault */
    Fault_Handler, /* MemManage (v7-M) */
    Fault_Handler, /* BusFault (v7-M) */
    Fault_Handler, /* UsageFault (v7-M) */
    0, 0, 0, 0,
    Fault_Handler, /* SVCall */
    Fault_Handler, /* DebugMonitor */
    0,
    Fault_Handler, /* PendSV */
    Fault_Handler, /* SysTick: never enabled as an interrupt (TICKINT = 0) */
};
