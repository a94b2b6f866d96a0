/*
 * capture.c - photodiode inputs by timer input capture on both edges (RM0090 section
 * 18.3.5 "input capture mode"), one timebase for all channels.
 *
 *   TIM2  32-bit master, free-running at 84 MHz (PSC 0, ARR 2^32-1); TRGO = its enable
 *   TIM5  32-bit, started by TIM2's TRGO (slave trigger mode): same count as TIM2
 *   TIM3, TIM4  16-bit, started by the same trigger with ARR 0xFFFF: their count is TIM2's
 *         low half.  A 16-bit capture is widened in the ISR against TIM2->CNT, read after
 *         the capture: t = now - ((now - cap) mod 2^16), exact while the ISR runs within
 *         2^16 ticks (780 us) of the edge.
 * All four sit on APB1, so all count at 2 x PCLK1 = 84 MHz (RM0090 7.2).  The trigger
 * start leaves a constant offset of a few timer clocks between master and slaves
 * (resynchronisation of TRGI, RM0090 18.3.15); LH_SLAVE_OFFSET_TICKS (slaves preset that far
 * ahead) compensates it once it has been measured on a board (one photodiode wired to two timers' inputs).
 *
 * Channel map (board pins; datasheet DS8626 Table 9 alternate functions):
 *   hardware_stack: ch 0..2 = TIM5_CH1..3 = PA0, PA1, PA2 (AF2)
 *   core15: ch 0..3  = TIM5_CH1..4 = PA0..PA3 (AF2)
 *           ch 4..7  = TIM2_CH1..4 = PA5, PB3, PB10, PB11 (AF1)
 *           ch 8..11 = TIM3_CH1..4 = PA6, PA7, PB0, PB1 (AF2)
 *           ch 12..14 = TIM4_CH1..3 = PD12, PD13, PD14 (AF2); PD15 = TIM4_CH4 spare
 */
#include <stddef.h>

#include "lh_stm32f4.h"
#include "lh_target.h"

#ifndef LH_SLAVE_OFFSET_TICKS
#define LH_SLAVE_OFFSET_TICKS 0u /* TIM2 count minus uncompensated slave count */
#endif
/* Input filter ICxF = 0011: f_SAMPLING = f_CK_INT, N = 8 (RM0090 18.4.7): glitches shorter
 * than 8 ticks (95 ns) are ignored; both edges are delayed by the same 8 ticks. */
#define LH_IC_FILTER 3u
/* All capture IRQs at one priority: they never preempt each other (the ring's single
 * producer).  Lower numbers are more urgent; 1 leaves 0 free for anything harder. */
#define LH_CAPTURE_IRQ_PRIO 1u

typedef struct {
    uint8_t timer;  /* index into lh_timers */
    uint8_t tch;    /* timer channel 0..3 */
    uint8_t port;
    uint8_t pin;
} lh_chan_map_t;

enum { LH_T2 = 0, LH_T5, LH_T3, LH_T4, LH_NTIMERS };

typedef struct {
    lh_tim_t *tim;
    uint8_t wide;   /* 32-bit counter */
    uint8_t af;
    uint8_t irq;
    uint8_t itr;    /* TS value selecting TIM2 as trigger (slaves only) */
} lh_timer_def_t;

static const lh_timer_def_t lh_timers[LH_NTIMERS] = {
    [LH_T2] = {LH_TIM2, 1, LH_AF_TIM2, LH_IRQ_TIM2, 0},
    [LH_T5] = {LH_TIM5, 1, LH_AF_TIM345, LH_IRQ_TIM5, LH_ITR_TIM2_FOR_TIM5},
    [LH_T3] = {LH_TIM3, 0, LH_AF_TIM345, LH_IRQ_TIM3, LH_ITR_TIM2_FOR_TIM3},
    [LH_T4] = {LH_TIM4, 0, LH_AF_TIM345, LH_IRQ_TIM4, LH_ITR_TIM2_FOR_TIM4},
};

static const lh_chan_map_t lh_chan_map[] = {
    {LH_T5, 0, LH_PORT_A, 0},  {LH_T5, 1, LH_PORT_A, 1},  {LH_T5, 2, LH_PORT_A, 2},
    {LH_T5, 3, LH_PORT_A, 3},  {LH_T2, 0, LH_PORT_A, 5},  {LH_T2, 1, LH_PORT_B, 3},
    {LH_T2, 2, LH_PORT_B, 10}, {LH_T2, 3, LH_PORT_B, 11}, {LH_T3, 0, LH_PORT_A, 6},
    {LH_T3, 1, LH_PORT_A, 7},  {LH_T3, 2, LH_PORT_B, 0},  {LH_T3, 3, LH_PORT_B, 1},
    {LH_T4, 0, LH_PORT_D, 12}, {LH_T4, 1, LH_PORT_D, 13}, {LH_T4, 2, LH_PORT_D, 14},
    {LH_T4, 3, LH_PORT_D, 15},
};
_Static_assert(sizeof lh_chan_map / sizeof lh_chan_map[0] == LH_BOARD_MAX_CHANNELS,
               "one map entry per wire channel");

/* Per timer: wire channel of each timer channel (0xFF = unused), and the GPIO IDR and pin
 * bit to sample, precomputed so that the ISR does no table walking. */
typedef struct {
    volatile uint32_t *idr[4];
    uint16_t pinbit[4];
    uint8_t chan[4];
    uint8_t enabled_mask; /* CCxIF bits of used channels */
} lh_timer_run_t;

static lh_timer_run_t lh_run[LH_NTIMERS];
static lh_edges_t lh_edges;

static void lh_gpio_af(unsigned port, unsigned pin, unsigned af)
{
    lh_gpio_t *g = LH_GPIO(port);
    g->MODER = (g->MODER & ~(3u << (2u * pin))) | (2u << (2u * pin));
    g->PUPDR = (g->PUPDR & ~(3u << (2u * pin))) | (2u << (2u * pin)); /* pull-down: an
                                                        unplugged node board reads low */
    LH_REG *afr = &g->AFR[pin >> 3];
    unsigned sh = 4u * (pin & 7u);
    *afr = (*afr & ~(0xFu << sh)) | ((uint32_t)af << sh);
}

void lh_capture_init(lh_ring_t *ring, unsigned n_channels)
{
    if (n_channels > LH_BOARD_MAX_CHANNELS) {
        n_channels = LH_BOARD_MAX_CHANNELS;
    }
    lh_edges_init(&lh_edges, ring, n_channels);

    LH_RCC->AHB1ENR |= LH_RCC_AHB1ENR_GPIO(LH_PORT_A) | LH_RCC_AHB1ENR_GPIO(LH_PORT_B) |
                       LH_RCC_AHB1ENR_GPIO(LH_PORT_D);
    LH_RCC->APB1ENR |= LH_RCC_APB1ENR_TIM2EN | LH_RCC_APB1ENR_TIM3EN |
                       LH_RCC_APB1ENR_TIM4EN | LH_RCC_APB1ENR_TIM5EN;

    for (unsigned t = 0; t < LH_NTIMERS; t++) {
        for (unsigned k = 0; k < 4; k++) {
            lh_run[t].chan[k] = 0xFFu;
        }
        lh_run[t].enabled_mask = 0u;
    }

    for (unsigned c = 0; c < n_channels; c++) {
        const lh_chan_map_t *m = &lh_chan_map[c];
        const lh_timer_def_t *td = &lh_timers[m->timer];
        lh_timer_run_t *run = &lh_run[m->timer];
        lh_gpio_af(m->port, m->pin, td->af);
        run->idr[m->tch] = &LH_GPIO(m->port)->IDR;
        run->pinbit[m->tch] = (uint16_t)(1u << m->pin);
        run->chan[m->tch] = (uint8_t)c;
        run->enabled_mask |= (uint8_t)LH_TIM_SR_CCIF(m->tch);

        /* CCxS = 01 (ICx on TIx), ICxPSC = 0 (every edge), ICxF = filter. */
        unsigned sh = 8u * (m->tch & 1u);
        LH_REG *ccmr = &td->tim->CCMR[m->tch >> 1];
        *ccmr = (*ccmr & ~(0xFFu << sh)) | ((1u | (LH_IC_FILTER << 4)) << sh);
        /* CCxP = CCxNP = 1: both edges (RM0090 18.4.9), CCxE = 1: capture enabled. */
        td->tim->CCER |= ((1u << 0) | (1u << 1) | (1u << 3)) << (4u * m->tch);
        td->tim->DIER |= LH_TIM_SR_CCIF(m->tch); /* CCxIE is the same bit as CCxIF */
    }

    for (unsigned t = 0; t < LH_NTIMERS; t++) {
        lh_tim_t *tim = lh_timers[t].tim;
        tim->CR1 = 0u;
        tim->PSC = 0u;
        tim->ARR = lh_timers[t].wide ? 0xFFFFFFFFu : 0xFFFFu;
        tim->EGR = LH_TIM_EGR_UG; /* load PSC now (it is preloaded, RM0090 18.3.1); CNT = 0 */
        /* Slaves start LH_SLAVE_OFFSET_TICKS late: start them that far ahead. */
        tim->CNT = t == LH_T2 ? 0u : (uint32_t)(0u + LH_SLAVE_OFFSET_TICKS) & tim->ARR;
        tim->SR = 0u;
        if (t == LH_T2) {
            tim->CR2 = LH_TIM_CR2_MMS_ENABLE;
        } else {
            tim->SMCR = LH_TIM_SMCR_TS(lh_timers[t].itr) | LH_TIM_SMCR_SMS_TRIGGER;
        }
        if (lh_run[t].enabled_mask) {
            lh_nvic_enable(lh_timers[t].irq, LH_CAPTURE_IRQ_PRIO);
        }
    }
}

void lh_capture_start(void)
{
    /* Start the master; its TRGO starts the three slaves. */
    LH_TIM2->CR1 = LH_TIM_CR1_CEN;
}

uint32_t lh_capture_now(void) { return LH_TIM2->CNT; }

const lh_edges_t *lh_capture_edges(void) { return &lh_edges; }

static void lh_capture_isr(unsigned t)
{
    lh_tim_t *tim = lh_timers[t].tim;
    lh_timer_run_t *run = &lh_run[t];
    uint32_t pending = tim->SR & run->enabled_mask;
    for (unsigned k = 0; k < 4; k++) {
        if (!(pending & LH_TIM_SR_CCIF(k))) {
            continue;
        }
        /* Level first, then the capture register (clears CCxIF), then CCxOF: see
         * lh_edges.h for why this order makes the level name the edge. */
        bool level = (*run->idr[k] & run->pinbit[k]) != 0u;
        uint32_t cap = tim->CCR[k];
        bool lost = (tim->SR & LH_TIM_SR_CCOF(k)) != 0u;
        if (lost) {
            tim->SR = ~LH_TIM_SR_CCOF(k); /* rc_w0: writing 1 elsewhere changes nothing */
        }
        if (!lh_timers[t].wide) {
            uint32_t now = LH_TIM2->CNT;
            cap = now - ((now - cap) & 0xFFFFu);
        }
        lh_edges_edge(&lh_edges, run->chan[k], cap, level, lost);
    }
}

void TIM2_IRQHandler(void) { lh_capture_isr(LH_T2); }
void TIM5_IRQHandler(void) { lh_capture_isr(LH_T5); }
void TIM3_IRQHandler(void) { lh_capture_isr(LH_T3); }
void TIM4_IRQHandler(void) { lh_capture_isr(LH_T4); }
