/* lh_uplink.c - ring -> frames -> output; see lh_uplink.h. */
#include "lh_uplink.h"

#include <string.h>

#include "lh_frame.h"

_Static_assert(sizeof(lh_board_status_t) == LH_BOARD_STATUS_SIZE, "status payload layout");
_Static_assert(LH_UPLINK_BATCH * LH_PULSE_RECORD_SIZE <= LH_WIRE_MAX_PAYLOAD, "batch fits");

#if LH_ONBOARD_DECODE
/* ANGLES payload bound (lh_frame.h): 10 bytes, then per channel 2 + 8 per angle. */
#define LH_ANGLES_MAX (10u + LH_MAX_CHANNELS * (2u + LH_MAX_STATIONS * LH_AXES * 8u))
_Static_assert(LH_ANGLES_MAX <= LH_WIRE_MAX_PAYLOAD, "one decoded frame fits a wire frame");
static uint8_t lh_angles_buf[LH_ANGLES_MAX];
#endif

void lh_uplink_init(lh_uplink_t *u, const lh_output_t *out, lh_ring_t *ring,
                    const lh_edges_t *edges, unsigned n_channels, bool send_pulses,
                    uint32_t now)
{
    memset(u, 0, sizeof *u);
    u->out = out;
    u->ring = ring;
    u->edges = edges;
    u->send_pulses = send_pulses;
    u->n_channels = (uint8_t)n_channels;
    u->last_status = now;
#if LH_ONBOARD_DECODE
    lh_config_t cfg;
    lh_config_default(&cfg);
    cfg.n_channels = (uint8_t)n_channels;
    lh_decoder_init(&u->dec, &cfg);
#else
    (void)n_channels;
#endif
}

bool lh_uplink_send(lh_uplink_t *u, uint8_t type, const void *payload, uint16_t len)
{
    size_t n = lh_frame_encode(type, u->seq, (const uint8_t *)payload, len, u->enc,
                               sizeof u->enc);
    u->seq++; /* a frame that is not sent still used its number: the reader sees the gap */
    if (n != 0u && u->out->write(u->out->ctx, u->enc, n)) {
        u->frames_sent++;
        return true;
    }
    u->output_drops++;
    return false;
}

void lh_uplink_status(const lh_uplink_t *u, uint32_t now, lh_board_status_t *st)
{
    st->uptime_ticks = now;
    st->pulses_captured = u->edges ? u->edges->stats.pulses : lh_ring_pushed(u->ring);
    st->ring_overflows = lh_ring_overflows(u->ring);
    st->frames_sent = u->frames_sent;
    st->output_drops = u->output_drops;
}

static bool lh_busy(const lh_uplink_t *u) { return u->out->busy && u->out->busy(u->out->ctx); }

/* Send the batch; false (batch kept) while the output is busy. */
static bool lh_flush_pulses(lh_uplink_t *u)
{
    if (u->n == 0u) {
        return true;
    }
    if (u->send_pulses) {
        if (lh_busy(u)) {
            return false;
        }
        /* The records go out as they lie in memory: the Cortex-M4 is little-endian and
         * lh_pulse_t has no padding, which is the wire layout of lh_wire.h. */
        (void)lh_uplink_send(u, LH_FRAME_PULSES, u->batch,
                             (uint16_t)(u->n * LH_PULSE_RECORD_SIZE));
    }
    u->n = 0u;
    return true;
}

#if LH_ONBOARD_DECODE
static void lh_send_angles(lh_uplink_t *u)
{
    while (!lh_busy(u) && lh_decoder_pop(&u->dec, &u->frame)) {
        size_t n = lh_angles_payload_encode(&u->frame, u->n_channels, LH_MAX_STATIONS,
                                            lh_angles_buf, sizeof lh_angles_buf);
        if (n == 0u) {
            u->output_drops++;
            continue;
        }
        if (lh_uplink_send(u, LH_FRAME_ANGLES, lh_angles_buf, (uint16_t)n)) {
            u->angles_frames++;
        }
    }
}
#endif

/* Move records from the ring into the batch, sending full batches while the output takes
 * them; stops when the ring is empty or the output is busy with a full batch waiting. */
static void lh_drain(lh_uplink_t *u, uint32_t now)
{
    for (;;) {
        if (u->n == LH_UPLINK_BATCH && !lh_flush_pulses(u)) {
            break; /* output busy: the rest waits in the ring */
        }
        uint16_t first = u->n;
        size_t got = lh_ring_pop(u->ring, &u->batch[first], LH_UPLINK_BATCH - first);
        if (got == 0u) {
            break;
        }
        if (first == 0u) {
            u->batch_start = now;
        }
        u->n = (uint16_t)(first + got);
#if LH_ONBOARD_DECODE
        for (size_t i = 0; i < got; i++) {
            lh_decoder_push(&u->dec, &u->batch[first + i]);
        }
        lh_send_angles(u);
#endif
    }
}

static void lh_send_status(lh_uplink_t *u, uint32_t now)
{
    lh_board_status_t st;
    lh_uplink_status(u, now, &st);
    (void)lh_uplink_send(u, LH_FRAME_STATUS, &st, LH_BOARD_STATUS_SIZE);
    u->last_status = now;
}

void lh_uplink_poll(lh_uplink_t *u, uint32_t now)
{
    lh_drain(u, now);
    if (u->n != 0u && (uint32_t)(now - u->batch_start) >= LH_UPLINK_FLUSH_TICKS) {
        (void)lh_flush_pulses(u);
    }
    if ((uint32_t)(now - u->last_status) >= LH_UPLINK_STATUS_TICKS && !lh_busy(u)) {
        lh_send_status(u, now);
    }
}

void lh_uplink_flush(lh_uplink_t *u, uint32_t now)
{
    do {
        lh_drain(u, now);
        while (!lh_flush_pulses(u)) {
        }
    } while (lh_ring_count(u->ring) != 0u);
    while (lh_busy(u)) {
    }
    lh_send_status(u, now);
}
