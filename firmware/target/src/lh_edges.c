/* lh_edges.c - edge pairing for the capture ISR; see lh_edges.h. */
#include "lh_edges.h"

#include <string.h>

void lh_edges_init(lh_edges_t *e, lh_ring_t *ring, unsigned n_channels)
{
    memset(e, 0, sizeof *e);
    e->ring = ring;
    e->n_channels = n_channels <= LH_BOARD_MAX_CHANNELS ? n_channels : LH_BOARD_MAX_CHANNELS;
}

void lh_edges_edge(lh_edges_t *e, unsigned channel, uint32_t tick, bool level_high,
                   bool lost_edge)
{
    if (channel >= e->n_channels) {
        return;
    }
    uint32_t bit = 1u << channel;
    e->stats.edges++;
    if (lost_edge) {
        /* The capture register holds the latest edge; the one before it is gone.  If the
         * pin is high the latest edge was a rise: start a new pulse from it.  If low, the
         * latest was a fall whose rise was lost: nothing to record. */
        e->stats.overcaptures++;
        if (level_high) {
            e->rise[channel] = tick;
            e->high |= bit;
        } else {
            e->high &= ~bit;
        }
        return;
    }
    if (level_high) {
        if (e->high & bit) {
            e->stats.double_rises++;
        }
        e->rise[channel] = tick;
        e->high |= bit;
        return;
    }
    if (!(e->high & bit)) {
        e->stats.orphan_falls++;
        return;
    }
    e->high &= ~bit;
    uint32_t width = tick - e->rise[channel]; /* modulo 2^32: the counter wraps */
    lh_pulse_t p;
    p.rise = e->rise[channel];
    p.channel = (uint8_t)channel;
    if (width > LH_PULSE_WIDTH_MAX) {
        p.width = (uint16_t)LH_PULSE_WIDTH_MAX;
        p.flags = LH_PULSE_F_WIDTH_SATURATED;
    } else {
        p.width = (uint16_t)width;
        p.flags = 0u;
    }
    e->stats.pulses++;
    (void)lh_ring_push(e->ring, &p); /* a full ring counts the drop itself */
}
