/*
 * winc_bus.c - the ATWINC1500's host bus on core15: SPI2 master, polled (RM0090 28.3.3
 * "configuring the SPI in master mode", 28.3.5 transmit/receive sequence), GPIO control
 * lines and the IRQN line on EXTI10 (RM0090 12.2.5, SYSCFG_EXTICR3 9.2.5).
 * Real register code, not run here (no WINC model in qemu); pins as chosen in lh_winc.h.
 */
#include "lh_stm32f4.h"
#include "lh_winc.h"

#define LH_WINC_CS_PIN 12u       /* PB12 */
#define LH_WINC_CHIP_EN_PIN 4u   /* PC4 */
#define LH_WINC_RESET_PIN 5u     /* PC5 */
#define LH_WINC_IRQ_LINE 10u     /* PE10 */

static volatile bool lh_winc_irq;

void EXTI15_10_IRQHandler(void)
{
    if (LH_EXTI->PR & (1u << LH_WINC_IRQ_LINE)) {
        LH_EXTI->PR = 1u << LH_WINC_IRQ_LINE; /* write 1 to clear */
        lh_winc_irq = true;
    }
}

static void lh_spi2_xfer(void *ctx, const uint8_t *tx, uint8_t *rx, size_t n)
{
    (void)ctx;
    for (size_t i = 0; i < n; i++) {
        while (!(LH_SPI2->SR & LH_SPI_SR_TXE)) {
        }
        LH_SPI2->DR = tx ? tx[i] : 0u;
        while (!(LH_SPI2->SR & LH_SPI_SR_RXNE)) {
        }
        uint8_t b = (uint8_t)LH_SPI2->DR;
        if (rx) {
            rx[i] = b;
        }
    }
    while (LH_SPI2->SR & LH_SPI_SR_BSY) {
    }
}

static void lh_pin_write(unsigned port, unsigned pin, bool high)
{
    LH_GPIO(port)->BSRR = high ? (1u << pin) : (1u << (pin + 16u));
}

static void lh_winc_select(void *ctx, bool on)
{
    (void)ctx;
    lh_pin_write(LH_PORT_B, LH_WINC_CS_PIN, !on);
}

static void lh_delay_loops(uint32_t n)
{
    for (volatile uint32_t i = 0; i < n; i++) {
    }
}

static void lh_winc_power(void *ctx, bool on)
{
    (void)ctx;
    lh_pin_write(LH_PORT_C, LH_WINC_RESET_PIN, false);
    lh_pin_write(LH_PORT_C, LH_WINC_CHIP_EN_PIN, on);
    if (on) {
        lh_delay_loops(168000u);  /* a few ms with CHIP_EN high before releasing reset */
        lh_pin_write(LH_PORT_C, LH_WINC_RESET_PIN, true);
        lh_delay_loops(168000u);
    }
}

static bool lh_winc_irq_pending(void *ctx)
{
    (void)ctx;
    bool p = lh_winc_irq;
    lh_winc_irq = false;
    return p;
}

static void lh_out_pin(unsigned port, unsigned pin)
{
    lh_gpio_t *g = LH_GPIO(port);
    g->MODER = (g->MODER & ~(3u << (2u * pin))) | (1u << (2u * pin));
}

void lh_winc_bus_init(lh_winc_bus_t *bus)
{
    LH_RCC->AHB1ENR |= LH_RCC_AHB1ENR_GPIO(LH_PORT_B) | LH_RCC_AHB1ENR_GPIO(LH_PORT_C) |
                       LH_RCC_AHB1ENR_GPIO(LH_PORT_E);
    LH_RCC->APB1ENR |= LH_RCC_APB1ENR_SPI2EN;
    LH_RCC->APB2ENR |= LH_RCC_APB2ENR_SYSCFGEN;

    lh_gpio_t *gb = LH_GPIO(LH_PORT_B);
    for (unsigned pin = 13u; pin <= 15u; pin++) {
        gb->MODER = (gb->MODER & ~(3u << (2u * pin))) | (2u << (2u * pin));
        gb->OSPEEDR |= 3u << (2u * pin);
        gb->AFR[1] = (gb->AFR[1] & ~(0xFu << (4u * (pin - 8u)))) |
                     ((uint32_t)LH_AF_SPI2 << (4u * (pin - 8u)));
    }
    lh_pin_write(LH_PORT_B, LH_WINC_CS_PIN, true);
    lh_out_pin(LH_PORT_B, LH_WINC_CS_PIN);
    lh_out_pin(LH_PORT_C, LH_WINC_CHIP_EN_PIN);
    lh_out_pin(LH_PORT_C, LH_WINC_RESET_PIN);

    /* SPI2: master, software NSS (SSM = SSI = 1), BR = 000 (f_PCLK1 / 2), mode 0, 8 bit. */
    LH_SPI2->CR1 = LH_SPI_CR1_MSTR | LH_SPI_CR1_SSM | LH_SPI_CR1_SSI | LH_SPI_CR1_BR(0);
    LH_SPI2->CR1 |= LH_SPI_CR1_SPE;

    /* IRQN: PE10 input with pull-up, EXTI10 on the falling edge. */
    lh_gpio_t *ge = LH_GPIO(LH_PORT_E);
    ge->MODER &= ~(3u << (2u * LH_WINC_IRQ_LINE));
    ge->PUPDR = (ge->PUPDR & ~(3u << (2u * LH_WINC_IRQ_LINE))) | (1u << (2u * LH_WINC_IRQ_LINE));
    LH_SYSCFG_EXTICR[2] = (LH_SYSCFG_EXTICR[2] & ~(0xFu << 8)) | ((uint32_t)LH_PORT_E << 8);
    LH_EXTI->FTSR |= 1u << LH_WINC_IRQ_LINE;
    LH_EXTI->IMR |= 1u << LH_WINC_IRQ_LINE;
    lh_nvic_enable(LH_IRQ_EXTI15_10, 6u); /* well below the capture priority */

    bus->xfer = lh_spi2_xfer;
    bus->select = lh_winc_select;
    bus->power = lh_winc_power;
    bus->irq_pending = lh_winc_irq_pending;
    bus->ctx = NULL;
}
