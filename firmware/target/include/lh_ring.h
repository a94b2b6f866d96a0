/*
 * lh_ring.h - lock-free single-producer / single-consumer ring of pulse records.
 *
 * Producer: the capture ISRs.  All capture IRQs (TIM2..TIM5) run at ONE NVIC preemption
 * priority, so they never preempt each other and together form a single producer.
 * Consumer: the main loop.  Neither side ever blocks or disables interrupts.
 *
 * head and tail are free-running 32-bit counters (wrapping is harmless because the capacity
 * is a power of two dividing 2^32); the slot is index & (LH_RING_CAP - 1).  The producer
 * writes the record, then publishes head with release order; the consumer reads head with
 * acquire order, copies the record, then publishes tail with release order.  On the
 * single-core Cortex-M4 the atomics compile to plain loads/stores plus DMB barriers.
 *
 * Full ring: the new record is dropped and `overflows` counted (never silent); the records
 * already queued are kept, so the consumer sees an unbroken prefix.
 */
#ifndef LH_RING_H
#define LH_RING_H

#include <stdatomic.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "lh_wire.h"

#ifndef LH_RING_CAP
#define LH_RING_CAP 512u /* records; 4 KiB; ~95 ms of 15 channels at 5400 pulses/s */
#endif
_Static_assert((LH_RING_CAP & (LH_RING_CAP - 1u)) == 0u, "LH_RING_CAP must be a power of two");
_Static_assert(LH_RING_CAP >= 2u && LH_RING_CAP <= 0x80000000u, "LH_RING_CAP range");
_Static_assert(sizeof(lh_pulse_t) == LH_PULSE_RECORD_SIZE, "pulse record is 8 bytes");

typedef struct {
    atomic_uint_least32_t head;      /* written by the producer only */
    atomic_uint_least32_t tail;      /* written by the consumer only */
    atomic_uint_least32_t overflows; /* written by the producer only */
    atomic_uint_least32_t pushed;    /* records accepted (producer only) */
    lh_pulse_t slot[LH_RING_CAP];
} lh_ring_t;

void lh_ring_init(lh_ring_t *r);

/* Producer side.  Returns false (and counts an overflow) if the ring is full. */
bool lh_ring_push(lh_ring_t *r, const lh_pulse_t *p);

/* Consumer side.  pop copies up to max records, oldest first; returns how many. */
size_t lh_ring_pop(lh_ring_t *r, lh_pulse_t *out, size_t max);
size_t lh_ring_count(lh_ring_t *r);   /* records waiting (consumer's view) */
uint32_t lh_ring_overflows(lh_ring_t *r);
uint32_t lh_ring_pushed(lh_ring_t *r);

#endif /* LH_RING_H */
