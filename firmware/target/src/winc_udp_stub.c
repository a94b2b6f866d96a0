/*
 * winc_udp_stub.c - STUB of the UDP layer behind lh_udp_t.  It powers the module up over the
 * real bus and then reports "not ready"; every frame becomes an output drop, which STATUS
 * counts.  To make core15 send for real, replace this file with the WINC host-interface
 * (HIF) and socket layer: association (SSID/PSK), a UDP socket to the host's address and
 * port, sendto() of each frame, and servicing IRQN in poll().
 */
#include "lh_winc.h"

typedef struct {
    lh_winc_bus_t *bus;
    uint32_t irqs;
} lh_udp_stub_t;

static lh_udp_stub_t lh_udp_stub;

static bool lh_stub_ready(void *ctx)
{
    (void)ctx;
    return false;
}

static bool lh_stub_send(void *ctx, const uint8_t *data, size_t len)
{
    (void)ctx;
    (void)data;
    (void)len;
    return false;
}

static void lh_stub_poll(void *ctx)
{
    lh_udp_stub_t *s = ctx;
    if (s->bus->irq_pending(s->bus->ctx)) {
        s->irqs++;
    }
}

void lh_udp_stub_init(lh_udp_t *udp, lh_winc_bus_t *bus)
{
    lh_udp_stub.bus = bus;
    bus->power(bus->ctx, true);
    udp->ready = lh_stub_ready;
    udp->send = lh_stub_send;
    udp->poll = lh_stub_poll;
    udp->ctx = &lh_udp_stub;
}
