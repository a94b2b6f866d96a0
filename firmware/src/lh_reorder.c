/* lh_reorder.c - put pulse records back in rising-edge order.
 *
 * Records arrive when their falling edge is captured, so a long pulse (a sync copy) comes
 * after shorter ones that rose later, and a host link may shuffle channels a little.  The
 * window is a ring buffer sorted by rise; a pulse is released once the newest rise is more
 * than th.reorder_w past it.  A record older than the last released one is late (counted,
 * dropped); a full window releases its oldest early (counted, not lost). */
#include "lh_internal.h"

static void lh_reorder_release_head(lh_decoder_t *d)
{
    lh_pulse_t p = d->rw[d->rw_head];
    d->rw_head = (uint16_t)((d->rw_head + 1u) & (LH_REORDER_CAP - 1u));
    d->rw_count--;
    d->last_released = p.rise;
    d->released_any = true;
    lh_process_pulse(d, &p);
}

void lh_reorder_insert(lh_decoder_t *d, const lh_pulse_t *p)
{
    lh_pulse_t q = *p;
    q.rise &= d->mask;
    if (d->released_any && lh_sdiff(d, q.rise, d->last_released) < 0) {
        /* Behind the last released pulse: late, unless it is behind by more than a quarter
         * of the counter range, which only a gap in the stream (stations off, receiver
         * covered) longer than half the range produces: then start afresh. */
        if (lh_tdiff(d, d->last_released, q.rise) <= (d->half >> 1)) {
            d->stats.late++;
            return;
        }
        lh_reorder_drain(d);
        lh_flash_close(d);
        lh_lock_lose(d);   /* the slot pattern cannot be carried across the gap */
        d->rw_started = false;
        d->released_any = false;
    }
    q.flags &= LH_PULSE_F_WIDTH_SATURATED;
    if (!(q.flags & LH_PULSE_F_WIDTH_SATURATED) && q.width >= d->th.sync_min &&
        q.width < d->th.ambient_min) {
        /* a sync copy: the copies of one flash arrive together (their falling edges line
         * up), so merge it into its flash's entry if that is still in the window */
        d->stats.sync_copies++;
        unsigned j = (d->rw_head + d->rw_count) & (LH_REORDER_CAP - 1u);
        for (unsigned n = d->rw_count; n > 0u; n--) {
            j = (j - 1u) & (LH_REORDER_CAP - 1u);
            lh_pulse_t *e = &d->rw[j];
            int32_t dt = lh_sdiff(d, q.rise, e->rise);
            if (dt > (int32_t)d->th.merge)
                break;
            if ((e->flags & LH_PULSE_F_MERGED) && dt >= -(int32_t)d->th.merge) {
                if (q.width > e->width)
                    e->width = q.width;
                if (dt < 0) {   /* earlier rise: the entry moves back to its place */
                    e->rise = q.rise;
                    for (unsigned k = n - 1u; k > 0u; k--) {
                        unsigned prev = (j - 1u) & (LH_REORDER_CAP - 1u);
                        if (lh_sdiff(d, d->rw[prev].rise, d->rw[j].rise) <= 0)
                            break;
                        lh_pulse_t x = d->rw[prev];
                        d->rw[prev] = d->rw[j];
                        d->rw[j] = x;
                        j = prev;
                    }
                }
                return;   /* newest unchanged: the merged copy rose no later than newest */
            }
        }
        q.flags |= LH_PULSE_F_MERGED;
    }
    if (d->rw_count >= LH_REORDER_CAP) {
        d->stats.reorder_overflow++;
        lh_reorder_release_head(d);
        /* the early release may have overtaken this pulse */
        if (lh_sdiff(d, q.rise, d->last_released) < 0) {
            d->stats.late++;
            return;
        }
    }
    /* insertion from the tail: usually zero or one step */
    unsigned i = (d->rw_head + d->rw_count) & (LH_REORDER_CAP - 1u);
    unsigned n = d->rw_count;
    while (n > 0u) {
        unsigned prev = (i - 1u) & (LH_REORDER_CAP - 1u);
        if (lh_sdiff(d, d->rw[prev].rise, q.rise) <= 0)
            break;
        d->rw[i] = d->rw[prev];
        i = prev;
        n--;
    }
    d->rw[i] = q;
    d->rw_count++;
    if (!d->rw_started || lh_sdiff(d, q.rise, d->newest) > 0)
        d->newest = q.rise;
    d->rw_started = true;
    while (d->rw_count > 0u && lh_tdiff(d, d->newest, d->rw[d->rw_head].rise) > d->th.reorder_w)
        lh_reorder_release_head(d);
}

void lh_reorder_drain(lh_decoder_t *d)
{
    while (d->rw_count > 0u)
        lh_reorder_release_head(d);
}
