/* lh_decoder.c - configuration, thresholds and the public entry points. */
#include <math.h>
#include <string.h>

#include "lh_frame.h"
#include "lh_internal.h"

void lh_config_default(lh_config_t *cfg)
{
    memset(cfg, 0, sizeof *cfg);
    cfg->tick_hz = LH_BOARD_TICK_HZ;
    cfg->counter_bits = (uint8_t)LH_BOARD_COUNTER_BITS;
    cfg->n_channels = (uint8_t)(LH_BOARD_MAX_CHANNELS < LH_MAX_CHANNELS ? LH_BOARD_MAX_CHANNELS
                                                                       : LH_MAX_CHANNELS);
    cfg->n_stations = (uint8_t)LH_MAX_STATIONS;
}

size_t lh_decoder_size(void) { return sizeof(lh_decoder_t); }

/* 48 MHz ticks -> capture ticks, rounded (init only: 64-bit arithmetic is fine here) */
static uint32_t lh_t48(const lh_config_t *c, uint32_t t48)
{
    return (uint32_t)(((uint64_t)t48 * c->tick_hz + LH_T48_HZ / 2u) / LH_T48_HZ);
}

/* a clock-rate bound in 2^-16 ticks, held within 2^27 for lh_rate_sample's sums (168 MHz
 * needs 9.2e7; only an absurd tick_hz reaches the cap) */
static int32_t lh_q16_ticks(uint64_t v) { return (int32_t)(v < 0x8000000u ? v : 0x8000000u); }

void lh_decoder_init(lh_decoder_t *d, const lh_config_t *cfg)
{
    memset(d, 0, sizeof *d);
    lh_config_t c = *cfg;
    if (c.tick_hz == 0u)
        c.tick_hz = LH_BOARD_TICK_HZ;
    if (c.counter_bits == 0u || c.counter_bits > 32u)
        c.counter_bits = 32u;
    if (c.n_channels == 0u || c.n_channels > LH_MAX_CHANNELS)
        c.n_channels = LH_MAX_CHANNELS;
    if (c.n_stations == 0u || c.n_stations > LH_MAX_STATIONS)
        c.n_stations = LH_MAX_STATIONS;
    d->cfg = c;
    d->mask = c.counter_bits >= 32u ? 0xFFFFFFFFu : ((1u << c.counter_bits) - 1u);
    d->quarter = c.counter_bits >= 2u ? 1u << (c.counter_bits - 2u) : 0u;
    d->shift = 32u - c.counter_bits;

    lh_thresholds_t *th = &d->th;
    th->noise_max = lh_t48(&c, LH_T48_NOISE_MAX);
    th->sync_min = lh_t48(&c, LH_T48_SYNC_MIN);
    th->ambient_min = lh_t48(&c, LH_T48_AMBIENT_MIN);
    th->sweep_span = th->sync_min - th->noise_max;
    th->sync_span = th->ambient_min - th->sync_min;
    th->code_edge[0] = lh_t48(&c, LH_T48_CODE_MIN);
    for (unsigned k = 1; k < 8u; k++)
        th->code_edge[k] = lh_t48(&c, LH_T48_CODE_EDGE1 + (k - 1u) * LH_T48_CODE_STEP);
    th->reorder_w = lh_t48(&c, LH_T48_REORDER);
    th->merge = lh_t48(&c, LH_T48_MERGE);
    th->station_dt = lh_t48(&c, LH_T48_STATION_DT);
    th->slot = lh_t48(&c, LH_T48_SLOT);
    th->place_tol = lh_t48(&c, LH_T48_PLACE_TOL);
    th->next_slot = th->slot - th->place_tol;
    th->acq_tol = lh_t48(&c, LH_T48_ACQ_TOL);
    th->win_lo = lh_t48(&c, LH_T48_WIN_LO);
    th->win_hi = lh_t48(&c, LH_T48_WIN_HI);
    th->win_span = th->win_hi - th->win_lo;
    /* T/4 = tick_hz / 240 ticks = tick_hz / 120 half ticks (T = 1/60 s) */
    th->half_quarter = c.tick_hz / 120u;
    th->half_quarter_frac = (float)(c.tick_hz % 120u) / 120.0f;
    th->rad_per_half = 0.5f * (6.28318531f * 60.0f / (float)c.tick_hz);
    th->half_mask = (c.flags & LH_CFG_CENTRE_FLOOR) ? 0u : 1u;
    /* clock rate, in 2^-16 ticks (per slot) */
    th->rate_clip = lh_q16_ticks((uint64_t)lh_t48(&c, LH_T48_RATE_CLIP) << 16);
    th->rate_band = lh_q16_ticks(((uint64_t)th->slot << 16) * LH_RATE_BAND_PPM / 1000000u);
    th->rate_max = lh_q16_ticks(((uint64_t)th->slot << 16) * LH_RATE_MAX_PPM / 1000000u);

    d->sweeper = -1;
    lh_rate_reset(d);
    for (unsigned s = 0; s < LH_MAX_STATIONS; s++)
        lh_ootx_init(&d->ootx[s]);
    lh_output_close(d);   /* points the first frame at the queue */
    lh_events_update(d);
    lh_fast_update(d);
}

/* lh_decoder_push: lh_reorder.c (the window is the per-pulse path) */

void lh_decoder_flush(lh_decoder_t *d)
{
    lh_reorder_drain(d);
    lh_flash_close(d);
    if (d->locked) {
        /* resolve the open slot without advancing into a blind one */
        if (d->ref_ok)
            lh_sweep_resolve(d);
        else
            lh_slot_drop_candidates(d);
        lh_slot_reset(d);
    }
    lh_output_close(d);
    lh_events_update(d);
    lh_fast_update(d);
}

size_t lh_decoder_run(lh_decoder_t *d, const lh_pulse_t *p, size_t n, lh_frame_t *out,
                      size_t cap)
{
    size_t w = 0;
    for (size_t i = 0; i < n; i++) {
        lh_decoder_push(d, &p[i]);
        while (w < cap && d->q_count > 0u)
            (void)lh_decoder_pop(d, &out[w++]);
    }
    while (w < cap && d->q_count > 0u)
        (void)lh_decoder_pop(d, &out[w++]);
    return w;
}

const lh_stats_t *lh_decoder_stats(const lh_decoder_t *d) { return &d->stats; }

bool lh_decoder_locked(const lh_decoder_t *d) { return d->locked; }

float lh_decoder_rate_ppm(const lh_decoder_t *d)
{
    if (d->rate_n == 0u)
        return NAN;
    /* (th.slot + rate_dev / 2^16) / (tick_hz / 120) - 1; tick_hz / 120 = half_quarter +
     * half_quarter_frac (lh_decoder_init), th.slot its rounding */
    const lh_thresholds_t *th = &d->th;
    const float nominal = (float)th->half_quarter + th->half_quarter_frac;
    const float dev = (float)(int32_t)(th->slot - th->half_quarter) - th->half_quarter_frac +
                      (float)d->rate_dev / 65536.0f;
    return dev / nominal * 1e6f;
}

const lh_ootx_t *lh_decoder_ootx(const lh_decoder_t *d, unsigned station)
{
    return station < LH_MAX_STATIONS ? &d->ootx[station] : NULL;
}

size_t lh_sizeof(unsigned what)
{
    switch (what) {
    case LH_SIZEOF_PULSE: return sizeof(lh_pulse_t);
    case LH_SIZEOF_FRAME: return sizeof(lh_frame_t);
    case LH_SIZEOF_STATS: return sizeof(lh_stats_t);
    case LH_SIZEOF_OOTX_INFO: return sizeof(lh_ootx_info_t);
    case LH_SIZEOF_MAX_CHANNELS: return LH_MAX_CHANNELS;
    case LH_SIZEOF_MAX_STATIONS: return LH_MAX_STATIONS;
    case LH_SIZEOF_DECODER: return sizeof(lh_decoder_t);
    case LH_SIZEOF_OOTX: return sizeof(lh_ootx_t);
    case LH_SIZEOF_READER: return sizeof(lh_frame_reader_t);
    case LH_SIZEOF_READER_STATS: return sizeof(lh_reader_stats_t);
    case LH_CONST_BOARD_TICK_HZ: return LH_BOARD_TICK_HZ;
    case LH_CONST_BOARD_COUNTER_BITS: return LH_BOARD_COUNTER_BITS;
    case LH_CONST_BOARD_MAX_CHANNELS: return LH_BOARD_MAX_CHANNELS;
    case LH_CONST_WIRE_VERSION: return LH_WIRE_VERSION;
    case LH_CONST_WIRE_MAX_PAYLOAD: return LH_WIRE_MAX_PAYLOAD;
    case LH_CONST_WIRE_MAX_ENCODED: return LH_WIRE_MAX_ENCODED;
    case LH_CONST_FRAME_QUEUE: return LH_FRAME_QUEUE;
    case LH_CONST_OOTX_MAX_PAYLOAD: return LH_OOTX_MAX_PAYLOAD;
    case LH_CONST_UART_BAUD: return LH_UART_BAUD;
    default: return 0;
    }
}
