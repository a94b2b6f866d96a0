/* lh_sweep.c - sweep pulses of a locked slot -> angles.
 *
 * A candidate is a sweep-width pulse whose centre (rise + width/2: kept to the half tick,
 * or whole ticks as libsurvive with LH_CFG_CENTRE_FLOOR) lies in the laser-on window after
 * the sweeping station's flash; lh_sweep_add (inline, lh_internal.h) keeps per channel the
 * longest and second-longest candidate and the sums the resolution needs.  At slot close:
 *   - several candidates and the second >= 3/5 of the longest: ambiguous, none is used
 *     (a reflection is a later pulse of similar or smaller width; a wrong angle is worse
 *     than a missing one);
 *   - the longest is used if it is within 1/4 .. 3x of the slot's mean longest width
 *     (libsurvive's filter), else counted in sweeps_width.
 * angle = (centre - flash - T/4) * 2 pi / T, computed when the candidate becomes the
 * channel's longest (lh_sweep_angle); the winners are written into the frame in place
 * (lh_output_frame).  In the common slot (one candidate per channel) only the width
 * filter is checked per channel. */
#include "lh_internal.h"

static void lh_frame_begin_slot(lh_decoder_t *d, unsigned key)
{
    const unsigned cycle_slots = (unsigned)d->cfg.n_stations * LH_AXES;
    if ((d->cur_keys & key) || (d->cur_keys && d->slot_idx - d->cur_first_slot >= cycle_slots))
        lh_output_close(d);
    if (d->cur_keys == 0u) {
        d->cur_first_slot = d->slot_idx;
        const uint32_t t = (d->placed & 1u) ? d->sflash[0].t : d->slot_t;
        lh_output_frame(d)->t_ref = t & d->mask;
    }
    d->cur_keys = (uint16_t)(d->cur_keys | key);
}

/* The channel's candidate through the width filters into the frame; false if rejected.
 * The slot's filter (lo <= w <= 3 mean), and the channel's own recent width from this
 * station: a sweep's width changes little from one turn to the next, a noise pulse's is
 * anything (DECODER.md, "Sweep"). */
static inline bool lh_take(lh_decoder_t *d, lh_frame_t *fr, unsigned ch, unsigned s,
                           unsigned a, uint32_t lo, uint32_t span, uint32_t now, uint16_t vbits)
{
    const lh_cand_t *k = &d->cand[ch];
    const uint32_t w1 = k->width1;
    lh_whist_t *hp = &d->whist[ch][s][a];
    const uint32_t hw = hp->w;
    if (w1 - lo > span ||
        (hw && (uint16_t)(now - hp->slot) <= LH_WHIST_SLOTS &&
         (w1 * LH_WHIST_NUM < hw * LH_WHIST_DEN || w1 * LH_WHIST_DEN > hw * LH_WHIST_NUM)))
        return false;
    hp->w = (uint16_t)w1;
    hp->slot = (uint16_t)now;
    fr->angle[ch][s][a] = k->angle1;
    fr->t_hit[ch][s][a] = k->hit1;
    fr->valid[ch] = (uint16_t)(fr->valid[ch] | vbits);
    return true;
}

void lh_sweep_resolve(lh_decoder_t *d)
{
    const unsigned s = (unsigned)d->sweeper;
    const unsigned a = d->slot_axis;   /* all placed flashes agree (else slot_bad) */
    const unsigned key = 1u << (LH_AXES * s + a);
    const uint16_t vbits = (uint16_t)(key | (d->ref_extrap ? key << LH_VALID_EXTRAP_SHIFT : 0u));
    lh_frame_begin_slot(d, key);

    uint32_t m = d->ch_mask;
    if (m == 0u)
        return;
    d->ch_mask = 0;
    lh_frame_t *fr = lh_output_frame(d);
    const uint32_t cnt = d->cand_ch;
    const uint32_t mean = (d->cand_sum + cnt / 2u) / cnt;
    /* accept lo <= w <= 3 mean, i.e. not (4 w < mean or w > 3 mean) */
    const uint32_t lo = (mean + 3u) / 4u, span = 3u * mean - lo;
    uint32_t n_ang = 0, n_amb = d->cand_extra, n_wid = 0;
    const uint32_t now = d->slot_idx;
    if (n_amb == 0u) {
        /* one candidate per channel (the common slot): only the width filters (below) */
        do {
            const unsigned ch = (unsigned)__builtin_ctz(m);
            m &= m - 1u;
            if (!lh_take(d, fr, ch, s, a, lo, span, now, vbits))
                n_wid++;
        } while (m);
        n_ang = cnt - n_wid;   /* cand_ch: the channels in ch_mask */
    } else {
        while (m) {
            const unsigned ch = (unsigned)__builtin_ctz(m);
            m &= m - 1u;
            const lh_cand_t *k = &d->cand[ch];
            const uint32_t w1 = k->width1;
            if (k->n > 1u && (uint32_t)k->width2 * LH_AMBIG_DEN >= w1 * LH_AMBIG_NUM) {
                n_amb++;   /* with its n - 1 others, counted in cand_extra */
                continue;
            }
            if (lh_take(d, fr, ch, s, a, lo, span, now, vbits))
                n_ang++;
            else
                n_wid++;
        }
    }
    d->stats.sweeps_ambiguous += n_amb;
    d->stats.sweeps_width += n_wid;
    d->stats.angles_out += n_ang;
    if (d->ref_extrap)
        d->stats.angles_extrapolated += n_ang;
    if (n_ang)
        d->cur_any = true;
}
