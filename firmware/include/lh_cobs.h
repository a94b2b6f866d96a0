/* lh_cobs.h - Consistent Overhead Byte Stuffing (Cheshire & Baker, IEEE/ACM ToN 7(2), 1999).
 * The encoded block holds no 0x00; frames are delimited by a single 0x00 (not written here). */
#ifndef LH_COBS_H
#define LH_COBS_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Largest encoding of n bytes: n + n/254 + 1. */
#define LH_COBS_MAX_ENCODED(n) ((n) + (n) / 254u + 1u)

/* Streaming encoder: put bytes one at a time straight into the output buffer. */
typedef struct {
    uint8_t *out;
    size_t cap;
    size_t pos;       /* next write position */
    size_t code_pos;  /* where the current block's code byte goes */
    uint8_t code;     /* 1 + bytes in the current block */
    bool overflow;    /* cap was too small: the output is unusable */
} lh_cobs_enc_t;

void lh_cobs_enc_begin(lh_cobs_enc_t *e, uint8_t *out, size_t cap);
void lh_cobs_enc_put(lh_cobs_enc_t *e, uint8_t byte);
void lh_cobs_enc_write(lh_cobs_enc_t *e, const uint8_t *data, size_t n);
/* Close the last block; returns the encoded length, 0 on overflow. */
size_t lh_cobs_enc_end(lh_cobs_enc_t *e);

/* One-shot forms.  encode returns the length (0 if cap too small); decode returns the
 * decoded length or SIZE_MAX if the input is not valid COBS (a zero inside, a code byte
 * pointing past the end) or does not fit.  decode may work in place (out == in). */
size_t lh_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);
size_t lh_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

#ifdef __cplusplus
}
#endif

#endif /* LH_COBS_H */
