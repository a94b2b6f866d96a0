/* lh_flash.c - merge the copies of one sync flash seen on several photodiodes.
 * Flash time = earliest rise, length = longest copy (their falling edges line up; a weak
 * copy rises late), libsurvive's rule.  A flash closes when a pulse rises more than
 * th.merge after its first copy (lh_events) or at flush. */
#include "lh_internal.h"

void lh_flash_close(lh_decoder_t *d)
{
    if (!d->flash_open)
        return;
    d->flash_open = false;
    d->stats.flashes++;
    int code = lh_sync_code(d, d->fa.width);
    if (code < 0) {
        d->stats.flashes_bad_code++;
        return;
    }
    lh_flash_t f = {.t = d->fa.t, .code = (uint8_t)code};
    lh_lock_on_flash(d, &f);
}

void lh_flash_add(lh_decoder_t *d, const lh_pulse_t *p)
{
    /* pulses come in rise order, so the first copy has the earliest rise */
    if (!d->flash_open) {
        d->flash_open = true;
        d->fa.t = p->rise;
        d->fa.width = p->width;
        d->fa.n = 1;
        lh_events_update(d);
        return;
    }
    if (p->width > d->fa.width)
        d->fa.width = p->width;
    if (d->fa.n < 255u)
        d->fa.n++;
}
