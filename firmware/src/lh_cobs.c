/* lh_cobs.c - COBS encoder (streaming and one-shot) and decoder. */
#include "lh_cobs.h"

void lh_cobs_enc_begin(lh_cobs_enc_t *e, uint8_t *out, size_t cap)
{
    e->out = out;
    e->cap = cap;
    e->code_pos = 0;
    e->pos = 1;       /* position 0 is reserved for the first code byte */
    e->code = 1;
    e->overflow = cap < 1u;
}

static void lh_cobs_enc_finish_block(lh_cobs_enc_t *e)
{
    if (!e->overflow)
        e->out[e->code_pos] = e->code;
    e->code_pos = e->pos;
    e->pos++;
    e->code = 1;
    if (e->code_pos >= e->cap)
        e->overflow = true;
}

void lh_cobs_enc_put(lh_cobs_enc_t *e, uint8_t byte)
{
    if (byte == 0u) {
        lh_cobs_enc_finish_block(e);
        return;
    }
    if (e->pos >= e->cap)
        e->overflow = true;
    if (!e->overflow)
        e->out[e->pos] = byte;
    e->pos++;
    e->code++;
    if (e->code == 0xFFu)
        lh_cobs_enc_finish_block(e);
}

void lh_cobs_enc_write(lh_cobs_enc_t *e, const uint8_t *data, size_t n)
{
    for (size_t i = 0; i < n; i++)
        lh_cobs_enc_put(e, data[i]);
}

size_t lh_cobs_enc_end(lh_cobs_enc_t *e)
{
    if (e->overflow || e->code_pos >= e->cap)
        return 0;
    /* The last block is always closed, even when it is empty after a 254-byte run: that
     * costs one byte at most and keeps the decoder simple (a trailing 0xFF block then a
     * 0x01 block decodes to the same bytes). */
    e->out[e->code_pos] = e->code;
    return e->pos;
}

size_t lh_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    lh_cobs_enc_t e;
    lh_cobs_enc_begin(&e, out, cap);
    lh_cobs_enc_write(&e, in, n);
    return lh_cobs_enc_end(&e);
}

size_t lh_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    size_t r = 0, w = 0;
    while (r < n) {
        uint8_t code = in[r];
        if (code == 0u)
            return SIZE_MAX;
        r++;
        size_t run = (size_t)code - 1u;
        if (run > n - r)
            return SIZE_MAX;
        if (w + run > cap)
            return SIZE_MAX;
        for (size_t i = 0; i < run; i++) {
            uint8_t b = in[r + i];
            if (b == 0u)
                return SIZE_MAX;
            out[w + i] = b;   /* w + i <= r + i - 1: safe in place */
        }
        r += run;
        w += run;
        /* a block shorter than 254 data bytes ends in an implied zero, except at the end */
        if (code != 0xFFu && r < n) {
            if (w >= cap)
                return SIZE_MAX;
            out[w++] = 0u;
        }
    }
    return w;
}
