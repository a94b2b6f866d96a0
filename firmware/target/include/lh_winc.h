/*
 * lh_winc.h - core15's WiFi path: ATWINC1500 module on SPI2, frames as UDP datagrams.
 *
 * Three layers, thinnest at the bottom:
 *   lh_winc_bus_t   SPI2 transfers, chip select, RESET_N / CHIP_EN pins, IRQN on EXTI
 *                   (winc_bus.c: real register code, untested here: no WINC model in qemu)
 *   lh_udp_t        "send this datagram": the WINC host-interface (HIF) and socket layer
 *                   behind it.  THIS IS A STUB (winc_udp_stub.c): it reports "not
 *                   connected" and every frame counts as an output drop.  The real one is
 *                   the WINC host driver's socket API (sendto on a UDP socket) over this bus.
 *   udp_out.c       lh_output_t over lh_udp_t: one wire frame per datagram, the bytes
 *                   unchanged (COBS and delimiter kept), so the host reads the datagrams'
 *                   concatenation exactly like the serial byte stream.
 */
#ifndef LH_WINC_H
#define LH_WINC_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "lh_output.h"

typedef struct {
    /* full-duplex transfer of n bytes; tx or rx may be NULL (send zeros / discard) */
    void (*xfer)(void *ctx, const uint8_t *tx, uint8_t *rx, size_t n);
    void (*select)(void *ctx, bool on);    /* CS low while on */
    void (*power)(void *ctx, bool on);     /* CHIP_EN and RESET_N sequence */
    bool (*irq_pending)(void *ctx);        /* IRQN asserted since last call */
    void *ctx;
} lh_winc_bus_t;

/* SPI2 on PB13 (SCK), PB14 (MISO), PB15 (MOSI), AF5; CS on PB12, CHIP_EN on PC4, RESET_N
 * on PC5, IRQN on PE10 (EXTI10, falling edge).  SPI mode 0, f_PCLK1 / 2 = 21 MHz (the
 * module takes up to 48 MHz). */
void lh_winc_bus_init(lh_winc_bus_t *bus);

typedef struct {
    bool (*ready)(void *ctx);              /* associated, socket open, TX buffer free */
    bool (*send)(void *ctx, const uint8_t *data, size_t len);
    void (*poll)(void *ctx);               /* service the module (events, IRQN) */
    void *ctx;
} lh_udp_t;

/* The stub UDP layer on a bus (winc_udp_stub.c). */
void lh_udp_stub_init(lh_udp_t *udp, lh_winc_bus_t *bus);

/* lh_output_t over UDP (udp_out.c).  busy() is "not ready", write() is send(). */
void lh_udp_output_init(lh_output_t *out, lh_udp_t *udp);

#endif /* LH_WINC_H */
