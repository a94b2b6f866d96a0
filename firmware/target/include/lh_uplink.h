/*
 * lh_uplink.h - the board's main-loop side, hardware-free: drains the pulse ring into
 * LH_FRAME_PULSES frames of up to LH_UPLINK_BATCH records, sends LH_FRAME_STATUS about once
 * a second and, when the board decodes (LH_ONBOARD_DECODE), LH_FRAME_ANGLES frames.  Frames
 * are encoded by the core's lh_frame_encode (lh_frame.h) and handed to one lh_output_t.
 */
#ifndef LH_UPLINK_H
#define LH_UPLINK_H

#include <stdbool.h>
#include <stdint.h>

#include "lh_edges.h"
#include "lh_output.h"
#include "lh_ring.h"
#include "lh_wire.h"

#if LH_ONBOARD_DECODE
#include "lh_decoder.h"
#endif

#define LH_UPLINK_BATCH (LH_WIRE_MAX_PAYLOAD / LH_PULSE_RECORD_SIZE) /* 128 records */
#ifndef LH_UPLINK_FLUSH_TICKS
#define LH_UPLINK_FLUSH_TICKS (LH_BOARD_TICK_HZ / 100u) /* a partial batch waits <= 10 ms */
#endif
#ifndef LH_UPLINK_STATUS_TICKS
#define LH_UPLINK_STATUS_TICKS LH_BOARD_TICK_HZ /* one STATUS frame a second */
#endif

typedef struct {
    const lh_output_t *out;
    lh_ring_t *ring;
    const lh_edges_t *edges;    /* for pulses_captured; may be NULL */
    bool send_pulses;
    uint8_t n_channels;
    uint16_t seq;
    uint16_t n;                 /* records in batch */
    uint32_t batch_start;       /* tick when the first record of the batch was taken */
    uint32_t last_status;
    uint32_t frames_sent;
    uint32_t output_drops;
    uint32_t angles_frames;
    lh_pulse_t batch[LH_UPLINK_BATCH];
    uint8_t enc[LH_WIRE_MAX_ENCODED];
#if LH_ONBOARD_DECODE
    lh_decoder_t dec;
    lh_frame_t frame;
#endif
} lh_uplink_t;

void lh_uplink_init(lh_uplink_t *u, const lh_output_t *out, lh_ring_t *ring,
                    const lh_edges_t *edges, unsigned n_channels, bool send_pulses,
                    uint32_t now);
/* One main-loop step at tick `now`: take records, send what is due. */
void lh_uplink_poll(lh_uplink_t *u, uint32_t now);
/* Send any partial batch and a STATUS frame now (stop, or end of a test). */
void lh_uplink_flush(lh_uplink_t *u, uint32_t now);
/* Encode and hand over one frame; counts frames_sent or output_drops. */
bool lh_uplink_send(lh_uplink_t *u, uint8_t type, const void *payload, uint16_t len);
void lh_uplink_status(const lh_uplink_t *u, uint32_t now, lh_board_status_t *st);

#endif /* LH_UPLINK_H */
