/*
 * startup.c -- minimal Cortex-M4F start-up for the PIL and bench images on QEMU's
 * mps2-an386 board (linker script pil/mps2_an386.ld).
 *
 * Vector table (initial SP, reset, the fault vectors), a reset handler that enables the
 * FPU (CPACR CP10/CP11 full access, then DSB/ISB before the first FP instruction), copies
 * .data from its load address, zeroes .bss, opens newlib's semihosting handles
 * (librdimon, linked with --specs=rdimon.specs) and calls main(); main's return value goes
 * to exit(), whose semihosting SYS_EXIT hands the status to the host (QEMU's exit code).
 * A fault prints its name and exits with status 3.
 *
 * Built with -nostartfiles, so newlib's crt0 is not linked: _init/_fini (called by
 * newlib's __libc_init_array / __libc_fini_array on the exit path) are empty here.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

extern int main(void);
extern void initialise_monitor_handles(void);
extern void __libc_init_array(void);

extern uint32_t __data_load__, __data_start__, __data_end__;
extern uint32_t __bss_start__, __bss_end__;
extern uint32_t __StackTop;

void _init(void);
void _fini(void);
void _init(void) {}
void _fini(void) {}

void Reset_Handler(void) __attribute__((noreturn, used));
void Default_Handler(void) __attribute__((noreturn, used));
void HardFault_Handler(void) __attribute__((noreturn, used));

#define SCB_CPACR (*(volatile uint32_t*)0xE000ED88u)

void Reset_Handler(void) {
  /* FPU: CP10 and CP11 full access. */
  SCB_CPACR |= 0xFu << 20;
  __asm volatile("dsb\n\tisb" ::: "memory");

  const uint32_t* src = &__data_load__;
  for (uint32_t* dst = &__data_start__; dst < &__data_end__;) *dst++ = *src++;
  for (uint32_t* dst = &__bss_start__; dst < &__bss_end__;) *dst++ = 0u;

  initialise_monitor_handles();
  __libc_init_array();
  exit(main());
}

static void fault_exit(const char* what) __attribute__((noreturn));
static void fault_exit(const char* what) {
  fprintf(stderr, "FAULT: %s\n", what);
  exit(3);
}

void HardFault_Handler(void) { fault_exit("HardFault"); }
void Default_Handler(void) { fault_exit("unexpected exception"); }

typedef void (*qs_vector_t)(void);

/* Cortex-M vector table: initial SP, then exceptions 1..15 (no device IRQs are used). */
__attribute__((section(".isr_vector"), used)) const qs_vector_t qs_vector_table[16] = {
    (qs_vector_t)(uintptr_t)&__StackTop,
    Reset_Handler,
    Default_Handler,   /* NMI */
    HardFault_Handler, /* HardFault */
    Default_Handler,   /* MemManage */
    Default_Handler,   /* BusFault */
    Default_Handler,   /* UsageFault */
    0,
    0,
    0,
    0,
    Default_Handler, /* SVCall */
    Default_Handler, /* DebugMonitor */
    0,
    Default_Handler, /* PendSV */
    Default_Handler, /* SysTick */
};
