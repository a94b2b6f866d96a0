/*
 * startup.c - reset handler and vector table of the STM32F407 images (boards and qemu
 * test images).  Vector table layout: PM0214 section 2.3.4 (16 system entries) followed by
 * the 82 peripheral IRQs of RM0090 Table 61.  Only the IRQs the target layer uses get a
 * named handler; every other entry points at lh_default_handler.
 */
#include <stdint.h>

#include "lh_stm32f4.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);

/* What happens when main returns.  Boards never return; the semihosting test images
 * override this with exit(rc) so that qemu hands the code back. */
__attribute__((weak, noreturn)) void lh_after_main(int rc)
{
    (void)rc;
    for (;;) {
    }
}

/* Runs after .data/.bss are set up, before main: the test images open the semihosting
 * console here, so that unmodified test programs (the host unit tests) can print. */
__attribute__((weak)) void lh_pre_main(void) {}

__attribute__((weak, noreturn)) void lh_fault(unsigned vector)
{
    (void)vector;
    for (;;) {
    }
}

/* Reads the active vector number (IPSR) so a test image can say which fault it took. */
static unsigned lh_active_vector(void)
{
    uint32_t ipsr;
    __asm volatile("mrs %0, ipsr" : "=r"(ipsr));
    return ipsr & 0x1FFu;
}

void lh_default_handler(void) { lh_fault(lh_active_vector()); }

#define LH_WEAK_HANDLER __attribute__((weak, alias("lh_default_handler")))
void NMI_Handler(void) LH_WEAK_HANDLER;
void HardFault_Handler(void) LH_WEAK_HANDLER;
void MemManage_Handler(void) LH_WEAK_HANDLER;
void BusFault_Handler(void) LH_WEAK_HANDLER;
void UsageFault_Handler(void) LH_WEAK_HANDLER;
void SVC_Handler(void) LH_WEAK_HANDLER;
void DebugMon_Handler(void) LH_WEAK_HANDLER;
void PendSV_Handler(void) LH_WEAK_HANDLER;
void SysTick_Handler(void) LH_WEAK_HANDLER;
void TIM2_IRQHandler(void) LH_WEAK_HANDLER;
void TIM3_IRQHandler(void) LH_WEAK_HANDLER;
void TIM4_IRQHandler(void) LH_WEAK_HANDLER;
void TIM5_IRQHandler(void) LH_WEAK_HANDLER;
void EXTI15_10_IRQHandler(void) LH_WEAK_HANDLER;
void DMA2_Stream7_IRQHandler(void) LH_WEAK_HANDLER;

__attribute__((noreturn)) void lh_reset_handler(void)
{
    /* FPU first (PM0214 4.6.1): CP10 and CP11 full access, then barriers so that the next
     * instruction may be a floating-point one. */
    LH_SCB_CPACR |= 0xFu << 20;
    __asm volatile("dsb\n\tisb" ::: "memory");

    /* .data from its load address in flash, .bss zeroed (linker script symbols). */
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    lh_pre_main();
    lh_after_main(main());
}

typedef void (*lh_vector_t)(void);

/* Every entry starts as the default handler (GNU range designator), then the used ones are
 * overridden; no entry is ever left 0. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Woverride-init"
__attribute__((section(".isr_vector"), used)) const lh_vector_t lh_vectors[16 + LH_IRQ_COUNT] = {
    [2 ... 16 + LH_IRQ_COUNT - 1] = lh_default_handler,
    [0] = (lh_vector_t)(uintptr_t)&_estack,
    [1] = lh_reset_handler,
    [2] = NMI_Handler,
    [3] = HardFault_Handler,
    [4] = MemManage_Handler,
    [5] = BusFault_Handler,
    [6] = UsageFault_Handler,
    [11] = SVC_Handler,
    [12] = DebugMon_Handler,
    [14] = PendSV_Handler,
    [15] = SysTick_Handler,
    [16 + LH_IRQ_TIM2] = TIM2_IRQHandler,
    [16 + LH_IRQ_TIM3] = TIM3_IRQHandler,
    [16 + LH_IRQ_TIM4] = TIM4_IRQHandler,
    [16 + LH_IRQ_TIM5] = TIM5_IRQHandler,
    [16 + LH_IRQ_EXTI15_10] = EXTI15_10_IRQHandler,
    [16 + LH_IRQ_DMA2_STREAM7] = DMA2_Stream7_IRQHandler,
};
#pragma GCC diagnostic pop
