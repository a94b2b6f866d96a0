/* lh_reorder.c - the per-pulse entry (lh_decoder_push): counter unwrapping, the rising-edge
 * reorder window, and the dispatch of released pulses.
 *
 * Internal time: with counter_bits < 32 each record's counter value is unwrapped against
 * the previous record's (signed difference modulo the counter), so every later
 * difference is one 32-bit subtraction and no comparison masks; internal time agrees
 * with the counter modulo 2^counter_bits, outputs are masked back.  With 32 bits the
 * internal time is the counter itself.
 *
 * Records arrive when their falling edge is captured, so a long pulse (a sync copy) comes
 * after shorter ones that rose later, and a host link may shuffle channels a little.  The
 * window is a ring buffer sorted by rise; a pulse is released once the newest rise is more
 * than th.reorder_w past it.  A record older than the last released one is late (counted,
 * dropped); a full window releases its oldest early (counted, not lost).  Sync copies of
 * one flash merge on arrival into one entry (earliest rise, longest width); the newest
 * such entry is remembered (rw_fi), so a copy merges without a search.
 *
 * Sweep pulses skip the window when that cannot change anything (the common case, so the
 * window holds little but flashes): no flash entry is held (the pulses held are sweeps of
 * the same slot, noise or ambient, none of which changes the state a sweep sees, and
 * candidates of one slot do not depend on their order), the open slot does not end before
 * the pulse, and an open flash has either no copy left to come or is not yet due to
 * close.  The open flash closes at the sweep when the sweep rose more than th.merge +
 * th.reorder_w after it: a copy of that flash arriving later would be more than the
 * window late.  Otherwise the sweep takes the window like any pulse. */
#include "lh_internal.h"

/* LH_REFERENCE_PATH=1: every pulse takes lh_push_general, and lh_push_general itself
 * neither merges through the cached newest flash entry (rw_fi) nor appends at the tail:
 * copies search the window (lh_merge_search), records are inserted by lh_insert_slow.
 * The window bypass of a sweep is the decoder's rule (DECODER.md, "Reorder") and stays,
 * written once, in lh_push_general.  Only the oracle builds this (tests/host/lh_diff.c,
 * fuzz/fuzz_diff.c): it must give what the default build gives, bit for bit. */
#ifndef LH_REFERENCE_PATH
#define LH_REFERENCE_PATH 0
#endif

#define LH_RW_MASK (LH_REORDER_CAP - 1u)

/* Release the oldest entry and hand it to its stage: sweep pulses to lh_sweep_add, flash
 * entries to lh_flash_add, the rest to lh_process_other (lh_classify.c). */
static LH_ALWAYS_INLINE void lh_release_head(lh_decoder_t *d)
{
    const uint32_t h = d->rw_head;
    const lh_pulse_t p = d->rw[h & LH_RW_MASK];
    d->rw_head = h + 1u;
    d->last_released = p.rise;
    d->released_any = true;
    if (lh_sd(p.rise, d->t_ev) >= 0)
        lh_events(d, p.rise);   /* the open flash or the open slot closes first */
    if (p.flags == 0u && (uint32_t)p.width - d->th.noise_max < d->th.sweep_span) {
        if (d->locked)
            lh_sweep_add(d, p.rise, p.width, p.channel);
        else
            d->stats.sweeps_unlocked++;
        return;
    }
    if (p.flags & LH_PULSE_F_MERGED) {
        d->rw_nflash--;
        if ((h & LH_RW_MASK) == d->rw_fi)
            d->rw_fi_ok = false;
        lh_flash_add(d, &p);   /* its copies were counted on arrival */
        return;
    }
    lh_process_other(d, &p);
}

static LH_NOINLINE void lh_release_one(lh_decoder_t *d) { lh_release_head(d); }

void lh_reorder_drain(lh_decoder_t *d)
{
    while (d->rw_head != d->rw_tail)
        lh_release_one(d);
}

/* A record behind the last released one: late (true), unless it is behind by more than a
 * quarter of the counter range, which only a gap in the stream (stations off, receiver
 * covered) longer than half the range produces: then start afresh (false). */
static LH_NOINLINE bool lh_behind(lh_decoder_t *d, uint32_t t)
{
    if (!d->released_any)
        return false;
    if (d->last_released - t <= d->quarter) {
        d->stats.late++;
        return true;
    }
    lh_reorder_drain(d);
    lh_flash_close(d);
    lh_lock_lose(d);   /* the slot pattern cannot be carried across the gap */
    d->rw_started = false;
    d->released_any = false;
    lh_events_update(d);
    return false;
}

static LH_NOINLINE uint32_t lh_unwrap(lh_decoder_t *d, uint32_t raw)
{
    const uint32_t s = d->shift;
    const uint32_t t = d->ext_last + (uint32_t)((int32_t)((raw - d->raw_last) << s) >> s);
    d->raw_last = raw;
    d->ext_last = t;
    return t;
}

/* The width classes the window tells apart (a saturated record is neither). */
static inline bool lh_is_sweep(const lh_decoder_t *d, uint32_t w, unsigned flags)
{
    return !(flags & LH_PULSE_F_WIDTH_SATURATED) && w - d->th.noise_max < d->th.sweep_span;
}

static inline bool lh_is_copy(const lh_decoder_t *d, uint32_t w, unsigned flags)
{
    return !(flags & LH_PULSE_F_WIDTH_SATURATED) && w - d->th.sync_min < d->th.sync_span;
}

/* A copy rising at t belongs to the flash entry rising at `rise`: within th.merge. */
static inline bool lh_in_reach(const lh_decoder_t *d, uint32_t rise, uint32_t t)
{
    return t - rise + d->th.merge <= 2u * d->th.merge;
}

/* rw_fi_ok holds only while rw_fi is the LAST merged entry of the window: a copy in reach
 * of it is then the one lh_merge_search finds first (scanning from the tail), so the
 * cached merge agrees with the search.  `last`: no merged entry lies after ring index j. */
static inline void lh_fi_set(lh_decoder_t *d, unsigned j, bool last)
{
    d->rw_fi = j;
    d->rw_fi_ok = last;
}

/* The merged entry at ring index j took a copy rising earlier (t): move it back to its
 * place (pos = entries before it); `last` as in lh_fi_set, before the move. */
static LH_NOINLINE void lh_merge_earlier(lh_decoder_t *d, unsigned j, uint32_t t, bool last)
{
    d->rw[j].rise = t;
    for (unsigned pos = (j - d->rw_head) & LH_RW_MASK; pos > 0u; pos--) {
        const unsigned prev = (j - 1u) & LH_RW_MASK;
        if (lh_sd(d->rw[prev].rise, t) <= 0)
            break;
        const lh_pulse_t x = d->rw[prev];
        if (x.flags & LH_PULSE_F_MERGED)
            last = false;   /* passed another flash entry */
        d->rw[prev] = d->rw[j];
        d->rw[j] = x;
        j = prev;
    }
    lh_fi_set(d, j, last);
}

/* A copy (rise t, width w) into the flash entry at ring index j, which is in reach. */
static LH_ALWAYS_INLINE void lh_merge_into(lh_decoder_t *d, unsigned j, uint32_t t, uint32_t w,
                                           bool last)
{
    lh_pulse_t *e = &d->rw[j];
    if (w > e->width)
        e->width = (uint16_t)w;
    d->stats.sync_copies++;
    if (lh_sd(t, e->rise) >= 0) {
        lh_fi_set(d, j, last);
    } else if (j == (d->rw_head & LH_RW_MASK) || lh_sd(d->rw[(j - 1u) & LH_RW_MASK].rise, t) <= 0) {
        e->rise = t;   /* earlier, and still in order: keeps its place */
        lh_fi_set(d, j, last);
    } else {
        lh_merge_earlier(d, j, t, last);
    }
}

/* The cached merge: a copy in reach of the newest flash entry (rw_fi_ok) joins it.  True:
 * merged.  The window's fast paths change none of their own conditions here (a flash
 * entry is held, so fast_span stays 0; rw_fi_ok stays). */
static LH_ALWAYS_INLINE bool lh_merge_newest(lh_decoder_t *d, uint32_t t, uint32_t w)
{
    if (!lh_in_reach(d, d->rw[d->rw_fi].rise, t))
        return false;
    lh_merge_into(d, d->rw_fi, t, w, true);
    return true;
}

/* A sync copy: the latest-rising flash entry within th.merge of t, searched from the
 * tail back, down to th.merge before t.  False: no entry (the copy starts one). */
static LH_NOINLINE bool lh_merge_search(lh_decoder_t *d, uint32_t t, uint32_t w)
{
    const int32_t mg = (int32_t)d->th.merge;
    bool last = true;   /* no flash entry after i */
    for (uint32_t i = d->rw_tail; i != d->rw_head;) {
        i--;
        const lh_pulse_t *e = &d->rw[i & LH_RW_MASK];
        const int32_t dt = lh_sd(t, e->rise);
        if (dt > mg)
            break;
        if (!(e->flags & LH_PULSE_F_MERGED))
            continue;
        if (dt < -mg) {
            last = false;
            continue;
        }
        lh_merge_into(d, i & LH_RW_MASK, t, w, last);
        return true;
    }
    return false;
}

/* A record rising at t goes to the window's tail: room, and nothing held rose later. */
static inline bool lh_at_tail(const lh_decoder_t *d, uint32_t t)
{
    const uint32_t tail = d->rw_tail;
    return tail - d->rw_head < LH_REORDER_CAP &&
           (tail == d->rw_head || lh_sd(d->rw[(tail - 1u) & LH_RW_MASK].rise, t) <= 0);
}

/* Write a record at ring position i, the free place at its rise (the tail, or the gap
 * lh_insert_slow opened); a flash entry (fl LH_PULSE_F_MERGED) counts its first copy and
 * becomes the cached one, `last` as in lh_fi_set. */
static LH_ALWAYS_INLINE void lh_store(lh_decoder_t *d, uint32_t i, uint32_t t, uint32_t w,
                                      unsigned ch, unsigned fl, bool last)
{
    lh_pulse_t *e = &d->rw[i & LH_RW_MASK];
    e->rise = t;
    e->width = (uint16_t)w;
    e->channel = (uint8_t)ch;
    e->flags = (uint8_t)fl;
    d->rw_tail++;
    if (fl & LH_PULSE_F_MERGED) {
        lh_fi_set(d, i & LH_RW_MASK, last);
        d->rw_nflash++;
        d->stats.sync_copies++;
    }
}

/* Store a record at the tail (lh_at_tail): nothing after it. */
static LH_ALWAYS_INLINE void lh_append(lh_decoder_t *d, uint32_t t, uint32_t w, unsigned ch,
                                       unsigned fl)
{
    lh_store(d, d->rw_tail, t, w, ch, fl, true);
}

/* Insert a record anywhere, also into a full window.  False: late. */
static LH_NOINLINE bool lh_insert_slow(lh_decoder_t *d, uint32_t t, uint32_t w, unsigned ch,
                                       unsigned fl)
{
    if (d->rw_tail - d->rw_head >= LH_REORDER_CAP) {
        d->stats.reorder_overflow++;
        lh_release_one(d);
        /* the early release may have overtaken this pulse */
        if (lh_sd(t, d->last_released) < 0) {
            d->stats.late++;
            return false;
        }
    }
    uint32_t i = d->rw_tail;
    bool last = true;   /* no flash entry after the new one */
    while (i != d->rw_head) {
        const unsigned prev = (i - 1u) & LH_RW_MASK;
        if (lh_sd(d->rw[prev].rise, t) <= 0)
            break;
        d->rw[i & LH_RW_MASK] = d->rw[prev];
        if (d->rw[prev].flags & LH_PULSE_F_MERGED)
            last = false;
        if (d->rw_fi == prev)
            d->rw_fi = i & LH_RW_MASK;
        i--;
    }
    lh_store(d, i, t, w, ch, fl, last);
    return true;
}

/* Release what the window holds past th.reorder_w behind the newest rise. */
static LH_NOINLINE void lh_release_due(lh_decoder_t *d)
{
    while (d->rw_head != d->rw_tail &&
           d->newest - d->rw[d->rw_head & LH_RW_MASK].rise > d->th.reorder_w)
        lh_release_head(d);
}

/* A record rising at t was taken: the newest rise, and the release of what is due.  True
 * if something was released. */
static LH_ALWAYS_INLINE bool lh_newest_and_release(lh_decoder_t *d, uint32_t t)
{
    if (lh_sd(t, d->newest) > 0 || !d->rw_started) {
        d->newest = t;
        d->rw_started = true;
    }
    if (d->rw_head != d->rw_tail &&
        d->newest - d->rw[d->rw_head & LH_RW_MASK].rise > d->th.reorder_w) {
        lh_release_due(d);
        return true;
    }
    return false;
}

/* The window bypass of a sweep rising at t (the rule above): no flash entry held, not past
 * the open slot's end, and the open flash (if any) either has copies to come or is due
 * to close by more than a window. */
static inline bool lh_bypass_ok(const lh_decoder_t *d, uint32_t t)
{
    return d->rw_nflash == 0u &&
           (!d->locked || lh_sd(t, d->slot_t) < (int32_t)d->th.next_slot) &&
           (!d->flash_open || t - d->fa.t <= d->th.merge ||
            t - d->fa.t > d->th.merge + d->th.reorder_w);
}

static LH_ALWAYS_INLINE void lh_sweep_bypass(lh_decoder_t *d, uint32_t t, uint32_t w, unsigned ch)
{
    if (d->flash_open && t - d->fa.t > d->th.merge)
        lh_events(d, t);   /* closes the flash (and the slot only if the flash moved its end
                            * before t, as a release would) */
    if (d->locked)
        lh_sweep_add(d, t, w, ch);
    else
        d->stats.sweeps_unlocked++;
    (void)lh_newest_and_release(d, t);
}

/* The general path: every case, internal time t. */
static LH_NOINLINE void lh_push_general(lh_decoder_t *d, uint32_t t, const lh_pulse_t *p)
{
    if (lh_sd(t, d->last_released) < 0 && lh_behind(d, t))
        return;
    const unsigned ch = p->channel;
    const uint32_t w = p->width;
    unsigned fl = p->flags & LH_PULSE_F_WIDTH_SATURATED;
    if (lh_is_sweep(d, w, fl)) {
        if (lh_bypass_ok(d, t)) {
            lh_sweep_bypass(d, t, w, ch);
            return;
        }
    } else if (lh_is_copy(d, w, fl)) {
        /* merge it into its flash's entry: the cached newest, else by search */
        if (!LH_REFERENCE_PATH && d->rw_fi_ok && lh_merge_newest(d, t, w))
            return;   /* newest unchanged, as for every merged copy */
        if (d->rw_nflash > (d->rw_fi_ok && !LH_REFERENCE_PATH ? 1u : 0u) &&
            lh_merge_search(d, t, w))
            return;
        fl = LH_PULSE_F_MERGED;   /* the first copy of a flash: a new entry */
    }
    if (!LH_REFERENCE_PATH && lh_at_tail(d, t))
        lh_append(d, t, w, ch, fl);
    else if (!lh_insert_slow(d, t, w, ch, fl))
        return;
    (void)lh_newest_and_release(d, t);
}

/* The fast path's condition, recomputed after every pulse that took the other paths (and
 * at init and flush; the fast path changes none of its inputs but `newest`, which it keeps
 * within the bound below): a sweep rising at t takes it iff t - last_released < fast_span,
 * which holds only where lh_push_general takes its bypass and releases nothing: locked
 * with a usable reference, no flash open or held, no unwrapping, t not behind the last
 * released pulse, before the open slot's end (slot_t + next_slot) and, if the window
 * holds pulses (sweeps of this slot, noise), no later than th.reorder_w past its oldest
 * (so that none is due).  All distances are kept below 2^30, where the unsigned range
 * check agrees with the signed comparisons of lh_push_general. */
void lh_fast_update(lh_decoder_t *d)
{
    uint32_t span = 0;
    const uint32_t lr = d->last_released;
    if (d->locked && d->ref_ok && !d->flash_open && d->rw_nflash == 0u && d->rw_started &&
        d->shift == 0u) {
        const uint32_t end = d->slot_t + d->th.next_slot;
        if (lh_sd(end, lr) >= 0)
            span = end - lr;   /* < 2^31 */
        if (d->rw_head != d->rw_tail) {
            const uint32_t h = d->rw[d->rw_head & LH_RW_MASK].rise;
            const uint32_t b = h - lr, w = d->th.reorder_w;
            if (b < 0x40000000u && w < 0x40000000u && d->newest - h <= w) {
                if (b + w + 1u < span)
                    span = b + w + 1u;
            } else {
                span = 0;
            }
        }
    }
    d->fast_span = span;
    d->fast_copy = d->rw_fi_ok && d->shift == 0u;
}

/* A flash's release without the general path's generic tests: the window holds one
 * entry, the flash entry E, and a sweep or the first copy of another flash (not in reach
 * of E) rises at or after E and at least th.reorder_w behind the newest rise: it goes to
 * the tail (lh_append), E is due and released (lh_release_head: time events, then E joins
 * the open flash), the new entry is not due.  Exactly lh_push_general's steps in that
 * state; t is not behind the last released pulse, no unwrapping, not saturated.  True:
 * handled. */
static LH_ALWAYS_INLINE bool lh_push_fused(lh_decoder_t *d, const lh_pulse_t *p, bool sweep)
{
    const uint32_t t = p->rise, w = p->width;
    const uint32_t h = d->rw_head;
    if (d->rw_nflash != 1u || d->rw_tail - h != 1u || !d->rw_fi_ok ||
        d->rw_fi != (h & LH_RW_MASK) || !d->rw_started)
        return false;
    const uint32_t e = d->rw[h & LH_RW_MASK].rise;
    if (lh_sd(e, t) > 0)
        return false;   /* not at the tail */
    unsigned fl = 0;
    if (!sweep) {
        if (!lh_is_copy(d, w, 0u) || lh_in_reach(d, e, t))
            return false;   /* noise, ambient, or a copy of E */
        fl = LH_PULSE_F_MERGED;
    }
    const uint32_t nw = lh_sd(t, d->newest) > 0 ? t : d->newest;
    if (nw - e <= d->th.reorder_w || nw - t > d->th.reorder_w)
        return false;   /* E not due, or the new entry due too */
    lh_append(d, t, w, p->channel, fl);
    d->newest = nw;
    lh_release_head(d);
    /* lh_fast_update: a flash is open now */
    d->fast_span = 0;
    d->fast_copy = d->rw_fi_ok;
    return true;
}

/* What the inline fast paths of lh_decoder_push do not take. */
static LH_NOINLINE void lh_push_other(lh_decoder_t *d, const lh_pulse_t *p)
{
    uint32_t t = p->rise;
    if (d->shift) {
        t = lh_unwrap(d, t);
    } else if (!(p->flags & LH_PULSE_F_WIDTH_SATURATED) && lh_sd(t, d->last_released) >= 0) {
        const bool sweep = lh_is_sweep(d, p->width, 0u);
        if (lh_push_fused(d, p, sweep))
            return;
        if (sweep && lh_bypass_ok(d, t)) {
            /* lh_push_general's bypass, without its tests (the flash closes here) */
            lh_sweep_bypass(d, t, p->width, p->channel);
            lh_fast_update(d);
            return;
        }
    }
    lh_push_general(d, t, p);
    lh_fast_update(d);
}

void lh_decoder_push(lh_decoder_t *d, const lh_pulse_t *p)
{
    d->stats.pulses_in++;
    const unsigned ch = p->channel;
    if (ch >= d->cfg.n_channels) {
        d->stats.bad_channel++;
        return;
    }
    if (LH_REFERENCE_PATH) {
        lh_push_general(d, d->shift ? lh_unwrap(d, p->rise) : p->rise, p);
        return;
    }
    const uint32_t t = p->rise;
    const uint32_t w = p->width;
    if (lh_is_sweep(d, w, p->flags) && t - d->last_released < d->fast_span) {
        /* the bypass where it releases nothing: a candidate of the open slot */
        lh_sweep_cand(d, t, w, ch, 0xFFFFFFFFu);   /* no unwrapping: the counter is 32 bits */
        if (lh_sd(t, d->newest) > 0)
            d->newest = t;
        return;
    }
    if (lh_is_copy(d, w, p->flags) && lh_sd(t, d->last_released) >= 0) {
        if (d->fast_copy) {
            if (lh_merge_newest(d, t, w))
                return;
        } else if (d->rw_nflash == 0u && d->shift == 0u && lh_at_tail(d, t)) {
            /* the first copy of a flash with no flash entry held (no cache, no search) */
            lh_append(d, t, w, ch, LH_PULSE_F_MERGED);
            if (lh_newest_and_release(d, t)) {
                lh_fast_update(d);
            } else {
                d->fast_span = 0;      /* a flash entry is held */
                d->fast_copy = true;   /* rw_fi_ok, no unwrapping */
            }
            return;
        }
    }
    lh_push_other(d, p);
}
