/* startup.c -- bare-metal start of the Cortex-M4F bench (auvsym @AUVSYM_VERSION@).
 *
 * The vector table at address 0 (initial stack pointer, reset handler), a
 * reset handler that turns the FPU on (CPACR, 0xE000ED88: full access to
 * CP10 and CP11), copies .data, zeroes .bss and calls main, and the
 * semihosting calls the bench prints and exits with (bkpt 0xAB). */
#include <stdint.h>

extern uint32_t __stack_top;
extern uint32_t __data_load, __data_start, __data_end, __bss_start, __bss_end;
int main(void);

void semihost_write0(const char* text);
void semihost_exit(int failed);
void reset_handler(void);
void default_handler(void);

void semihost_write0(const char* text) {
    register int r0 __asm__("r0") = 0x04; /* SYS_WRITE0 */
    register const char* r1 __asm__("r1") = text;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
}

void semihost_exit(int failed) {
    /* SYS_EXIT: ADP_Stopped_ApplicationExit (QEMU exits 0) or RunTimeErrorUnknown (QEMU exits 1) */
    register int r0 __asm__("r0") = 0x18;
    register uint32_t r1 __asm__("r1") = 0x20026u;
    if (failed) {
        r1 = 0x20023u;
    }
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    for (;;) {
    }
}

void reset_handler(void) {
    uintptr_t src = (uintptr_t)&__data_load, dst;
    *(volatile uint32_t*)0xE000ED88u |= 0xFu << 20; /* CP10, CP11: full access */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (dst = (uintptr_t)&__data_start; dst < (uintptr_t)&__data_end; dst += 4u, src += 4u) {
        *(uint32_t*)dst = *(const uint32_t*)src;
    }
    for (dst = (uintptr_t)&__bss_start; dst < (uintptr_t)&__bss_end; dst += 4u) {
        *(uint32_t*)dst = 0u;
    }
    semihost_exit(main());
}

void default_handler(void) {
    semihost_write0("fault: the bench took an exception\n");
    semihost_exit(1);
}

/* The initial stack pointer, then the reset handler and the 14 exception handlers. */
struct vector_table {
    uint32_t* stack;
    void (*handler[15])(void);
};

__attribute__((section(".vectors"), used)) static const struct vector_table vectors = {
    &__stack_top,
    {reset_handler, default_handler, default_handler, default_handler, default_handler, default_handler, 0, 0, 0,
     0, default_handler, default_handler, 0, default_handler, default_handler}};
