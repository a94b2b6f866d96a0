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
    lh_set_ref(d, d->last_t[s] + n * (d->th.slot + (uint32_t)d->rate_slot_adj));
    d->ref_extrap = true;
}

/* ---- receiver clock rate --------------------------------------------------------
 * The receiver's crystal is not the stations': a slot takes th.slot (1 + e) receiver
 * ticks, and an angle computed with the nominal rotor period is off by e (angle + pi/2),
 * 1.3e-4 rad at the field's edge for 50 ppm.  An alpha-beta tracker per station follows
 * its flash times: predicted = phase + n measured slots (n since its last flash,
 * 1..LH_RATE_MAX_GAP; else the phase restarts at the flash), the innovation clipped to
 * th.rate_clip (a weak-only flash starts up to ~650 ticks late; the capture's flashes
 * jitter by tens of ticks).  The gains are those of a least-squares line through the
 * samples so far (alpha = 2 (2k - 1) / (k (k + 1)), beta = 6 / (k (k + 1)): k the station's
 * samples for the phase, all samples for the period, which both stations share), down to
 * 1/LH_RATE_ALPHA and 1/LH_RATE_BETA: fast from the first slots, then a long baseline in
 * which each flash time enters once.  Fixed point: phases relative to the last flash and
 * the period as th.slot + rate_dev, in 2^-16 ticks (int32: +-1000 ppm of a 168 MHz slot is
 * 9.2e7).  The angle uses T = 2 measured slots (lh_rate_apply, at each slot close) from
 * LH_RATE_MIN_SAMPLES on, unless LH_CFG_NOMINAL_RATE or the deviation is within
 * th.rate_band. */
/* The angle's constants for the estimate (once per slot, at its close). */
static void lh_rate_apply(lh_decoder_t *d)
{
    const lh_thresholds_t *th = &d->th;
    const int32_t dev = d->rate_dev;
    if ((d->cfg.flags & LH_CFG_NOMINAL_RATE) || d->rate_n < LH_RATE_MIN_SAMPLES ||
        (dev <= th->rate_band && dev >= -th->rate_band)) {
        d->ang_quarter = th->half_quarter;
        d->ang_frac = th->half_quarter_frac;
        d->ang_scale = th->rad_per_half;
        d->rate_slot_adj = 0;
        return;
    }
    /* T/4 = one measured slot in half ticks: th.slot + dev / 2^16, split at the tick */
    const int32_t whole = lh_floor_q16(dev);
    d->ang_quarter = th->slot + (uint32_t)whole;
    d->ang_frac = (float)(dev - whole * 65536) / 65536.0f;
    /* radians per half tick: 2 pi / T / 2 = pi / (2 slot) */
    d->ang_scale = 3.14159265f / (2.0f * ((float)d->ang_quarter + d->ang_frac));
    d->rate_slot_adj = lh_floor_q16(dev + 32768);   /* rounded */
}

void lh_rate_reset(lh_decoder_t *d)
{
    d->rate_dev = 0;
    d->rate_n = 0;
    lh_rate_apply(d);
}

/* e / g with the least-squares gain g = num / den of sample k, or 1/floor once smaller */
static int32_t lh_rate_gain(int32_t e, int32_t num, int32_t den, int32_t floor)
{
    return num * floor < den ? e / floor : e / den * num;
}

/* Station j's flash at t, placed in slot_idx (before last_t / last_slot are updated).
 * rate_ph[j] is the tracked phase minus the station's last flash, so the prediction is
 * last_t + n th.slot + (rate_ph + n rate_dev) 2^-16 ticks; after the update the phase is
 * again relative to this flash. */
static LH_NOINLINE void lh_rate_sample(lh_decoder_t *d, unsigned j, uint32_t t)
{
    const uint32_t n = d->slot_idx - d->last_slot[j];
    if (!d->have_last[j] || n - 1u >= LH_RATE_MAX_GAP) {
        d->rate_ph[j] = 0;   /* (re)start the phase at this flash */
        d->rate_k[j] = 0;
        return;
    }
    /* the innovation in 2^-16 ticks, held within 2^29 (8192 ticks) so that no sum below
     * overflows (|x 2^16| <= 2^29, |rate_ph| <= 2^29 + 2^27, |n rate_dev| <= 2^29: the
     * thresholds are within 2^27, lh_decoder_init) */
    const int32_t big = 1 << 29;
    int32_t x = (int32_t)(t - d->last_t[j] - n * d->th.slot);
    x = x > 8192 ? 8192 : (x < -8192 ? -8192 : x);
    int32_t e = x * 65536 - d->rate_ph[j] - (int32_t)n * d->rate_dev;
    e = e > big ? big : (e < -big ? -big : e);
    /* clipped for the updates */
    const int32_t c = d->th.rate_clip, m = d->th.rate_max;
    const int32_t ec = e > c ? c : (e < -c ? -c : e);
    /* gains of sample k (from 1; held at 1024, past both floors) */
    if (d->rate_k[j] < 1024u)
        d->rate_k[j]++;
    if (d->rate_n < 1024u)
        d->rate_n++;
    const int32_t k = (int32_t)d->rate_k[j], kv = (int32_t)d->rate_n;
    /* the new phase, prediction + alpha ec, relative to t (= prediction + e) */
    d->rate_ph[j] = lh_rate_gain(ec, 2 * (2 * k - 1), k * (k + 1), LH_RATE_ALPHA) - e;
    const int32_t dev = d->rate_dev + lh_rate_gain(ec, 6, kv * (kv + 1), LH_RATE_BETA) / (int32_t)n;
    d->rate_dev = dev > m ? m : (dev < -m ? -m : dev);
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
    lh_rate_sample(d, j, f->t);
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
    lh_rate_apply(d);   /* the next slot's angles use this slot's estimate */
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
