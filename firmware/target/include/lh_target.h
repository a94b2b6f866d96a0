/*
 * lh_target.h - the thin hardware layer of the STM32F407 boards.  Everything that touches a
 * register is declared here and lives in firmware/target/src; the portable parts (ring,
 * batcher, decoder core) only see lh_pulse_t records and an lh_output_t.
 */
#ifndef LH_TARGET_H
#define LH_TARGET_H

#include <stdbool.h>
#include <stdint.h>

#include "lh_wire.h"

/* ---- clock (clock.c) -------------------------------------------------------------------
 * SYSCLK 168 MHz from HSE 8 MHz via the main PLL: M = 4 (2 MHz VCO input, RM0090 7.3.2
 * recommends 2 MHz to limit jitter), N = 168 (VCO 336 MHz), P = 2 (168 MHz), Q = 7
 * (48 MHz for USB/SDIO).  AHB 168 MHz, APB1 42 MHz (timers x2 = 84 MHz = LH_BOARD_TICK_HZ),
 * APB2 84 MHz.  Flash: 5 wait states at 168 MHz and 2.7..3.6 V (RM0090 Table 10). */
#define LH_SYSCLK_HZ 168000000u
#define LH_PCLK1_HZ 42000000u
#define LH_PCLK2_HZ 84000000u
typedef enum { LH_CLOCK_PLL_HSE = 0, LH_CLOCK_HSI_FALLBACK = 1 } lh_clock_result_t;
/* Returns HSI_FALLBACK (16 MHz, everything slower by 10.5x) if the HSE or the PLL did
 * not start within a bounded wait: the board still runs and reports it. */
lh_clock_result_t lh_clock_init(void);

/* ---- capture (capture.c) ----------------------------------------------------------------
 * Timer input capture on both edges; see docs/firmware-target.md for the pin map.  The
 * records go into the ring given to lh_capture_init. */
#include "lh_edges.h"
#include "lh_ring.h"

void lh_capture_init(lh_ring_t *ring, unsigned n_channels);
void lh_capture_start(void);
uint32_t lh_capture_now(void);          /* TIM2->CNT: the board's tick counter */
const lh_edges_t *lh_capture_edges(void);

#endif /* LH_TARGET_H */
