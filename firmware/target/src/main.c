/*
 * main.c - firmware of both boards.  Board selected at build time:
 *   LH_BOARD_HARDWARE_STACK  3 channels, USART1 -> FT232H
 *   LH_BOARD_CORE15          15 channels, UDP over the ATWINC1500
 * Foreground: drain the ring into frames (lh_uplink.c); background: capture ISRs.  The
 * core sleeps (WFI) between interrupts; SysTick (1 kHz) wakes it for the flush and STATUS
 * deadlines when no light arrives.
 */
#include <stdbool.h>

#include "lh_output.h"
#include "lh_ring.h"
#include "lh_stm32f4.h"
#include "lh_target.h"
#include "lh_uplink.h"

#if defined(LH_BOARD_CORE15)
#include "lh_winc.h"
#define LH_CHANNELS 15u
#elif defined(LH_BOARD_HARDWARE_STACK)
#define LH_CHANNELS 3u
#else
#error "define LH_BOARD_HARDWARE_STACK or LH_BOARD_CORE15"
#endif

#ifndef LH_SEND_PULSES
#define LH_SEND_PULSES 1
#endif

/* The ring is touched by the CPU only, so it could live in CCM (-DLH_RING_IN_CCM): that
 * keeps its ISR writes off the bus matrix the UART DMA uses.  Default is SRAM because
 * qemu's STM32F405 model has no CCM, and the board image should run there too. */
#ifdef LH_RING_IN_CCM
__attribute__((section(".ccm")))
#endif
static lh_ring_t lh_ring;
static lh_uplink_t lh_up;
static lh_output_t lh_out;
#if defined(LH_BOARD_CORE15)
static lh_winc_bus_t lh_bus;
static lh_udp_t lh_udp;
#endif

void SysTick_Handler(void) {}

int main(void)
{
    lh_clock_result_t clk = lh_clock_init();

    /* SysTick from the core clock (PM0214 4.5): a 1 ms wake-up. */
    LH_SYST_RVR = LH_SYSCLK_HZ / 1000u - 1u;
    LH_SYST_CVR = 0u;
    LH_SYST_CSR = 7u; /* CLKSOURCE = processor, TICKINT, ENABLE */

    lh_ring_init(&lh_ring);
#if defined(LH_BOARD_CORE15)
    lh_winc_bus_init(&lh_bus);
    lh_udp_stub_init(&lh_udp, &lh_bus);
    lh_udp_output_init(&lh_out, &lh_udp);
#else
    lh_uart_output_init(&lh_out);
#endif
    lh_capture_init(&lh_ring, LH_CHANNELS);
    lh_uplink_init(&lh_up, &lh_out, &lh_ring, lh_capture_edges(), LH_CHANNELS,
                   LH_SEND_PULSES != 0, 0u);
    /* Without the crystal the timers would tick at 16 MHz, not LH_BOARD_TICK_HZ: every
     * timestamp would be wrong, so capture stays off and only STATUS frames go out
     * (pulses_captured stays 0, which the host reports). */
    if (clk == LH_CLOCK_PLL_HSE) {
        lh_capture_start();
    } else {
        LH_TIM2->CR1 = LH_TIM_CR1_CEN; /* a clock for the STATUS period only */
    }

    for (;;) {
        lh_uplink_poll(&lh_up, lh_capture_now());
        __asm volatile("wfi");
    }
}
