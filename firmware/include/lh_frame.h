/*
 * lh_frame.h - the wire frame of lh_wire.h: encoder and streaming reader (no heap).
 *   frame = COBS(header | payload | crc32(header | payload)) 0x00
 * Also the ANGLES payload (one lh_frame_t) in its compact wire form; see firmware/WIRE.md.
 */
#ifndef LH_FRAME_H
#define LH_FRAME_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "lh_decoder.h"
#include "lh_wire.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Encode one frame into out (room for LH_WIRE_MAX_ENCODED is always enough); returns the
 * bytes written including the 0x00 delimiter, 0 if len > LH_WIRE_MAX_PAYLOAD or cap is too
 * small. */
size_t lh_frame_encode(uint8_t type, uint16_t seq, const uint8_t *payload, size_t len,
                       uint8_t *out, size_t cap);

typedef struct {
    uint32_t frames_ok;
    uint32_t crc_errors;      /* COBS fine, CRC wrong */
    uint32_t framing_errors;  /* not COBS, shorter than header + crc, wrong version or length */
    uint32_t oversize;        /* more bytes than LH_WIRE_MAX_ENCODED before a delimiter */
    uint32_t lost;            /* frames missing by sequence-number gap between good frames */
    uint32_t bytes_discarded; /* bytes (with their delimiter) of frames not delivered */
} lh_reader_stats_t;

typedef struct {
    lh_reader_stats_t stats;
    bool have_seq;
    bool skipping;            /* oversize: drop bytes until the next delimiter */
    uint16_t last_seq;
    size_t n;                 /* bytes in buf */
    uint8_t buf[LH_WIRE_MAX_ENCODED];
    /* the frame delivered by the last call that reported one (payload points into buf) */
    uint8_t type;
    uint16_t seq;
    uint16_t payload_len;
    const uint8_t *payload;
} lh_frame_reader_t;

void lh_frame_reader_init(lh_frame_reader_t *r);
/* Consume bytes until one frame is complete or the input is used up.  Returns the number
 * of bytes consumed; *got is set when r->type/seq/payload hold a good frame, valid until
 * the next call. */
size_t lh_frame_reader_feed(lh_frame_reader_t *r, const uint8_t *data, size_t n, bool *got);

/* ANGLES payload: u32 cycle, u32 t_ref, u8 n_entries, u8 n_stations, then per channel
 * with any angle: u8 channel, u8 mask (bit LH_AXES*station+axis), u8 extrapolated mask
 * (same bits), and per set bit of mask in ascending order: f32 angle, u32 t_hit.
 * Returns the length, 0 if it does not fit. */
size_t lh_angles_payload_encode(const lh_frame_t *f, unsigned n_channels, unsigned n_stations,
                                uint8_t *out, size_t cap);
/* Inverse; frame fields not in the payload are zeroed.  false if malformed. */
bool lh_angles_payload_decode(const uint8_t *in, size_t n, lh_frame_t *f);

#ifdef __cplusplus
}
#endif

#endif /* LH_FRAME_H */
