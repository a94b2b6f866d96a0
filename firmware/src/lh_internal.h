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

static inline uint32_t lh_tdiff(const lh_decoder_t *d, uint32_t a, uint32_t b)
{
    return (a - b) & d->mask;
}

/* Signed difference a - b modulo the counter: shift the counter's top bit to bit 31 and
 * back (arithmetic right shift of a negative int32_t: gcc, clang and arm-none-eabi-gcc
 * all shift arithmetically; C11 leaves it implementation-defined). */
static inline int32_t lh_sdiff(const lh_decoder_t *d, uint32_t a, uint32_t b)
{
    return (int32_t)((a - b) << d->shift) >> d->shift;
}

/* lh_reorder.c */
void lh_reorder_insert(lh_decoder_t *d, const lh_pulse_t *p);
void lh_reorder_drain(lh_decoder_t *d);
/* lh_classify.c: one pulse in rising-edge order */
void lh_process_pulse(lh_decoder_t *d, const lh_pulse_t *p);
int lh_sync_code(const lh_decoder_t *d, uint32_t width);
/* lh_flash.c */
void lh_flash_tick(lh_decoder_t *d, uint32_t t);
void lh_flash_add(lh_decoder_t *d, const lh_pulse_t *p);
void lh_flash_close(lh_decoder_t *d);
/* lh_lock.c */
void lh_lock_on_flash(lh_decoder_t *d, const lh_flash_t *f);
void lh_lock_tick(lh_decoder_t *d, uint32_t t);
void lh_lock_lose(lh_decoder_t *d);
void lh_slot_reset(lh_decoder_t *d);
void lh_slot_close(lh_decoder_t *d);
/* lh_sweep.c */
void lh_sweep_add(lh_decoder_t *d, const lh_pulse_t *p);
void lh_sweep_resolve(lh_decoder_t *d);
/* lh_output.c */
void lh_output_close(lh_decoder_t *d);

#endif /* LH_INTERNAL_H */
