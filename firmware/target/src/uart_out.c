/*
 * uart_out.c - hardware_stack output: USART1 TX (PA9, AF7) into the FT232H USB bridge.
 * USART1 is on APB2 (84 MHz); with OVER8 = 0, BRR = f_PCLK2 / baud (RM0090 30.3.4), so
 * 2 Mbaud is BRR = 42 exactly.  8N1: 10 bit times per byte = 200 kB/s, against ~9 kB/s of
 * pulse records from 3 channels (docs/firmware-target.md).
 *
 * DMA mode (default): the frame is copied into one DMA buffer and DMA2 stream 7 channel 4
 * feeds USART1_DR (RM0090 10.3.3 Table 43, 30.3.13 "continuous communication using DMA");
 * busy() is true until the stream has finished.  The copy frees the caller's buffer at
 * once, so the next frame is encoded while this one is on the wire.
 * Polled mode (LH_UART_POLLED, the qemu images): write spins on TXE for every byte.
 */
#include <string.h>

#include "lh_output.h"
#include "lh_stm32f4.h"
#include "lh_target.h"
#include "lh_wire.h"

#ifndef LH_UART_POLLED
static uint8_t lh_uart_dma_buf[LH_WIRE_MAX_ENCODED];
#endif

static bool lh_uart_busy(void *ctx)
{
    (void)ctx;
#ifdef LH_UART_POLLED
    return false;
#else
    return (LH_DMA2->S[LH_USART1_TX_DMA_STREAM].CR & LH_DMA_CR_EN) != 0u;
#endif
}

static bool lh_uart_write(void *ctx, const uint8_t *data, size_t len)
{
    (void)ctx;
#ifdef LH_UART_POLLED
    for (size_t i = 0; i < len; i++) {
        while (!(LH_USART1->SR & LH_USART_SR_TXE)) {
        }
        LH_USART1->DR = data[i];
    }
    return true;
#else
    lh_dma_stream_t *s = &LH_DMA2->S[LH_USART1_TX_DMA_STREAM];
    if ((s->CR & LH_DMA_CR_EN) || len > sizeof lh_uart_dma_buf || len == 0u) {
        return false;
    }
    memcpy(lh_uart_dma_buf, data, len);
    LH_DMA2->HIFCR = LH_DMA_HISR_S7_ALL; /* flags must be clear before EN (RM0090 10.3.17) */
    s->PAR = (uint32_t)(uintptr_t)&LH_USART1->DR;
    s->M0AR = (uint32_t)(uintptr_t)lh_uart_dma_buf;
    s->NDTR = (uint32_t)len;
    s->FCR = 0u; /* direct mode */
    __asm volatile("dmb" ::: "memory"); /* buffer written before the stream reads it */
    s->CR = LH_DMA_CR_CHSEL(LH_USART1_TX_DMA_CHANNEL) | LH_DMA_CR_MINC | LH_DMA_CR_DIR_M2P |
            LH_DMA_CR_EN;
    return true;
#endif
}

void lh_uart_output_init(lh_output_t *out)
{
    LH_RCC->AHB1ENR |= LH_RCC_AHB1ENR_GPIO(LH_PORT_A) | LH_RCC_AHB1ENR_DMA2EN;
    LH_RCC->APB2ENR |= LH_RCC_APB2ENR_USART1EN;

    lh_gpio_t *g = LH_GPIO(LH_PORT_A);
    g->MODER = (g->MODER & ~(3u << 18)) | (2u << 18);     /* PA9 alternate function */
    g->OSPEEDR |= 3u << 18;                               /* very high speed for 2 Mbaud */
    g->AFR[1] = (g->AFR[1] & ~(0xFu << 4)) | ((uint32_t)LH_AF_USART1 << 4);

    LH_USART1->CR1 = 0u;
    LH_USART1->BRR = (LH_PCLK2_HZ + LH_UART_BAUD / 2u) / LH_UART_BAUD;
#ifdef LH_UART_POLLED
    LH_USART1->CR3 = 0u;
#else
    LH_USART1->CR3 = LH_USART_CR3_DMAT;
#endif
    LH_USART1->CR1 = LH_USART_CR1_UE | LH_USART_CR1_TE;

    out->busy = lh_uart_busy;
    out->write = lh_uart_write;
    out->ctx = NULL;
}
