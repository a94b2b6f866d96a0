/* lh_internal.h - private to firmware/src: the stages' entry points and tick helpers. */
#ifndef LH_INTERNAL_H
#define LH_INTERNAL_H

#include "lh_decoder.h"

/* ---- thresholds, in 48 MHz ticks (converted to capture ticks at init; DECODER.md) ---- */
#define LH_T48_HZ 48000000u
#define LH_T48_NOISE_MAX 60u       /* < 1.25 us: noise (capture: noise 1-55, sweeps >= 73) */
#define LH_T48_SYNC_MIN 2000u      /* >= 41.7 us: a sync copy (weak copies start late) */
#define LH_T48_CODE_MIN 2500u      /* shortest longest-copy that carries a code */
#define LH_T48_CODE_EDGE1 3250u    /* code k for [2750 + 500 k, 3250 + 500 k): edges halfway
                                    * between the nominal lengths 3000 + 500 k (the capture's
                                    * flashes lie at nominal -50 .. +25 ticks) */
#define LH_T48_CODE_STEP 500u
#define LH_T48_AMBIENT_MIN 7000u   /* >= 145.8 us: longer than any sync */
#define LH_T48_REORDER 10000u      /* 208 us: longest sync 140 us + slack */
#define LH_T48_MERGE 2000u         /* copies of one flash start within this of the first */
#define LH_T48_STATION_DT 20000u   /* 416.7 us between the stations' flashes of a slot */
#define LH_T48_SLOT 400000u        /* 8.333 ms */
#define LH_T48_PLACE_TOL 3000u     /* 62.5 us: placement window half-width while locked */
#define LH_T48_ACQ_TOL 1000u       /* 20.8 us: spacing tolerance while acquiring */
#define LH_T48_WIN_LO 44444u       /* rotor phase 20 deg (laser on from ~32 deg) */
#define LH_T48_WIN_HI 377778u      /* rotor phase 170 deg (laser off at ~156 deg) */

#define LH_LOCK_GROUPS 2           /* consistent slot groups in a row to lock (2 stations) */
#define LH_LOCK_GROUPS_MODE_A 3    /* mode A: 3 sweeping flashes in a row (a lone station of
                                    * a pair sweeps at most 2 slots in a row) */
#define LH_LOCK_LOSS_SLOTS 24u     /* 200 ms blind: lock lost (DECODER.md: drift bound) */
#define LH_EXTRAP_MAX_SLOTS 2u     /* extrapolate a missing sweeper flash from at most this
                                    * many slots back (DECODER.md: error bound) */
#define LH_VALID_EXTRAP_SHIFT 8u
#define LH_AMBIG_NUM 3u            /* second candidate >= 3/5 of the longest: ambiguous */
#define LH_AMBIG_DEN 5u
#define LH_WHIST_SLOTS 24u         /* a channel's last width from a station counts this long */
#define LH_WHIST_NUM 3u            /* and a new winner must lie within 2/3 .. 3/2 of it */
#define LH_WHIST_DEN 2u
#define LH_RATE_ALPHA 64           /* clock rate (lh_lock.c): phase gain down to 1/64 */
#define LH_RATE_BETA 16384         /* period gain down to 1/16384 (about critically damped
                                    * with the phase gain; ~0.5 s of flashes) */
#define LH_RATE_MIN_SAMPLES 64u    /* corrected from 64 samples on (32 slots, 0.27 s) */
#define LH_T48_RATE_CLIP 256u      /* innovation clipped to 256 ticks: a weak flash ~650
                                    * ticks late moves the period by 1/8 tick (0.3 ppm) */
#define LH_RATE_BAND_PPM 2u        /* deviations up to 2 ppm are not corrected (at most 0.7
                                    * tick at the field's edge): a perfect clock keeps its
                                    * angles bit for bit */
#define LH_RATE_MAX_PPM 1000u      /* the estimate is held within +-1000 ppm */
#define LH_RATE_MAX_GAP 4u         /* samples from flashes up to 4 slots apart */

#if defined(__GNUC__)
#define LH_ALWAYS_INLINE inline __attribute__((always_inline))
#define LH_NOINLINE __attribute__((noinline))
#else
#define LH_ALWAYS_INLINE inline
#define LH_NOINLINE
#endif

/* Internal times are 32-bit (the counter unwrapped, lh_reorder.c): differences are plain
 * wrapping subtractions.  Signed: the conversion of an out-of-range uint32_t to int32_t
 * is implementation-defined in C11; gcc, clang and arm-none-eabi-gcc wrap (two's
 * complement), as every target of this code does. */
static inline int32_t lh_sd(uint32_t a, uint32_t b) { return (int32_t)(a - b); }

/* floor(x / 2^16) without relying on the shift of a negative value */
static inline int32_t lh_floor_q16(int32_t x)
{
    return x >= 0 ? x / 65536 : -((65535 - x) / 65536);
}

/* |a - b - off| <= tol without signed overflow (a, b internal times; tol < 2^31) */
static inline bool lh_near(uint32_t a, uint32_t b, uint32_t off, uint32_t tol)
{
    return a - b - off + tol <= 2u * tol;
}

/* lh_reorder.c: the window (lh_decoder_push is the entry) */
void lh_reorder_drain(lh_decoder_t *d);
void lh_fast_update(lh_decoder_t *d);
/* lh_classify.c: rare classes of a released pulse, the sync code (lh_sync_code_at below) */
void lh_process_other(lh_decoder_t *d, const lh_pulse_t *p);
int lh_sync_code(const lh_decoder_t *d, uint32_t width);
/* lh_lock.c: flashes (merging, close), time events, lock and placement */
void lh_flash_add(lh_decoder_t *d, const lh_pulse_t *p);
void lh_flash_close(lh_decoder_t *d);
void lh_events(lh_decoder_t *d, uint32_t t);
void lh_events_update(lh_decoder_t *d);
void lh_lock_on_flash(lh_decoder_t *d, const lh_flash_t *f);
void lh_lock_tick(lh_decoder_t *d, uint32_t t);
void lh_lock_lose(lh_decoder_t *d);
void lh_slot_reset(lh_decoder_t *d);
void lh_slot_close(lh_decoder_t *d);
void lh_slot_drop_candidates(lh_decoder_t *d);
void lh_rate_reset(lh_decoder_t *d);
/* lh_sweep.c */
void lh_sweep_resolve(lh_decoder_t *d);
/* lh_output.c */
void lh_output_close(lh_decoder_t *d);
/* the frame being filled */
static inline lh_frame_t *lh_output_frame(lh_decoder_t *d)
{
    return d->cur_slot < LH_FRAME_QUEUE ? &d->q[d->cur_slot] : &d->cur;
}

/* The sync code of a flash whose longest copy is width ticks: 0..7, or -1 (too short). */
static LH_ALWAYS_INLINE int lh_sync_code_at(const lh_decoder_t *d, uint32_t width)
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

/* The angle of a sweep centre c (internal ticks, whole) of a pulse of width w against the
 * slot's reference: (centre - flash - T/4) * 2 pi / T, the exact integer difference in
 * half ticks first, then one float multiply (error < 2e-7 rad); T is the rotor period in
 * receiver ticks, measured (lh_rate_sample) or nominal. */
static LH_ALWAYS_INLINE float lh_sweep_angle(const lh_decoder_t *d, uint32_t c, uint32_t w)
{
    /* ang_base = 2 ref_t + T/4 (half ticks, lh_set_ref): the same wrapping sum as
     * 2 (c - ref_t) - T/4 */
    const int32_t x = (int32_t)(2u * c - d->ang_base + (w & d->th.half_mask));
    return ((float)x - d->ang_frac) * d->ang_scale;
}

/* The sweeping station's flash time of the open slot, and what the sweeps derive from it. */
static inline void lh_set_ref(lh_decoder_t *d, uint32_t t)
{
    d->ref_t = t;
    d->win_base = t + d->th.win_lo;
    d->ang_base = 2u * t + d->ang_quarter;
    d->ref_ok = true;
}

/* lh_sweep.c's first half, inline because it runs for every sweep pulse: a sweep-width
 * pulse (rise t, internal time) of a locked slot becomes a candidate of its channel if
 * its centre lies in the laser-on window after the sweeping station's flash.  Per
 * channel the slot keeps its longest and second-longest candidate, and the longest's
 * angle (lh_sweep_resolve decides).  The reference cannot move under a candidate: the
 * window opens 44444 ticks (48 MHz) after the reference flash, past every other flash
 * position of the slot, so every flash of the slot was placed before (a flash placed
 * later could only mark the slot bad, which drops its candidates). */
static LH_ALWAYS_INLINE void lh_sweep_cand(lh_decoder_t *d, uint32_t t, uint32_t w, unsigned ch,
                                          uint32_t mask)
{
    const uint32_t c = t + (w >> 1);
    if (c - d->win_base > d->th.win_span) {
        d->stats.sweeps_outside++;
        return;
    }
    const uint32_t bit = 1u << ch;
    lh_cand_t *k = &d->cand[ch];
    if (!(d->ch_mask & bit)) {
        d->ch_mask |= bit;
        d->cand_sum += w;
        d->cand_ch++;
        k->angle1 = lh_sweep_angle(d, c, w);
        k->hit1 = c & mask;
        k->width1 = (uint16_t)w;
        k->width2 = 0;
        k->n = 1;
        return;
    }
    if (k->n < 255u) {
        k->n++;
        d->cand_extra++;
    } else {
        d->stats.sweeps_ambiguous++;   /* saturated count: this one is dropped here */
    }
    if (w > k->width1) {
        d->cand_sum += w - k->width1;
        k->width2 = k->width1;
        k->width1 = (uint16_t)w;
        k->angle1 = lh_sweep_angle(d, c, w);
        k->hit1 = c & mask;
    } else if (w > k->width2) {
        k->width2 = (uint16_t)w;
    }
}

/* The same, for a slot whose reference may be missing. */
static LH_ALWAYS_INLINE void lh_sweep_add(lh_decoder_t *d, uint32_t t, uint32_t w, unsigned ch)
{
    if (!d->ref_ok) {
        d->stats.sweeps_no_station++;
        return;
    }
    lh_sweep_cand(d, t, w, ch, d->mask);
}

#endif /* LH_INTERNAL_H */
