/* test_ring.c - pulse ring and edge pairing (firmware/target), on the Cortex-M4. */
#include <string.h>

#include "lh_edges.h"
#include "lh_ring.h"
#include "lh_test.h"

static lh_ring_t ring;

static lh_pulse_t mk(uint32_t rise, uint16_t width, uint8_t ch)
{
    lh_pulse_t p = {rise, width, ch, 0u};
    return p;
}

static void test_fifo_and_overflow(void)
{
    lh_ring_init(&ring);
    lh_pulse_t out[LH_RING_CAP + 4];
    LH_CHECK_EQ(lh_ring_count(&ring), 0);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 4), 0);
    for (uint32_t i = 0; i < LH_RING_CAP; i++) {
        lh_pulse_t p = mk(i, (uint16_t)i, (uint8_t)(i & 15u));
        LH_CHECK(lh_ring_push(&ring, &p));
    }
    LH_CHECK_EQ(lh_ring_count(&ring), LH_RING_CAP);
    lh_pulse_t extra = mk(0xDEADu, 1, 1);
    LH_CHECK(!lh_ring_push(&ring, &extra));   /* full: dropped and counted */
    LH_CHECK(!lh_ring_push(&ring, &extra));
    LH_CHECK_EQ(lh_ring_overflows(&ring), 2);
    LH_CHECK_EQ(lh_ring_pushed(&ring), LH_RING_CAP);
    size_t n = lh_ring_pop(&ring, out, LH_RING_CAP + 4);
    LH_CHECK_EQ(n, LH_RING_CAP);
    int in_order = 1;
    for (uint32_t i = 0; i < n; i++) {
        in_order &= out[i].rise == i && out[i].width == (uint16_t)i;
    }
    LH_CHECK(in_order);   /* oldest first, the queued prefix intact */
    LH_CHECK_EQ(lh_ring_count(&ring), 0);
}

static void test_index_wrap(void)
{
    /* Free-running indices across 2^32: start just below the wrap. */
    lh_ring_init(&ring);
    atomic_store(&ring.head, 0xFFFFFFF0u);
    atomic_store(&ring.tail, 0xFFFFFFF0u);
    lh_pulse_t out[8];
    uint32_t next = 0;
    int ok = 1;
    for (int round = 0; round < 20; round++) {
        for (int k = 0; k < 3; k++) {
            lh_pulse_t p = mk(next + (uint32_t)k, 0, 0);
            ok &= lh_ring_push(&ring, &p);
        }
        size_t n = lh_ring_pop(&ring, out, 8);
        ok &= n == 3u;
        for (size_t k = 0; k < n; k++) {
            ok &= out[k].rise == next++;
        }
    }
    LH_CHECK(ok);
    LH_CHECK_EQ(lh_ring_count(&ring), 0);
    LH_CHECK_EQ(lh_ring_overflows(&ring), 0);
    LH_CHECK(atomic_load(&ring.head) < 0x100u); /* really wrapped */
}

static void test_edges(void)
{
    lh_edges_t e;
    lh_ring_init(&ring);
    lh_edges_init(&e, &ring, 3);
    lh_pulse_t out[16];

    /* ordinary pulse */
    lh_edges_edge(&e, 1, 1000u, true, false);
    lh_edges_edge(&e, 1, 1840u, false, false);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 16), 1);
    LH_CHECK_EQ(out[0].rise, 1000u);
    LH_CHECK_EQ(out[0].width, 840u);
    LH_CHECK_EQ(out[0].channel, 1);
    LH_CHECK_EQ(out[0].flags, 0);

    /* across the counter wrap */
    lh_edges_edge(&e, 0, 0xFFFFFF00u, true, false);
    lh_edges_edge(&e, 0, 0x00000100u, false, false);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 16), 1);
    LH_CHECK_EQ(out[0].rise, 0xFFFFFF00u);
    LH_CHECK_EQ(out[0].width, 0x200u);

    /* saturated width */
    lh_edges_edge(&e, 2, 5u, true, false);
    lh_edges_edge(&e, 2, 5u + 70000u, false, false);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 16), 1);
    LH_CHECK_EQ(out[0].width, LH_PULSE_WIDTH_MAX);
    LH_CHECK_EQ(out[0].flags, LH_PULSE_F_WIDTH_SATURATED);
    /* exactly the maximum is not saturated */
    lh_edges_edge(&e, 2, 100u, true, false);
    lh_edges_edge(&e, 2, 100u + LH_PULSE_WIDTH_MAX, false, false);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 16), 1);
    LH_CHECK_EQ(out[0].flags, 0);

    /* interleaved channels: records in falling-edge order */
    lh_edges_edge(&e, 0, 10u, true, false);
    lh_edges_edge(&e, 1, 12u, true, false);
    lh_edges_edge(&e, 1, 20u, false, false);
    lh_edges_edge(&e, 0, 30u, false, false);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 16), 2);
    LH_CHECK_EQ(out[0].channel, 1);
    LH_CHECK_EQ(out[1].channel, 0);
    LH_CHECK_EQ(out[1].width, 20u);

    /* orphan fall, double rise, overcapture, bad channel */
    lh_edges_edge(&e, 0, 50u, false, false);
    LH_CHECK_EQ(e.stats.orphan_falls, 1);
    lh_edges_edge(&e, 0, 60u, true, false);
    lh_edges_edge(&e, 0, 70u, true, false);
    LH_CHECK_EQ(e.stats.double_rises, 1);
    lh_edges_edge(&e, 0, 75u, false, false);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 16), 1);
    LH_CHECK_EQ(out[0].rise, 70u); /* the later rise wins */
    lh_edges_edge(&e, 2, 80u, true, false);
    lh_edges_edge(&e, 2, 90u, false, true);  /* fall, and an edge before it was lost */
    LH_CHECK_EQ(e.stats.overcaptures, 1);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 16), 0);
    lh_edges_edge(&e, 2, 95u, true, true);   /* lost edge, now high: new pulse from 95 */
    lh_edges_edge(&e, 2, 99u, false, false);
    LH_CHECK_EQ(lh_ring_pop(&ring, out, 16), 1);
    LH_CHECK_EQ(out[0].rise, 95u);
    uint32_t edges = e.stats.edges;
    lh_edges_edge(&e, 3, 1u, true, false);
    LH_CHECK_EQ(e.stats.edges, edges);
    LH_CHECK_EQ(e.stats.pulses, 8);
}

static void test_ring_full_through_edges(void)
{
    lh_edges_t e;
    lh_ring_init(&ring);
    lh_edges_init(&e, &ring, 1);
    for (uint32_t i = 0; i < LH_RING_CAP + 10u; i++) {
        lh_edges_edge(&e, 0, 100u * i, true, false);
        lh_edges_edge(&e, 0, 100u * i + 50u, false, false);
    }
    LH_CHECK_EQ(e.stats.pulses, LH_RING_CAP + 10u);
    LH_CHECK_EQ(lh_ring_overflows(&ring), 10);
    LH_CHECK_EQ(lh_ring_count(&ring), LH_RING_CAP);
}

int main(void)
{
    lh_test_begin("test_ring");
    test_fifo_and_overflow();
    test_index_wrap();
    test_edges();
    test_ring_full_through_edges();
    return lh_test_end("test_ring");
}
