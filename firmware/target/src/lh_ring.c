/* lh_ring.c - SPSC pulse ring; the protocol is described in lh_ring.h. */
#include "lh_ring.h"

void lh_ring_init(lh_ring_t *r)
{
    atomic_init(&r->head, 0u);
    atomic_init(&r->tail, 0u);
    atomic_init(&r->overflows, 0u);
    atomic_init(&r->pushed, 0u);
}

bool lh_ring_push(lh_ring_t *r, const lh_pulse_t *p)
{
    uint32_t head = atomic_load_explicit(&r->head, memory_order_relaxed);
    uint32_t tail = atomic_load_explicit(&r->tail, memory_order_acquire);
    if ((uint32_t)(head - tail) >= LH_RING_CAP) {
        uint32_t n = atomic_load_explicit(&r->overflows, memory_order_relaxed);
        atomic_store_explicit(&r->overflows, n + 1u, memory_order_relaxed);
        return false;
    }
    r->slot[head & (LH_RING_CAP - 1u)] = *p;
    atomic_store_explicit(&r->head, head + 1u, memory_order_release);
    uint32_t n = atomic_load_explicit(&r->pushed, memory_order_relaxed);
    atomic_store_explicit(&r->pushed, n + 1u, memory_order_relaxed);
    return true;
}

size_t lh_ring_pop(lh_ring_t *r, lh_pulse_t *out, size_t max)
{
    uint32_t tail = atomic_load_explicit(&r->tail, memory_order_relaxed);
    uint32_t head = atomic_load_explicit(&r->head, memory_order_acquire);
    uint32_t avail = head - tail;
    size_t n = avail < max ? avail : max;
    for (size_t i = 0; i < n; i++) {
        out[i] = r->slot[(tail + (uint32_t)i) & (LH_RING_CAP - 1u)];
    }
    atomic_store_explicit(&r->tail, tail + (uint32_t)n, memory_order_release);
    return n;
}

size_t lh_ring_count(lh_ring_t *r)
{
    uint32_t tail = atomic_load_explicit(&r->tail, memory_order_relaxed);
    uint32_t head = atomic_load_explicit(&r->head, memory_order_acquire);
    return (size_t)(head - tail);
}

uint32_t lh_ring_overflows(lh_ring_t *r)
{
    return atomic_load_explicit(&r->overflows, memory_order_relaxed);
}

uint32_t lh_ring_pushed(lh_ring_t *r)
{
    return atomic_load_explicit(&r->pushed, memory_order_relaxed);
}
