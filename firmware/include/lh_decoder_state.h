/*
 * lh_decoder_state.h - the decoder's state: a plain struct of fixed size, no heap.
 * Included by lh_decoder.h; the fields are private to firmware/src (DECODER.md explains
 * them).  A board allocates one statically; bindings ask lh_decoder_size().
 */
#ifndef LH_DECODER_STATE_H
#define LH_DECODER_STATE_H

#include <stdbool.h>
#include <stdint.h>

#include "lh_ootx.h"

/* Records held in the reorder window (a power of two).  The window spans LH_T48_REORDER
 * (208 us); the sync copies of one flash share one entry (merged on arrival), so it holds
 * a flash plus at most one sweep pulse per channel: LH_MAX_CHANNELS + 1; 2x margin. */
#ifndef LH_REORDER_CAP
#define LH_REORDER_CAP 64u
#endif
#if (LH_REORDER_CAP & (LH_REORDER_CAP - 1u)) != 0u || LH_REORDER_CAP < 2u * LH_MAX_CHANNELS
#error "LH_REORDER_CAP must be a power of two >= 2 * LH_MAX_CHANNELS"
#endif
/* internal flag of a window entry: merged sync copies of one flash */
#define LH_PULSE_F_MERGED 0x80u
/* Finished frames waiting for lh_decoder_pop(). */
#ifndef LH_FRAME_QUEUE
#define LH_FRAME_QUEUE 4u
#endif
/* Flashes remembered while hunting for the slot pattern. */
#define LH_ACQ_HISTORY 4

#if LH_MAX_CHANNELS > 32
#error "LH_MAX_CHANNELS > 32: the per-slot channel mask is a uint32_t"
#endif
#if LH_MAX_STATIONS * LH_AXES > 8
#error "lh_frame_t.valid is 16 bits: 8 valid bits and 8 extrapolated bits"
#endif

/* Thresholds in capture ticks, converted from their 48 MHz values at init (DECODER.md). */
typedef struct {
    uint32_t noise_max;     /* width < this: noise */
    uint32_t sync_min;      /* width >= this: sync copy (code from the longest copy) */
    uint32_t ambient_min;   /* width >= this: ambient */
    uint32_t sweep_span;    /* sync_min - noise_max: sweep iff width - noise_max < this */
    uint32_t sync_span;     /* ambient_min - sync_min: copy iff width - sync_min < this */
    uint32_t code_edge[8];  /* [0] = 2500, [k] = 2750 + 500 k (48 MHz ticks); code = k
                             * with code_edge[k] <= width < code_edge[k+1] (k = 7: up to
                             * ambient_min); below code_edge[0]: no code */
    uint32_t reorder_w;     /* release a pulse once the newest rise is this far past it */
    uint32_t next_slot;     /* slot - place_tol: the open slot closes this far after slot_t */
    uint32_t merge;         /* copies rising within this of the flash's first rise merge */
    uint32_t station_dt;    /* flash spacing of the stations in a slot (20000) */
    uint32_t slot;          /* slot period (400000) */
    uint32_t place_tol;     /* placement tolerance around a flash's expected time */
    uint32_t acq_tol;       /* tolerance on spacings while acquiring */
    uint32_t win_lo, win_hi;/* laser-on window for sweep centres, after the flash */
    uint32_t win_span;      /* win_hi - win_lo */
    uint32_t half_quarter;  /* T/4 in half ticks, integer part */
    float half_quarter_frac;/* and fractional part */
    float rad_per_half;     /* 2 pi / (T tick_hz) / 2: radians per half tick */
    uint32_t half_mask;     /* 1: an odd width puts the centre on a half tick; 0 with
                             * LH_CFG_CENTRE_FLOOR */
    int32_t rate_clip;      /* clock rate: innovation clip, 2^-16 ticks (lh_lock.c) */
    int32_t rate_band;      /* |deviation| up to this is not corrected, 2^-16 ticks */
    int32_t rate_max;       /* the deviation is held within this, 2^-16 ticks */
} lh_thresholds_t;

typedef struct {
    uint32_t t;       /* earliest rise */
    uint32_t width;   /* longest copy */
    uint8_t n;        /* copies */
} lh_flash_acc_t;

typedef struct {
    uint32_t t;
    uint8_t code;     /* 0..7, bit0 axis, bit1 data, bit2 skip */
} lh_flash_t;

/* Best two sweep candidates of one channel in the open slot. */
typedef struct {
    float angle1;             /* angle of the longest (the slot's reference is fixed once a
                               * sweep can be a candidate: lh_internal.h, lh_sweep_add) */
    uint32_t hit1;            /* its centre tick (counter, whole ticks) */
    uint16_t width1, width2;  /* longest and second longest width */
    uint8_t n;                /* candidates seen */
} lh_cand_t;

/* A channel's last accepted width from one station and rotor, and its slot_idx (16 bits). */
typedef struct {
    uint16_t w, slot;
} lh_whist_t;

/* Times inside the decoder are "internal" ticks: the capture counter unwrapped to 32 bits
 * (equal to the counter when counter_bits = 32), so that every difference is one 32-bit
 * subtraction; outputs are masked back to the counter (lh_reorder.c). */
typedef struct {
    /* configuration */
    lh_config_t cfg;
    uint32_t mask;       /* 2^counter_bits - 1 */
    uint32_t quarter;    /* 2^(counter_bits-2): a record this far behind is a gap */
    uint32_t shift;      /* 32 - counter_bits */
    lh_thresholds_t th;

    /* counter unwrapping (counter_bits < 32) */
    uint32_t raw_last;    /* last record's counter value */
    uint32_t ext_last;    /* and its internal time */

    /* reorder window: ring buffer sorted by rise (internal time); rw_head and rw_tail
     * run freely (index & (LH_REORDER_CAP - 1)), rw_tail - rw_head entries are held */
    lh_pulse_t rw[LH_REORDER_CAP];
    uint32_t rw_head, rw_tail;
    uint32_t rw_nflash;   /* merged flash entries held */
    uint32_t rw_fi;       /* ring index of the newest merged flash entry, if rw_fi_ok */
    bool rw_fi_ok;
    bool rw_started;      /* newest is valid */
    bool released_any;    /* last_released is valid */
    uint32_t newest;      /* latest rise seen */
    uint32_t last_released;
    uint32_t t_ev;        /* a released pulse rising at or after this runs lh_events():
                           * open flash closes, or the open slot closes (lh_lock.c) */
    uint32_t fast_span;   /* a sweep rising t with t - last_released < fast_span takes the
                           * fast path (lh_reorder.c, lh_fast_update); 0: none does */
    bool fast_copy;       /* rw_fi_ok without unwrapping: a copy may merge on the fast path */

    /* flash being merged */
    bool flash_open;
    lh_flash_acc_t fa;

    /* acquisition: the last flashes / slot groups seen while unlocked */
    uint8_t acq_n;
    lh_flash_t acq[LH_ACQ_HISTORY];
    uint8_t grp_n;        /* consecutive consistent groups so far */
    uint32_t grp_t;       /* slot start of the last group */
    uint8_t grp_axis;     /* its axis */

    /* lock and the open slot */
    bool locked;
    uint32_t slot_t;      /* (estimated) station-0 flash time of the open slot */
    uint8_t placed;       /* bit s: station s's flash placed in the open slot */
    uint8_t slot_axis;    /* axis bit of the first placed flash */
    lh_flash_t sflash[LH_MAX_STATIONS];
    int8_t sweeper;       /* station sweeping in the open slot (claimed by a placed flash:
                           * its own skip = 0, or the partner's skip = 1), -1 unknown */
    bool ref_ok;          /* ref_t is usable for this slot's sweeps */
    bool ref_extrap;      /* ref_t extrapolated from the sweeper's last flash */
    uint32_t ref_t;       /* the sweeping station's flash time for this slot */
    uint32_t win_base;    /* ref_t + th.win_lo: the laser-on window's start */
    uint32_t ang_base;    /* 2 ref_t + ang_quarter: the angle's offset in half ticks */
    /* receiver clock rate (lh_lock.c, lh_rate_sample): the measured slot period is
     * th.slot + rate_dev / 2^16 ticks; the angle uses T/4 = ang_quarter + ang_frac half
     * ticks and ang_scale radians per half tick (th.half_quarter, th.half_quarter_frac,
     * th.rad_per_half while the deviation is within th.rate_band or not corrected) */
    int32_t rate_dev;
    uint32_t rate_n;      /* samples so far (held at 1024) */
    uint16_t rate_k[LH_MAX_STATIONS];   /* per station: samples since its phase started */
    int32_t rate_ph[LH_MAX_STATIONS];   /* per station: tracked flash phase minus last_t,
                                         * 2^-16 ticks */
    uint32_t ang_quarter;
    float ang_frac;
    float ang_scale;
    int32_t rate_slot_adj;/* whole ticks a slot's extrapolation adds to th.slot */
    bool have_last[LH_MAX_STATIONS];
    uint32_t last_t[LH_MAX_STATIONS];    /* each station's last measured flash */
    uint32_t last_slot[LH_MAX_STATIONS]; /* and its slot_idx */
    bool slot_bad;        /* inconsistent codes in the open slot */
    uint16_t blind;       /* consecutive slots closed without a placed flash */
    uint32_t slot_idx;    /* slots since lock */
    uint32_t cur_first_slot; /* slot_idx of the frame's first slot */
    uint32_t ch_mask;     /* channels with candidates in the open slot */
    uint32_t cand_sum;    /* sum of their longest widths */
    uint32_t cand_ch;     /* number of channels with candidates */
    uint32_t cand_extra;  /* candidates beyond the first of their channel */
    lh_cand_t cand[LH_MAX_CHANNELS];
    /* per channel, station and rotor: the width of the last angle, its slot (lh_sweep.c) */
    lh_whist_t whist[LH_MAX_CHANNELS][LH_MAX_STATIONS][LH_AXES];

    /* the frame being filled: q[cur_slot] when cur_slot < LH_FRAME_QUEUE (written in
     * place, no copy), else the spare frame `cur` (the queue was full when it began) */
    uint8_t cur_slot;
    uint16_t cur_keys;    /* bit (LH_AXES*station+axis): slot kind already in the frame */
    bool cur_any;
    lh_frame_t cur;

    /* output queue */
    lh_frame_t q[LH_FRAME_QUEUE];
    uint8_t q_head, q_count;

    /* OOTX per station */
    lh_ootx_t ootx[LH_MAX_STATIONS];

    lh_stats_t stats;
} lh_decoder_t;

#endif /* LH_DECODER_STATE_H */
