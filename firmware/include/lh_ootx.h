/*
 * lh_ootx.h - OOTX: the slow data channel a V1 base station sends one bit per sync flash.
 *
 * Framing (libsurvive ootx_decoder.c, Crazyflie ootx_decoder.c, LighthouseRedox
 * "Base Station.md"; bit and byte order checked against the real capture, DECODER.md):
 *   preamble  17 zeros then a one (a payload cannot hold 17 zeros in a row: see stuffing)
 *   words     16 bits, most significant bit first, each followed by a stuffing bit = 1
 *             (a 0 there is a framing error: the decoder drops the frame and resyncs)
 *   length    first word, payload length in bytes, byte-swapped (the low byte is sent first)
 *   payload   the bytes in the order sent (high byte of each word first), padded to even
 *   crc32     two words: zlib CRC-32 of the payload (unpadded length), little-endian bytes
 * No heap; one lh_ootx_t per station.
 */
#ifndef LH_OOTX_H
#define LH_OOTX_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* v6 is 33 bytes; longer announced lengths are framing errors. */
#define LH_OOTX_MAX_PAYLOAD 64u
#define LH_OOTX_PREAMBLE_ZEROS 17u

/* Decoded protocol-6 payload (index [0] = horizontal rotor, [1] = vertical). */
typedef struct {
    bool valid;            /* a frame with a good CRC has been decoded */
    uint16_t fw_version;   /* low 6 bits: protocol version (6), upper bits: firmware */
    uint32_t id;
    float phase[2];
    float tilt[2];
    uint8_t unlock_count;
    uint8_t hw_version;
    float curve[2];
    int8_t accel_dir[3];
    float gibphase[2];
    float gibmag[2];
    uint8_t mode;
    uint8_t faults;
    uint16_t payload_len;  /* raw payload as received (CRC-checked) */
    uint8_t payload[LH_OOTX_MAX_PAYLOAD];
} lh_ootx_info_t;

typedef struct {
    uint32_t zeros;      /* consecutive zero bits seen (preamble search) */
    uint8_t stage;       /* 0 hunting, 1 length word, 2 payload, 3 crc */
    uint8_t nbits;       /* bits of the current word received, 16 = expect stuffing bit */
    uint16_t word;
    uint16_t len;        /* announced payload length */
    uint16_t pos;        /* payload bytes stored */
    uint32_t crc_rx;
    uint8_t crc_bytes;
    uint8_t buf[LH_OOTX_MAX_PAYLOAD];
    uint32_t frames_ok;
    uint32_t crc_errors;
    uint32_t framing_errors; /* stuffing bit 0, or announced length too long */
    uint32_t aborted;        /* frames abandoned because a bit was known to be missing */
    lh_ootx_info_t info;     /* last good frame */
} lh_ootx_t;

enum {
    LH_OOTX_NONE = 0,      /* bit absorbed */
    LH_OOTX_FRAME_OK = 1,  /* a frame with a good CRC completed; info updated */
    LH_OOTX_CRC_ERROR = 2,
    LH_OOTX_FRAMING_ERROR = 3,
};

void lh_ootx_init(lh_ootx_t *o);
/* Feed the next data bit of this station; returns LH_OOTX_*. */
int lh_ootx_push_bit(lh_ootx_t *o, unsigned bit);
/* A bit of this station is known to be missing (its flash was not seen): drop the frame in
 * progress and hunt for the next preamble. */
void lh_ootx_abort(lh_ootx_t *o);
/* Decode a v6 payload (>= 33 bytes) into info (fields only; payload copy left to caller). */
bool lh_ootx_parse_v6(const uint8_t *payload, size_t len, lh_ootx_info_t *info);
/* IEEE 754 binary16 -> float (normals, subnormals, inf, nan). */
float lh_half_to_float(uint16_t h);

#ifdef __cplusplus
}
#endif

#endif /* LH_OOTX_H */
