/* lh_classify.c - the width classes of a released pulse (rising-edge order) other than a
 * sweep or a flash entry (which lh_reorder.c hands straight to lh_sweep_add and
 * lh_flash_add), and the sync code (inline in lh_internal.h, lh_sync_code_at).  The time
 * events that released pulses drive (the open flash closes, the open slot closes) are in
 * lh_lock.c.  Every pulse ends in exactly one counter. */
#include "lh_internal.h"

int lh_sync_code(const lh_decoder_t *d, uint32_t width) { return lh_sync_code_at(d, width); }

void lh_process_other(lh_decoder_t *d, const lh_pulse_t *p)
{
    const uint32_t w = p->width;
    if ((p->flags & LH_PULSE_F_WIDTH_SATURATED) || w >= d->th.ambient_min) {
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
