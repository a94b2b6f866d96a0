/* lh_classify.c - the width classes of a released pulse (rising-edge order) other than a
 * sweep (which lh_reorder.c hands straight to lh_sweep_add), the sync code, and the time
 * events that released pulses drive: the open flash closes, the open slot closes.
 * Every pulse ends in exactly one counter. */
#include "lh_internal.h"

int lh_sync_code(const lh_decoder_t *d, uint32_t width)
{
    const uint32_t *e = d->th.code_edge;
    if (width < e[0])
        return -1;
    /* largest k in 1..7 with e[k] <= width, else 0 (the edges ascend): binary search */
    int k = 0;
    if (width >= e[4])
        k = 4;
    if (width >= e[k + 2])
        k += 2;
    if (width >= e[k + 1])
        k += 1;
    return k;   /* up to the ambient limit (7000 at 48 MHz) reads as 7 */
}

void lh_process_other(lh_decoder_t *d, const lh_pulse_t *p)
{
    const uint32_t w = p->width;
    if (p->flags & LH_PULSE_F_MERGED) {
        lh_flash_add(d, p);   /* sync copies, counted on arrival */
    } else if ((p->flags & LH_PULSE_F_WIDTH_SATURATED) || w >= d->th.ambient_min) {
        d->stats.ambient++;
    } else if (w >= d->th.sync_min) {
        d->stats.sync_copies++;   /* not reached: copies are merged in the window */
        lh_flash_add(d, p);
    } else if (w < d->th.noise_max) {
        d->stats.noise++;
    } else if (!d->locked) {
        d->stats.sweeps_unlocked++;   /* not reached: lh_reorder.c takes sweeps */
    } else {
        lh_sweep_add(d, p->rise, w, p->channel);
    }
}

/* The time of the next event: th.merge past the open flash's first copy, or the open
 * slot's end (slot_t + slot - place_tol), whichever comes first.  Without either, half a
 * counter turn ahead (a spurious event only re-checks). */
void lh_events_update(lh_decoder_t *d)
{
    uint32_t ev = d->last_released + 0x7FFFFFFFu;
    if (d->locked)
        ev = d->slot_t + d->th.next_slot;
    if (d->flash_open) {
        const uint32_t f = d->fa.t + d->th.merge + 1u;
        if (!d->locked || lh_sd(f, ev) < 0)
            ev = f;
    }
    d->t_ev = ev;
}

/* A released pulse rising at t reached t_ev (releases are in rise order). */
void lh_events(lh_decoder_t *d, uint32_t t)
{
    if (d->flash_open && t - d->fa.t > d->th.merge)
        lh_flash_close(d);
    if (d->locked && lh_sd(t, d->slot_t) >= (int32_t)d->th.next_slot)
        lh_lock_tick(d, t);
    lh_events_update(d);
}
