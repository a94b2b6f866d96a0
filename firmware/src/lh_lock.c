/* lh_lock.c - place flashes in the slot pattern.
 *
 * Unlocked: look for a slot group (n_stations flashes spaced th.station_dt, same axis bit,
 * exactly one with skip = 0) and lock on LH_LOCK_GROUPS such groups one slot apart with the
 * axis toggled.  Mode A (n_stations = 1): LH_LOCK_GROUPS_MODE_A sweeping flashes one slot
 * apart, axis toggling.  Locked: the open slot starts at slot_t (station 0's flash time);
 * a flash within th.place_tol of slot_t + j * station_dt is station j's, and moves slot_t
 * by a quarter of its error (phase tracking, drift).  A slot closes when time reaches the
 * next slot's window; LH_LOCK_LOSS_SLOTS slots in a row without a placed flash lose lock.
 * Nothing is ever placed from a guess.  Distances are unsigned range checks (lh_near), so
 * no tick difference can overflow (fuzzer, firmware/fuzz/regressions). */
#include <string.h>

#include "lh_internal.h"

void lh_slot_reset(lh_decoder_t *d)
{
    d->placed = 0;
    d->sweeper = -1;
    d->slot_bad = false;
    d->ref_ok = false;
    d->ref_extrap = false;
    d->ch_mask = 0;
    d->cand_sum = 0;
    d->cand_ch = 0;
    d->cand_extra = 0;
}

/* The open slot's candidates cannot be resolved (no usable reference): count them. */
void lh_slot_drop_candidates(lh_decoder_t *d)
{
    d->stats.sweeps_no_station += d->cand_ch + d->cand_extra;
    d->ch_mask = 0;
}

/* The sweeping station's flash time for the open slot: measured if its flash was placed;
 * else, when its partner's skip flash names it, its last measured flash plus whole nominal
 * slots (libsurvive's convention), at most LH_EXTRAP_MAX_SLOTS back. */
static LH_ALWAYS_INLINE void lh_slot_update_ref(lh_decoder_t *d)
{
    d->ref_ok = false;
    d->ref_extrap = false;
    if (d->sweeper < 0 || d->slot_bad)
        return;
    const unsigned s = (unsigned)d->sweeper;
    if (d->placed & (1u << s)) {
        lh_set_ref(d, d->sflash[s].t);
        return;
    }
    uint32_t n = d->slot_idx - d->last_slot[s];
    if (!d->have_last[s] || n == 0u || n > LH_EXTRAP_MAX_SLOTS)
        return;
    lh_set_ref(d, d->last_t[s] + n * d->th.slot);
    d->ref_extrap = true;
}

static void lh_ootx_result(lh_decoder_t *d, int r)
{
    if (r == LH_OOTX_FRAME_OK)
        d->stats.ootx_frames_ok++;
    else if (r == LH_OOTX_CRC_ERROR)
        d->stats.ootx_crc_errors++;
    else if (r == LH_OOTX_FRAMING_ERROR)
        d->stats.ootx_framing_errors++;
}

static void lh_ootx_missed(lh_decoder_t *d, unsigned s)
{
    uint32_t before = d->ootx[s].aborted;
    lh_ootx_abort(&d->ootx[s]);
    d->stats.ootx_aborted += d->ootx[s].aborted - before;
}

/* Try to place f in the open slot; false if it fits no free position. */
static LH_ALWAYS_INLINE bool lh_place(lh_decoder_t *d, const lh_flash_t *f)
{
    const uint32_t tol = d->th.place_tol;
    const unsigned n_st = d->cfg.n_stations;
    /* the first position j with |f->t - slot_t - j station_dt| <= tol */
    uint32_t e = f->t - d->slot_t;
    unsigned j = 0;
    while (e + tol > 2u * tol) {
        if (++j >= n_st)
            return false;
        e -= d->th.station_dt;
    }
    const unsigned bit = 1u << j, placed = d->placed, code = f->code;
    if (placed & bit)
        return false;   /* a second flash at one position: not the pattern */
    if (!placed)
        d->slot_axis = (uint8_t)(code & 1u);
    else if ((d->slot_axis ^ code) & 1u)
        d->slot_bad = true;   /* stations disagree on the rotor */
    /* who sweeps: this station (skip = 0), or with two stations its partner (skip = 1) */
    const int claim = !(code & 4u) ? (int)j : (n_st == 2u ? (int)(1u - j) : -1);
    if (claim >= 0) {
        if (d->sweeper >= 0 && d->sweeper != claim)
            d->slot_bad = true;   /* the flashes disagree on the sweeping station */
        d->sweeper = (int8_t)claim;
    }
    d->sflash[j] = *f;
    d->placed = (uint8_t)(placed | bit);
    d->have_last[j] = true;
    d->last_t[j] = f->t;
    d->last_slot[j] = d->slot_idx;
    lh_slot_update_ref(d);
    d->slot_t += (uint32_t)((int32_t)e / 4);   /* phase tracking */
    lh_ootx_result(d, lh_ootx_push_bit(&d->ootx[j], (code >> 1) & 1u));
    return true;
}

static void lh_lock_now(lh_decoder_t *d, uint32_t slot_t, const lh_flash_t *fl, unsigned n)
{
    d->locked = true;
    d->stats.locks++;
    d->slot_t = slot_t;
    d->slot_idx = 0;
    d->blind = 0;
    lh_slot_reset(d);
    for (unsigned s = 0; s < LH_MAX_STATIONS; s++)
        d->have_last[s] = false;
    memset(d->whist, 0, sizeof d->whist);   /* slot_idx restarts */
    for (unsigned i = 0; i < n; i++)
        if (lh_place(d, &fl[i]))
            d->stats.flashes_unplaced--;   /* counted as unplaced when they arrived */
    d->acq_n = 0;
    d->grp_n = 0;
}

static void lh_acquire(lh_decoder_t *d, const lh_flash_t *f)
{
    const uint32_t tol = d->th.acq_tol;
    const unsigned axis = f->code & 1u;
    d->stats.flashes_unplaced++;
    if (d->cfg.n_stations == 1u) {
        if (f->code & 4u) {                 /* a skip flash: not mode A */
            d->grp_n = 0;
            return;
        }
        if (d->grp_n > 0u && lh_near(f->t, d->grp_t, d->th.slot, tol) && axis != d->grp_axis)
            d->grp_n++;
        else
            d->grp_n = 1;
        d->grp_t = f->t;
        d->grp_axis = (uint8_t)axis;
        if (d->grp_n >= LH_LOCK_GROUPS_MODE_A)
            lh_lock_now(d, f->t, f, 1);
        return;
    }
    /* chain of flashes spaced station_dt with one axis */
    if (d->acq_n > 0u) {
        const lh_flash_t *last = &d->acq[d->acq_n - 1u];
        if (!(lh_near(f->t, last->t, d->th.station_dt, tol) && ((last->code ^ f->code) & 1u) == 0u))
            d->acq_n = 0;
    }
    d->acq[d->acq_n++] = *f;
    if (d->acq_n < d->cfg.n_stations)
        return;
    unsigned sweeping = 0;
    for (unsigned i = 0; i < d->acq_n; i++)
        sweeping += (d->acq[i].code & 4u) ? 0u : 1u;
    const uint32_t start = d->acq[0].t;
    d->acq_n = 0;
    if (sweeping != 1u) {
        d->grp_n = 0;
        return;
    }
    if (d->grp_n > 0u && lh_near(start, d->grp_t, d->th.slot, tol) && axis != d->grp_axis)
        d->grp_n++;
    else
        d->grp_n = 1;
    d->grp_t = start;
    d->grp_axis = (uint8_t)axis;
    if (d->grp_n >= LH_LOCK_GROUPS) {
        lh_flash_t group[LH_MAX_STATIONS];
        for (unsigned i = 0; i < d->cfg.n_stations; i++)
            group[i] = d->acq[i];
        lh_lock_now(d, start, group, d->cfg.n_stations);
    }
}

void lh_lock_on_flash(lh_decoder_t *d, const lh_flash_t *f)
{
    if (!d->locked) {
        lh_acquire(d, f);
        return;
    }
    if (!lh_place(d, f))
        d->stats.flashes_unplaced++;
}

void lh_lock_lose(lh_decoder_t *d)
{
    if (!d->locked)
        return;
    lh_output_close(d);
    d->locked = false;
    d->stats.lock_losses++;
    d->acq_n = 0;
    d->grp_n = 0;
    d->blind = 0;
    lh_slot_reset(d);
    for (unsigned s = 0; s < d->cfg.n_stations; s++) {
        lh_ootx_missed(d, s);
        d->have_last[s] = false;
    }
}

void lh_slot_close(lh_decoder_t *d)
{
    if (d->ref_ok)
        lh_sweep_resolve(d);
    else
        lh_slot_drop_candidates(d);   /* cannot happen (flashes precede sweeps) */
    const unsigned all = (1u << d->cfg.n_stations) - 1u;
    if (d->placed != all)
        for (unsigned s = 0; s < d->cfg.n_stations; s++)
            if (!(d->placed & (1u << s)))
                lh_ootx_missed(d, s);   /* its bit of this slot is missing */
    d->blind = d->placed ? 0u : (uint16_t)(d->blind + 1u);
    d->slot_t += d->th.slot;
    d->slot_idx++;
    lh_slot_reset(d);
    if (d->blind >= LH_LOCK_LOSS_SLOTS)
        lh_lock_lose(d);
}

void lh_lock_tick(lh_decoder_t *d, uint32_t t)
{
    const int32_t next = (int32_t)d->th.next_slot;
    while (d->locked && lh_sd(t, d->slot_t) >= next)
        lh_slot_close(d);
}

/* ---- flashes (formerly lh_flash.c: here so that a flash's close, placement and time
 * events are one translation unit and inline) --------------------------------------
 * Merge the copies of one sync flash seen on several photodiodes.  Flash time = earliest rise, length = longest copy (their falling edges line up; a weak
 * copy rises late), libsurvive's rule.  A flash closes when a pulse rises more than
 * th.merge after its first copy (lh_events) or at flush. */

void lh_flash_close(lh_decoder_t *d)
{
    if (!d->flash_open)
        return;
    d->flash_open = false;
    d->stats.flashes++;
    int code = lh_sync_code_at(d, d->fa.width);
    if (code < 0) {
        d->stats.flashes_bad_code++;
        return;
    }
    lh_flash_t f = {.t = d->fa.t, .code = (uint8_t)code};
    lh_lock_on_flash(d, &f);
}

/* The time of the next event: th.merge past the open flash's first copy, or the open
 * slot's end (slot_t + slot - place_tol), whichever comes first.  Without either, half a
 * counter turn ahead (a spurious event only re-checks). */
static LH_ALWAYS_INLINE void lh_events_update_at(lh_decoder_t *d)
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

void lh_events_update(lh_decoder_t *d) { lh_events_update_at(d); }

void lh_flash_add(lh_decoder_t *d, const lh_pulse_t *p)
{
    /* pulses come in rise order, so the first copy has the earliest rise */
    if (!d->flash_open) {
        d->flash_open = true;
        d->fa.t = p->rise;
        d->fa.width = p->width;
        d->fa.n = 1;
        lh_events_update_at(d);
        return;
    }
    if (p->width > d->fa.width)
        d->fa.width = p->width;
    if (d->fa.n < 255u)
        d->fa.n++;
}

/* A released pulse rising at t reached t_ev (releases are in rise order). */
void lh_events(lh_decoder_t *d, uint32_t t)
{
    if (d->flash_open && t - d->fa.t > d->th.merge)
        lh_flash_close(d);
    if (d->locked && lh_sd(t, d->slot_t) >= (int32_t)d->th.next_slot)
        lh_lock_tick(d, t);
    lh_events_update_at(d);
}
