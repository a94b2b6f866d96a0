/* lh_sweep.c - sweep pulses of a locked slot -> angles.
 *
 * A candidate is a sweep-width pulse whose centre (rise + width/2: kept to the half tick,
 * or whole ticks as libsurvive with LH_CFG_CENTRE_FLOOR) lies in the laser-on window after the sweeping station's flash.  Per channel
 * the slot keeps its longest and second-longest candidate; at slot close:
 *   - several candidates and the second >= 3/5 of the longest: ambiguous, none is used
 *     (a reflection is a later pulse of similar or smaller width; a wrong angle is worse
 *     than a missing one);
 *   - the longest is used if it is within 1/4 .. 3x of the slot's mean longest width
 *     (libsurvive's filter), else counted in sweeps_width.
 * angle = (centre - flash - T/4) * 2 pi / T, in float (exact integer tick difference
 * first, then one multiply: error < 2e-7 rad). */
#include "lh_internal.h"

void lh_sweep_add(lh_decoder_t *d, const lh_pulse_t *p)
{
    if (!d->ref_ok) {
        d->stats.sweeps_no_station++;
        return;
    }
    const uint32_t c = (p->rise + (uint32_t)(p->width / 2u)) & d->mask;
    const uint32_t dt = lh_tdiff(d, c, d->ref_t);
    if (dt < d->th.win_lo || dt > d->th.win_hi) {
        d->stats.sweeps_outside++;
        return;
    }
    const unsigned ch = p->channel;
    const uint32_t bit = 1u << ch;
    lh_cand_t *k = &d->cand[ch];
    if (!(d->ch_mask & bit)) {
        d->ch_mask |= bit;
        k->rise1 = p->rise;
        k->width1 = p->width;
        k->width2 = 0;
        k->n = 1;
        return;
    }
    if (k->n < 255u)
        k->n++;
    else
        d->stats.sweeps_ambiguous++;   /* saturated count: this one is dropped here */
    if (p->width > k->width1) {
        k->width2 = k->width1;
        k->width1 = p->width;
        k->rise1 = p->rise;
    } else if (p->width > k->width2) {
        k->width2 = p->width;
    }
}

static void lh_frame_begin_slot(lh_decoder_t *d, unsigned key)
{
    const unsigned cycle_slots = (unsigned)d->cfg.n_stations * LH_AXES;
    if ((d->cur_keys & key) || (d->cur_keys && d->slot_idx - d->cur_first_slot >= cycle_slots))
        lh_output_close(d);
    if (d->cur_keys == 0u) {
        d->cur_first_slot = d->slot_idx;
        d->cur.t_ref = (d->placed & 1u) ? d->sflash[0].t : d->slot_t;
    }
    d->cur_keys = (uint16_t)(d->cur_keys | key);
}

void lh_sweep_resolve(lh_decoder_t *d)
{
    const unsigned s = (unsigned)d->sweeper;
    unsigned a = 0;
    for (unsigned j = 0; j < d->cfg.n_stations; j++)
        if (d->placed & (1u << j))
            a = d->sflash[j].code & 1u;   /* all placed flashes agree (else slot_bad) */
    const uint32_t flash = d->ref_t;
    const uint16_t vbits = (uint16_t)((1u << (LH_AXES * s + a)) |
                                      (d->ref_extrap ? 1u << (LH_VALID_EXTRAP_SHIFT + LH_AXES * s + a) : 0u));
    lh_frame_begin_slot(d, 1u << (LH_AXES * s + a));

    uint32_t m = d->ch_mask;
    if (m == 0u)
        return;
    uint32_t sum = 0, cnt = 0;
    while (m) {
        unsigned ch = (unsigned)__builtin_ctz(m);
        m &= m - 1u;
        sum += d->cand[ch].width1;
        cnt++;
    }
    const uint32_t mean = (sum + cnt / 2u) / cnt;
    const int32_t q = (int32_t)d->th.quarter_int;
    m = d->ch_mask;
    d->ch_mask = 0;
    while (m) {
        unsigned ch = (unsigned)__builtin_ctz(m);
        m &= m - 1u;
        const lh_cand_t *k = &d->cand[ch];
        const uint32_t w1 = k->width1;
        if (k->n > 1u && (uint32_t)k->width2 * LH_AMBIG_DEN >= w1 * LH_AMBIG_NUM) {
            d->stats.sweeps_ambiguous += k->n;
            continue;
        }
        d->stats.sweeps_ambiguous += (uint32_t)k->n - 1u;
        if (4u * w1 < mean || w1 > 3u * mean) {
            d->stats.sweeps_width++;
            continue;
        }
        const uint32_t c = (k->rise1 + w1 / 2u) & d->mask;
        const int32_t dt = (int32_t)lh_tdiff(d, c, flash);
        const float half = ((w1 & 1u) && !(d->cfg.flags & LH_CFG_CENTRE_FLOOR)) ? 0.5f : 0.0f;
        d->cur.angle[ch][s][a] = ((float)(dt - q) + half - d->th.quarter_frac) * d->th.rad_per_tick;
        d->cur.t_hit[ch][s][a] = c;
        d->cur.valid[ch] = (uint16_t)(d->cur.valid[ch] | vbits);
        d->cur_any = true;
        d->stats.angles_out++;
        if (d->ref_extrap)
            d->stats.angles_extrapolated++;
    }
}
