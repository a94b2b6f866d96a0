/*
 * lh_edges.h - pairs captured edges into lh_pulse_t records: the hardware-independent half
 * of the capture ISR (no registers here, so the qemu and host tests drive it directly).
 *
 * The ISR hands over, per capture event: the channel, the 32-bit tick of the edge, the pin
 * level read *before* the capture register, and whether the timer flagged an overcapture
 * (CCxOF: a second edge came before the first was read).  Without an overcapture the level
 * tells the edge's direction exactly: the edge happened before the ISR ran, and no other
 * edge came until the capture register was read, which is after the level was sampled.
 */
#ifndef LH_EDGES_H
#define LH_EDGES_H

#include <stdbool.h>
#include <stdint.h>

#include "lh_ring.h"
#include "lh_wire.h"

typedef struct {
    uint32_t edges;         /* capture events handled */
    uint32_t pulses;        /* rise/fall pairs turned into records (pushed or overflowed) */
    uint32_t overcaptures;  /* an edge was lost: pulse shorter than the ISR latency */
    uint32_t orphan_falls;  /* a falling edge with no rising edge before it */
    uint32_t double_rises;  /* a rising edge while already high (its fall was never seen) */
} lh_edge_stats_t;

typedef struct {
    lh_ring_t *ring;
    uint32_t n_channels;
    uint32_t high;                       /* bit c: channel c is inside a pulse */
    uint32_t rise[LH_BOARD_MAX_CHANNELS];
    lh_edge_stats_t stats;
} lh_edges_t;

void lh_edges_init(lh_edges_t *e, lh_ring_t *ring, unsigned n_channels);
void lh_edges_edge(lh_edges_t *e, unsigned channel, uint32_t tick, bool level_high,
                   bool lost_edge);

#endif /* LH_EDGES_H */
