/*
 * clock.c - 168 MHz from the 8 MHz crystal (RM0090 section 7.2 clock tree, 7.3 registers,
 * 3.5.1 flash read latency).  Order: power scale 1, HSE on, PLL configured and on, flash
 * wait states raised before the switch, bus prescalers, switch SYSCLK to PLL.
 */
#include "lh_stm32f4.h"
#include "lh_target.h"

/* Ready flags normally come within ~2 ms (HSE start-up, datasheet DS8626 table 36); at
 * 16 MHz HSI a loop iteration is a few cycles, so 500000 iterations is >100 ms. */
#define LH_CLOCK_WAIT_LOOPS 500000u

static bool lh_wait_set(LH_REG *reg, uint32_t mask, uint32_t value)
{
    for (uint32_t i = 0; i < LH_CLOCK_WAIT_LOOPS; i++) {
        if ((*reg & mask) == value) {
            return true;
        }
    }
    return false;
}

lh_clock_result_t lh_clock_init(void)
{
    lh_rcc_t *rcc = LH_RCC;

    rcc->APB1ENR |= LH_RCC_APB1ENR_PWREN;
    LH_PWR_CR |= LH_PWR_CR_VOS; /* scale 1 (the reset value on the F407; made explicit) */

    rcc->CR |= LH_RCC_CR_HSEON;
    if (!lh_wait_set(&rcc->CR, LH_RCC_CR_HSERDY, LH_RCC_CR_HSERDY)) {
        rcc->CR &= ~LH_RCC_CR_HSEON;
        return LH_CLOCK_HSI_FALLBACK;
    }

    /* PLLCFGR (7.3.2): PLLM[5:0] = 4, PLLN[14:6] = 168, PLLP[17:16] = 0 (/2), PLLSRC = HSE,
     * PLLQ[27:24] = 7.  The PLL must be off while it is configured (it is after reset). */
    rcc->CR &= ~LH_RCC_CR_PLLON;
    rcc->PLLCFGR = (4u << 0) | (168u << 6) | (0u << 16) | LH_RCC_PLLCFGR_SRC_HSE | (7u << 24);
    rcc->CR |= LH_RCC_CR_PLLON;
    if (!lh_wait_set(&rcc->CR, LH_RCC_CR_PLLRDY, LH_RCC_CR_PLLRDY)) {
        rcc->CR &= ~(LH_RCC_CR_PLLON | LH_RCC_CR_HSEON);
        return LH_CLOCK_HSI_FALLBACK;
    }

    /* 5 wait states for 150 < HCLK <= 168 MHz at 2.7..3.6 V, with prefetch and caches;
     * read back to make sure the new latency is in effect before the clock goes up
     * (RM0090 3.5.1, "increasing the CPU frequency"). */
    LH_FLASH_ACR = LH_FLASH_ACR_PRFTEN | LH_FLASH_ACR_ICEN | LH_FLASH_ACR_DCEN | 5u;
    if (!lh_wait_set(&LH_FLASH_ACR, LH_FLASH_ACR_LATENCY_MASK, 5u)) {
        return LH_CLOCK_HSI_FALLBACK;
    }

    /* HPRE = /1, PPRE1 = /4 (42 MHz), PPRE2 = /2 (84 MHz), then SW = PLL. */
    uint32_t cfgr = rcc->CFGR;
    cfgr &= ~((0xFu << 4) | (7u << 10) | (7u << 13) | 3u);
    cfgr |= LH_RCC_CFGR_PPRE1_DIV4 | LH_RCC_CFGR_PPRE2_DIV2;
    rcc->CFGR = cfgr;
    rcc->CFGR = cfgr | LH_RCC_CFGR_SW_PLL;
    if (!lh_wait_set(&rcc->CFGR, LH_RCC_CFGR_SWS_MASK, LH_RCC_CFGR_SWS_PLL)) {
        return LH_CLOCK_HSI_FALLBACK;
    }
    return LH_CLOCK_PLL_HSE;
}
