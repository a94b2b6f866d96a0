/*
 * lh_decoder.h - portable Lighthouse V1 pulse decoder: pulses in, measurement frames out.
 *
 * C11, no heap, no hardware access: the same code runs on the STM32F407 boards and, through
 * the Python binding (lighthouse/firmware.py), on the host for the twin and for real recordings.
 *
 * Stages (firmware/src/; lh_decoder.c holds the configuration and the entry points):
 *   reorder   lh_reorder.c: pulse records arrive in falling-edge order and out of order
 *             across channels; a fixed window puts them back in rising-edge order (late
 *             ones are counted)
 *   classify  lh_classify.c: noise (too short), sweep, sync copy (with its 3-bit code),
 *             ambient (too long)
 *   lock      lh_lock.c: sync copies of one flash on several photodiodes are merged (time =
 *             earliest rising edge, length = longest copy: libsurvive's rule; a weak copy
 *             starts late); flashes are placed in the slot pattern by their spacing (~417 us
 *             between the stations' flashes of one slot, 8.333 ms between slots); a lone
 *             flash is placed only once the pattern is locked
 *   sweep     lh_sweep.c: angle = (centre of sweep pulse - sweeping station's flash) *
 *             2 pi / T - pi / 2, T = 1/60 s, the time of one rotor turn
 *   output    lh_output.c: the frame being filled and the output queue
 *   ootx      lh_ootx.c: each station's data bits are framed and checked (lh_ootx.h)
 *
 * A frame holds, for every channel, the angle from each station and rotor seen since the
 * last frame, with a bit for each one that is there; a frame closes when a slot would
 * overwrite an angle already in it (so once per 4-slot cycle with two stations).
 */
#ifndef LH_DECODER_H
#define LH_DECODER_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "lh_wire.h"

#ifdef __cplusplus
extern "C" {
#endif

/* V1 sync carries two stations (modes A and B, or b and c).  A what-if build with more
 * stations spaced like the second may raise this. */
#ifndef LH_MAX_STATIONS
#define LH_MAX_STATIONS 2
#endif
#define LH_AXES 2 /* 0 = horizontal rotor (azimuth), 1 = vertical rotor (elevation) */

/* The host build takes the Vive headset's 32 channels (for real recordings); a board build
 * sets it to its own channel count. */
#ifndef LH_MAX_CHANNELS
#define LH_MAX_CHANNELS 32
#endif

typedef struct {
    uint32_t tick_hz;      /* capture timer rate (LH_BOARD_TICK_HZ; 48 MHz for Vive devices) */
    uint8_t counter_bits;  /* 1..32 (LH_BOARD_COUNTER_BITS; 24 for the Crazyflie deck) */
    uint8_t n_channels;    /* 1..LH_MAX_CHANNELS */
    uint8_t n_stations;    /* stations expected in a slot group, 1..LH_MAX_STATIONS */
    uint8_t flags;         /* LH_CFG_* */
} lh_config_t;

/* Sweep centre at whole ticks, rise + floor(width / 2), as libsurvive computes it
 * (survive_process_gen1.c); without it the centre keeps its half tick (rise + width / 2
 * exactly), which halves the quantisation bias of an odd-width pulse. */
#define LH_CFG_CENTRE_FLOOR 0x01u
/* Angles from the nominal rotor period (tick_hz / 60 ticks), without the receiver clock-
 * rate correction (DECODER.md, "Clock rate"): as libsurvive computes them. */
#define LH_CFG_NOMINAL_RATE 0x02u

/* The boards' values, from lh_wire.h. */
void lh_config_default(lh_config_t *cfg);

typedef struct {
    uint32_t cycle;       /* frames emitted before this one */
    uint32_t t_ref;       /* flash tick of the first slot in the frame (station 0 position) */
    /* bit (LH_AXES * station + axis) set: angle present; bit (8 + LH_AXES * station + axis)
     * also set: the sweeping station's flash was not seen in that slot and its time was
     * extrapolated from its last flash (libsurvive's convention; DECODER.md) */
    uint16_t valid[LH_MAX_CHANNELS];
    float angle[LH_MAX_CHANNELS][LH_MAX_STATIONS][LH_AXES];     /* radians */
    uint32_t t_hit[LH_MAX_CHANNELS][LH_MAX_STATIONS][LH_AXES];  /* tick of sweep centre */
} lh_frame_t;

/* Every pulse that does not become an angle is counted in exactly one drop counter. */
typedef struct {
    uint32_t pulses_in;
    uint32_t bad_channel;        /* channel >= n_channels */
    uint32_t late;               /* arrived after the reorder window had passed its time */
    uint32_t reorder_overflow;   /* reorder window full: oldest released early */
    uint32_t noise;              /* shorter than a sweep can be */
    uint32_t ambient;            /* longer than a sync can be */
    uint32_t sync_copies;        /* pulses merged into flashes */
    uint32_t flashes;
    uint32_t flashes_unplaced;   /* flashes seen while unlocked, or off the slot pattern */
    uint32_t sweeps_unlocked;    /* sweep pulses while not locked */
    uint32_t sweeps_no_station;  /* sweeping station's flash not seen in this slot */
    uint32_t sweeps_outside;     /* sweep centre outside the station's laser-on window */
    uint32_t sweeps_ambiguous;   /* several candidate pulses on one channel in one slot */
    uint32_t angles_out;
    uint32_t frames_out;
    uint32_t frame_overflow;     /* output queue full: a frame was dropped */
    uint32_t locks;              /* times lock was acquired */
    uint32_t lock_losses;
    uint32_t ootx_frames_ok;
    uint32_t ootx_crc_errors;
    uint32_t ootx_framing_errors;
    /* extensions (appended; the fields above keep their order) */
    uint32_t sweeps_width;       /* winner outside 1/4 .. 3x the slot's mean sweep width */
    uint32_t flashes_bad_code;   /* merged flash whose longest copy is no valid sync code
                                  * (counted here, not in flashes_unplaced) */
    uint32_t ootx_aborted;       /* OOTX frames dropped because a station's bit was missed */
    uint32_t angles_extrapolated;/* of angles_out: flash time extrapolated (valid bit 8+) */
} lh_stats_t;

/* The state is a plain struct of fixed size (no heap) so that a board allocates it
 * statically; its fields are private to firmware/src.  lh_decoder_size() is for bindings. */
#include "lh_decoder_state.h"
size_t lh_decoder_size(void);

void lh_decoder_init(lh_decoder_t *d, const lh_config_t *cfg);
/* Feed one pulse record. */
void lh_decoder_push(lh_decoder_t *d, const lh_pulse_t *p);
/* End of stream: release the reorder window and close the open frame. */
void lh_decoder_flush(lh_decoder_t *d);
/* Take the oldest finished frame; false if none. */
bool lh_decoder_pop(lh_decoder_t *d, lh_frame_t *out);
/* Batch form for bindings: push n pulses, popping frames into out[0..cap); returns the
 * number written.  Frames that do not fit are counted in frame_overflow. */
size_t lh_decoder_run(lh_decoder_t *d, const lh_pulse_t *p, size_t n, lh_frame_t *out,
                      size_t cap);
const lh_stats_t *lh_decoder_stats(const lh_decoder_t *d);
bool lh_decoder_locked(const lh_decoder_t *d);
/* The receiver's clock rate against the stations', measured from the slot period: in ppm,
 * positive when the receiver's ticks are fast (a slot takes more of them than tick_hz /
 * 120).  NaN until a station's flash was measured twice in a row while locked. */
float lh_decoder_rate_ppm(const lh_decoder_t *d);
/* Last good OOTX frame of a station (info->valid false until one arrived), or NULL if
 * station >= LH_MAX_STATIONS.  Per-station OOTX counters are in the lh_ootx_t. */
const lh_ootx_t *lh_decoder_ootx(const lh_decoder_t *d, unsigned station);
/* Compile-time sizes for bindings, so that they can check their mirror of the structs. */
enum {
    LH_SIZEOF_PULSE = 0,      /* sizeof(lh_pulse_t) */
    LH_SIZEOF_FRAME = 1,      /* sizeof(lh_frame_t) */
    LH_SIZEOF_STATS = 2,      /* sizeof(lh_stats_t) */
    LH_SIZEOF_OOTX_INFO = 3,  /* sizeof(lh_ootx_info_t) */
    LH_SIZEOF_MAX_CHANNELS = 4,
    LH_SIZEOF_MAX_STATIONS = 5,
    LH_SIZEOF_DECODER = 6,    /* sizeof(lh_decoder_t) */
    LH_SIZEOF_OOTX = 7,       /* sizeof(lh_ootx_t) */
    LH_SIZEOF_READER = 8,     /* sizeof(lh_frame_reader_t) (lh_frame.h) */
    LH_SIZEOF_READER_STATS = 9,
    /* and the wire constants of lh_wire.h, so that a binding reads them from the build */
    LH_CONST_BOARD_TICK_HZ = 10,
    LH_CONST_BOARD_COUNTER_BITS = 11,
    LH_CONST_BOARD_MAX_CHANNELS = 12,
    LH_CONST_WIRE_VERSION = 13,
    LH_CONST_WIRE_MAX_PAYLOAD = 14,
    LH_CONST_WIRE_MAX_ENCODED = 15,
    LH_CONST_FRAME_QUEUE = 16,
    LH_CONST_OOTX_MAX_PAYLOAD = 17,
    LH_CONST_UART_BAUD = 18,
};
size_t lh_sizeof(unsigned what);

#ifdef __cplusplus
}
#endif

#endif /* LH_DECODER_H */
