/*
 * lh_output.h - the one output interface of the boards: whole encoded frames go out here.
 * hardware_stack: USART1 -> FT232H -> USB (uart_out.c); core15: UDP over the ATWINC1500
 * (udp_out.c).  Tests use a memory sink.
 */
#ifndef LH_OUTPUT_H
#define LH_OUTPUT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef struct {
    /* true while a write would not be taken (a transfer in flight): the caller holds its
     * pulse records back (they wait in the ring) instead of losing them. */
    bool (*busy)(void *ctx);
    /* Take one complete frame (COBS bytes and the 0x00 delimiter); the data may be reused
     * by the caller on return.  false = not sent (the caller counts an output drop). */
    bool (*write)(void *ctx, const uint8_t *data, size_t len);
    void *ctx;
} lh_output_t;

/* USART1 at LH_UART_BAUD (lh_wire.h: the host opens the port at the same rate), TX on PA9
 * (AF7), by DMA2 stream 7 channel 4, or polled when LH_UART_POLLED is defined (the qemu
 * model has no DMA). */
void lh_uart_output_init(lh_output_t *out);

#endif /* LH_OUTPUT_H */
