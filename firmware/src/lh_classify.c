/* lh_classify.c - sort a pulse (in rising-edge order) by its width: noise, sweep, sync
 * copy, ambient; then hand it to its stage.  Every pulse ends in exactly one counter. */
#include "lh_internal.h"

int lh_sync_code(const lh_decoder_t *d, uint32_t width)
{
    if (width < d->th.code_edge[0])
        return -1;
    int k = 0;
    while (k < 7 && width >= d->th.code_edge[k + 1])
        k++;
    return k;   /* up to the ambient limit (7000 at 48 MHz) reads as 7 */
}

void lh_process_pulse(lh_decoder_t *d, const lh_pulse_t *p)
{
    const uint32_t t = p->rise;
    if (d->flash_open && lh_tdiff(d, t, d->fa.t) > d->th.merge)
        lh_flash_close(d);
    if (d->locked && lh_sdiff(d, t, d->slot_t) >= (int32_t)d->th.next_slot)
        lh_lock_tick(d, t);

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
        d->stats.sweeps_unlocked++;
    } else {
        lh_sweep_add(d, p);
    }
}
