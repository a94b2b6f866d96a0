/*
 * lh_stm32f4.h - the few STM32F407 registers the target layer touches, written from the
 * reference manual RM0090 (Rev 19) and the Cortex-M4 programming manual PM0214.  Only what
 * is used is declared; every block cites its section.  Offsets are checked at compile time.
 */
#ifndef LH_STM32F4_H
#define LH_STM32F4_H

#include <stddef.h>
#include <stdint.h>

#define LH_REG volatile uint32_t

/* ---- Cortex-M4 core (PM0214 section 4) ------------------------------------------------ */
#define LH_SCB_CPACR (*(LH_REG *)0xE000ED88u)  /* 4.6.1 CPACR: CP10/CP11 full access */
#define LH_SCB_VTOR (*(LH_REG *)0xE000ED08u)   /* vector table offset */
#define LH_SCB_AIRCR (*(LH_REG *)0xE000ED0Cu)
#define LH_NVIC_ISER ((LH_REG *)0xE000E100u)   /* 4.2.2 interrupt set-enable, 8 words */
#define LH_NVIC_ICER ((LH_REG *)0xE000E180u)   /* 4.2.3 interrupt clear-enable */
#define LH_NVIC_IPR ((volatile uint8_t *)0xE000E400u) /* 4.2.7 one priority byte per IRQ */
#define LH_SYST_CSR (*(LH_REG *)0xE000E010u)   /* 4.5 SysTick control and status */
#define LH_SYST_RVR (*(LH_REG *)0xE000E014u)
#define LH_SYST_CVR (*(LH_REG *)0xE000E018u)
#define LH_DWT_CTRL (*(LH_REG *)0xE0001000u)   /* ARMv7-M ARM C1.8: cycle counter */
#define LH_DWT_CYCCNT (*(LH_REG *)0xE0001004u)
#define LH_DEMCR (*(LH_REG *)0xE000EDFCu)      /* TRCENA bit 24 enables the DWT */

/* STM32F4 implements 4 priority bits (RM0090 section 12.1): priority in bits [7:4]. */
static inline void lh_nvic_enable(unsigned irq, unsigned prio)
{
    LH_NVIC_IPR[irq] = (uint8_t)(prio << 4);
    LH_NVIC_ISER[irq >> 5] = 1u << (irq & 31u);
}

/* ---- IRQ numbers: RM0090 section 12.2, Table 61 (STM32F405/407 vector table) --------- */
enum {
    LH_IRQ_EXTI0 = 6,
    LH_IRQ_TIM2 = 28,
    LH_IRQ_TIM3 = 29,
    LH_IRQ_TIM4 = 30,
    LH_IRQ_SPI2 = 36,
    LH_IRQ_USART1 = 37,
    LH_IRQ_EXTI15_10 = 40,
    LH_IRQ_TIM5 = 50,
    LH_IRQ_DMA2_STREAM7 = 70,
    LH_IRQ_COUNT = 82, /* 0 .. 81 (FPU) */
};

/* ---- memory map: RM0090 section 2.3, Table 1 ------------------------------------------ */
#define LH_TIM2_BASE 0x40000000u
#define LH_TIM3_BASE 0x40000400u
#define LH_TIM4_BASE 0x40000800u
#define LH_TIM5_BASE 0x40000C00u
#define LH_SPI2_BASE 0x40003800u
#define LH_PWR_BASE 0x40007000u
#define LH_USART1_BASE 0x40011000u
#define LH_SYSCFG_BASE 0x40013800u
#define LH_EXTI_BASE 0x40013C00u
#define LH_GPIOA_BASE 0x40020000u
#define LH_GPIO_STRIDE 0x400u /* GPIOB = A + 0x400, ... GPIOE = A + 0x1000 */
#define LH_RCC_BASE 0x40023800u
#define LH_FLASH_IF_BASE 0x40023C00u
#define LH_DMA2_BASE 0x40026400u

/* ---- RCC: RM0090 section 7.3 ----------------------------------------------------------- */
typedef struct {
    LH_REG CR;         /* 0x00 7.3.1 */
    LH_REG PLLCFGR;    /* 0x04 7.3.2 */
    LH_REG CFGR;       /* 0x08 7.3.3 */
    LH_REG CIR;        /* 0x0C */
    LH_REG AHB1RSTR;   /* 0x10 */
    LH_REG AHB2RSTR;   /* 0x14 */
    LH_REG AHB3RSTR;   /* 0x18 */
    LH_REG rsv0;
    LH_REG APB1RSTR;   /* 0x20 */
    LH_REG APB2RSTR;   /* 0x24 */
    LH_REG rsv1[2];
    LH_REG AHB1ENR;    /* 0x30 7.3.10 */
    LH_REG AHB2ENR;    /* 0x34 */
    LH_REG AHB3ENR;    /* 0x38 */
    LH_REG rsv2;
    LH_REG APB1ENR;    /* 0x40 7.3.13 */
    LH_REG APB2ENR;    /* 0x44 7.3.14 */
} lh_rcc_t;
#define LH_RCC ((lh_rcc_t *)LH_RCC_BASE)
_Static_assert(offsetof(lh_rcc_t, AHB1ENR) == 0x30, "RCC_AHB1ENR offset");
_Static_assert(offsetof(lh_rcc_t, APB2ENR) == 0x44, "RCC_APB2ENR offset");

#define LH_RCC_CR_HSEON (1u << 16)
#define LH_RCC_CR_HSERDY (1u << 17)
#define LH_RCC_CR_PLLON (1u << 24)
#define LH_RCC_CR_PLLRDY (1u << 25)
#define LH_RCC_PLLCFGR_SRC_HSE (1u << 22)
#define LH_RCC_CFGR_SW_PLL 2u            /* SW[1:0] */
#define LH_RCC_CFGR_SWS_MASK (3u << 2)
#define LH_RCC_CFGR_SWS_PLL (2u << 2)
#define LH_RCC_CFGR_PPRE1_DIV4 (5u << 10) /* APB1 = HCLK / 4 = 42 MHz */
#define LH_RCC_CFGR_PPRE2_DIV2 (4u << 13) /* APB2 = HCLK / 2 = 84 MHz */
#define LH_RCC_AHB1ENR_GPIO(n) (1u << (n)) /* GPIOAEN = bit 0 ... GPIOEEN = bit 4 */
#define LH_RCC_AHB1ENR_DMA2EN (1u << 22)
#define LH_RCC_APB1ENR_TIM2EN (1u << 0)
#define LH_RCC_APB1ENR_TIM3EN (1u << 1)
#define LH_RCC_APB1ENR_TIM4EN (1u << 2)
#define LH_RCC_APB1ENR_TIM5EN (1u << 3)
#define LH_RCC_APB1ENR_SPI2EN (1u << 14)
#define LH_RCC_APB1ENR_PWREN (1u << 28)
#define LH_RCC_APB2ENR_USART1EN (1u << 4)
#define LH_RCC_APB2ENR_SYSCFGEN (1u << 14)

/* ---- PWR: RM0090 section 5.4.1, PWR_CR.VOS (bit 14): 1 = scale 1, needed for 168 MHz --- */
#define LH_PWR_CR (*(LH_REG *)(LH_PWR_BASE + 0x00u))
#define LH_PWR_CR_VOS (1u << 14)

/* ---- flash interface: RM0090 section 3.9.1 FLASH_ACR; wait states per Table 10 ------- */
#define LH_FLASH_ACR (*(LH_REG *)(LH_FLASH_IF_BASE + 0x00u))
#define LH_FLASH_ACR_LATENCY_MASK 7u
#define LH_FLASH_ACR_PRFTEN (1u << 8)
#define LH_FLASH_ACR_ICEN (1u << 9)
#define LH_FLASH_ACR_DCEN (1u << 10)

/* ---- GPIO: RM0090 section 8.4 ---------------------------------------------------------- */
typedef struct {
    LH_REG MODER;   /* 0x00 8.4.1: 2 bits per pin, 00 in, 01 out, 10 alternate function */
    LH_REG OTYPER;  /* 0x04 */
    LH_REG OSPEEDR; /* 0x08 */
    LH_REG PUPDR;   /* 0x0C 8.4.4: 01 pull-up, 10 pull-down */
    LH_REG IDR;     /* 0x10 */
    LH_REG ODR;     /* 0x14 */
    LH_REG BSRR;    /* 0x18 */
    LH_REG LCKR;    /* 0x1C */
    LH_REG AFR[2];  /* 0x20 AFRL (pins 0-7), 0x24 AFRH (pins 8-15): 4 bits per pin */
} lh_gpio_t;
#define LH_GPIO(port) ((lh_gpio_t *)(LH_GPIOA_BASE + (uint32_t)(port) * LH_GPIO_STRIDE))
_Static_assert(offsetof(lh_gpio_t, AFR) == 0x20, "GPIO_AFRL offset");
enum { LH_PORT_A = 0, LH_PORT_B, LH_PORT_C, LH_PORT_D, LH_PORT_E };
/* Alternate functions (STM32F407 datasheet DS8626, Table 9): TIM2 = AF1, TIM3/4/5 = AF2,
 * SPI1/2 = AF5, USART1..3 = AF7. */
enum { LH_AF_TIM2 = 1, LH_AF_TIM345 = 2, LH_AF_SPI2 = 5, LH_AF_USART1 = 7 };

/* ---- general-purpose timers TIM2..TIM5: RM0090 section 18.4 -------------------------- */
typedef struct {
    LH_REG CR1;    /* 0x00 18.4.1: CEN bit 0 */
    LH_REG CR2;    /* 0x04 18.4.2: MMS[6:4] */
    LH_REG SMCR;   /* 0x08 18.4.3: SMS[2:0], TS[6:4] */
    LH_REG DIER;   /* 0x0C 18.4.4: CCxIE = bit x */
    LH_REG SR;     /* 0x10 18.4.5: CCxIF = bit x, CCxOF = bit 8+x; rc_w0 */
    LH_REG EGR;    /* 0x14 18.4.6: UG bit 0 */
    LH_REG CCMR[2];/* 0x18, 0x1C 18.4.7/8: per channel CCxS[1:0], ICxPSC[3:2], ICxF[7:4] */
    LH_REG CCER;   /* 0x20 18.4.9: per channel CCxE bit 0, CCxP bit 1, CCxNP bit 3 */
    LH_REG CNT;    /* 0x24 */
    LH_REG PSC;    /* 0x28 */
    LH_REG ARR;    /* 0x2C */
    LH_REG rsv0;   /* 0x30 */
    LH_REG CCR[4]; /* 0x34 .. 0x40 18.4.13-16 capture registers (reading clears CCxIF) */
} lh_tim_t;
_Static_assert(offsetof(lh_tim_t, CCER) == 0x20, "TIMx_CCER offset");
_Static_assert(offsetof(lh_tim_t, CCR) == 0x34, "TIMx_CCR1 offset");
#define LH_TIM2 ((lh_tim_t *)LH_TIM2_BASE)
#define LH_TIM3 ((lh_tim_t *)LH_TIM3_BASE)
#define LH_TIM4 ((lh_tim_t *)LH_TIM4_BASE)
#define LH_TIM5 ((lh_tim_t *)LH_TIM5_BASE)
#define LH_TIM_CR1_CEN 1u
#define LH_TIM_CR2_MMS_ENABLE (1u << 4)   /* TRGO = counter enable */
#define LH_TIM_SMCR_SMS_TRIGGER 6u        /* slave: counter starts at a rising TRGI */
#define LH_TIM_SMCR_TS(itr) ((uint32_t)(itr) << 4)
#define LH_TIM_SR_CCIF(ch) (1u << (1u + (ch)))  /* ch = 0..3 */
#define LH_TIM_SR_CCOF(ch) (1u << (9u + (ch)))
#define LH_TIM_EGR_UG 1u
/* Internal trigger sources, RM0090 Table 98 ("TIMx internal trigger connection"):
 * TIM2 as ITR1 of TIM3 and TIM4, ITR0 of TIM5. */
#define LH_ITR_TIM2_FOR_TIM3 1u
#define LH_ITR_TIM2_FOR_TIM4 1u
#define LH_ITR_TIM2_FOR_TIM5 0u

/* ---- USART: RM0090 section 30.6 ------------------------------------------------------- */
typedef struct {
    LH_REG SR;   /* 0x00 30.6.1: TC bit 6, TXE bit 7 */
    LH_REG DR;   /* 0x04 */
    LH_REG BRR;  /* 0x08 30.6.3: USARTDIV * 16 when OVER8 = 0 */
    LH_REG CR1;  /* 0x0C 30.6.4: UE bit 13, TE bit 3 */
    LH_REG CR2;  /* 0x10 */
    LH_REG CR3;  /* 0x14 30.6.6: DMAT bit 7 */
} lh_usart_t;
#define LH_USART1 ((lh_usart_t *)LH_USART1_BASE)
#define LH_USART_SR_TC (1u << 6)
#define LH_USART_SR_TXE (1u << 7)
#define LH_USART_CR1_TE (1u << 3)
#define LH_USART_CR1_UE (1u << 13)
#define LH_USART_CR3_DMAT (1u << 7)

/* ---- DMA2: RM0090 section 10.5 -------------------------------------------------------- */
typedef struct {
    LH_REG CR;   /* 10.5.5: EN bit 0, TCIE bit 4, DIR[7:6], MINC bit 10, CHSEL[27:25] */
    LH_REG NDTR; /* 10.5.6 */
    LH_REG PAR;  /* 10.5.7 */
    LH_REG M0AR; /* 10.5.8 */
    LH_REG M1AR;
    LH_REG FCR;
} lh_dma_stream_t;
typedef struct {
    LH_REG LISR;  /* 0x00 */
    LH_REG HISR;  /* 0x04 10.5.2: stream 7 flags at bits 22 (FE), 24 (DME), 25 (TE), 26, 27 (TC) */
    LH_REG LIFCR; /* 0x08 */
    LH_REG HIFCR; /* 0x0C */
    lh_dma_stream_t S[8]; /* 0x10 + 0x18 * x */
} lh_dma_t;
_Static_assert(offsetof(lh_dma_t, S[7]) == 0x10 + 0x18 * 7, "DMA_S7CR offset");
#define LH_DMA2 ((lh_dma_t *)LH_DMA2_BASE)
#define LH_DMA_CR_EN 1u
#define LH_DMA_CR_DIR_M2P (1u << 6)
#define LH_DMA_CR_MINC (1u << 10)
#define LH_DMA_CR_CHSEL(c) ((uint32_t)(c) << 25)
#define LH_DMA_HISR_S7_ALL ((1u << 22) | (0xFu << 24))
#define LH_DMA_HISR_TCIF7 (1u << 27)
#define LH_DMA_HISR_TEIF7 (1u << 25)
/* USART1_TX is DMA2 stream 7, channel 4 (RM0090 section 10.3.3, Table 43). */
#define LH_USART1_TX_DMA_STREAM 7u
#define LH_USART1_TX_DMA_CHANNEL 4u

/* ---- SPI2: RM0090 section 28.5 (ATWINC1500 host interface on core15) ----------------- */
typedef struct {
    LH_REG CR1; /* 0x00 28.5.1: CPHA 0, CPOL 1, MSTR 2, BR[5:3], SPE 6, SSI 8, SSM 9 */
    LH_REG CR2; /* 0x04 */
    LH_REG SR;  /* 0x08 28.5.3: RXNE 0, TXE 1, BSY 7 */
    LH_REG DR;  /* 0x0C */
} lh_spi_t;
#define LH_SPI2 ((lh_spi_t *)LH_SPI2_BASE)
#define LH_SPI_CR1_MSTR (1u << 2)
#define LH_SPI_CR1_BR(div_log2_minus1) ((uint32_t)(div_log2_minus1) << 3)
#define LH_SPI_CR1_SPE (1u << 6)
#define LH_SPI_CR1_SSI (1u << 8)
#define LH_SPI_CR1_SSM (1u << 9)
#define LH_SPI_SR_RXNE (1u << 0)
#define LH_SPI_SR_TXE (1u << 1)
#define LH_SPI_SR_BSY (1u << 7)

/* ---- SYSCFG / EXTI (WINC interrupt line): RM0090 sections 9.2.3..6 and 12.3 ----------- */
#define LH_SYSCFG_EXTICR ((LH_REG *)(LH_SYSCFG_BASE + 0x08u)) /* 4 words, 4 bits per line */
typedef struct {
    LH_REG IMR;  /* 0x00 12.3.1 */
    LH_REG EMR;  /* 0x04 */
    LH_REG RTSR; /* 0x08 */
    LH_REG FTSR; /* 0x0C */
    LH_REG SWIER;/* 0x10 */
    LH_REG PR;   /* 0x14 12.3.6: write 1 to clear */
} lh_exti_t;
#define LH_EXTI ((lh_exti_t *)LH_EXTI_BASE)

#endif /* LH_STM32F4_H */
