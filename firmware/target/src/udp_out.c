/* udp_out.c - lh_output_t over a UDP layer (lh_winc.h): one frame per datagram. */
#include "lh_winc.h"

static bool lh_udp_busy(void *ctx)
{
    lh_udp_t *u = ctx;
    u->poll(u->ctx);
    /* Not ready is reported as "not busy" when the link is down, so that frames are
     * counted as output drops instead of backing the ring up for ever; a real layer
     * returns busy only while its TX buffer is in use. */
    return false;
}

static bool lh_udp_write(void *ctx, const uint8_t *data, size_t len)
{
    lh_udp_t *u = ctx;
    if (!u->ready(u->ctx)) {
        return false;
    }
    return u->send(u->ctx, data, len);
}

void lh_udp_output_init(lh_output_t *out, lh_udp_t *udp)
{
    out->busy = lh_udp_busy;
    out->write = lh_udp_write;
    out->ctx = udp;
}
