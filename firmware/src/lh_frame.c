/* lh_frame.c - wire frames: header | payload | crc32, COBS-encoded, 0x00-delimited. */
#include "lh_frame.h"

#include <string.h>

#include "lh_cobs.h"
#include "lh_crc32.h"

static void lh_put_u16(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
}

static void lh_put_u32(uint8_t *p, uint32_t v)
{
    lh_put_u16(p, v & 0xFFFFu);
    lh_put_u16(p + 2, v >> 16);
}

static uint32_t lh_get_u16(const uint8_t *p) { return (uint32_t)p[0] | ((uint32_t)p[1] << 8); }

static uint32_t lh_get_u32(const uint8_t *p) { return lh_get_u16(p) | (lh_get_u16(p + 2) << 16); }

size_t lh_frame_encode(uint8_t type, uint16_t seq, const uint8_t *payload, size_t len,
                       uint8_t *out, size_t cap)
{
    if (len > LH_WIRE_MAX_PAYLOAD || (len > 0u && payload == NULL))
        return 0;
    uint8_t hdr[LH_WIRE_HEADER_SIZE];
    hdr[0] = (uint8_t)LH_WIRE_VERSION;
    hdr[1] = type;
    lh_put_u16(hdr + 2, seq);
    lh_put_u16(hdr + 4, (uint32_t)len);
    uint32_t crc = lh_crc32(0, hdr, sizeof hdr);
    crc = lh_crc32(crc, payload, len);
    uint8_t tail[LH_WIRE_CRC_SIZE];
    lh_put_u32(tail, crc);

    /* A leading delimiter too: garbage on the line before this frame (a reset board, noise)
     * ends at it, so it costs the garbage and never this frame. */
    if (cap < 2u)
        return 0;
    out[0] = 0u;
    lh_cobs_enc_t e;
    lh_cobs_enc_begin(&e, out + 1, cap - 1u);
    lh_cobs_enc_write(&e, hdr, sizeof hdr);
    lh_cobs_enc_write(&e, payload, len);
    lh_cobs_enc_write(&e, tail, sizeof tail);
    size_t n = lh_cobs_enc_end(&e);
    if (n == 0u || n + 1u >= cap)
        return 0;
    out[n + 1u] = 0u;
    return n + 2u;
}

void lh_frame_reader_init(lh_frame_reader_t *r)
{
    memset(r, 0, sizeof *r);
}

/* A delimiter arrived: decide about the bytes collected since the last one. */
static bool lh_reader_close(lh_frame_reader_t *r)
{
    size_t n = r->n;
    r->n = 0;
    if (r->skipping) {               /* oversize frame: already counted, bytes discarded */
        r->skipping = false;
        r->stats.bytes_discarded++;  /* its delimiter */
        return false;
    }
    if (n == 0u)                     /* idle delimiter between frames */
        return false;
    size_t m = lh_cobs_decode(r->buf, n, r->buf, sizeof r->buf);
    const size_t overhead = LH_WIRE_HEADER_SIZE + LH_WIRE_CRC_SIZE;
    if (m == SIZE_MAX || m < overhead) {          /* not COBS, or too short to be a frame */
        r->stats.framing_errors++;
        r->stats.bytes_discarded += (uint32_t)n + 1u;
        return false;
    }
    if (lh_crc32(0, r->buf, m - LH_WIRE_CRC_SIZE) != lh_get_u32(r->buf + m - LH_WIRE_CRC_SIZE)) {
        r->stats.crc_errors++;
        r->stats.bytes_discarded += (uint32_t)n + 1u;
        return false;
    }
    if (r->buf[0] != LH_WIRE_VERSION || lh_get_u16(r->buf + 4) != m - overhead) {
        r->stats.framing_errors++;                /* intact, but not a frame we can read */
        r->stats.bytes_discarded += (uint32_t)n + 1u;
        return false;
    }
    r->type = r->buf[1];
    r->seq = (uint16_t)lh_get_u16(r->buf + 2);
    r->payload_len = (uint16_t)(m - LH_WIRE_HEADER_SIZE - LH_WIRE_CRC_SIZE);
    r->payload = r->buf + LH_WIRE_HEADER_SIZE;
    if (r->have_seq)
        r->stats.lost += (uint32_t)((uint16_t)(r->seq - r->last_seq - 1u));
    r->have_seq = true;
    r->last_seq = r->seq;
    r->stats.frames_ok++;
    return true;
}

size_t lh_frame_reader_feed(lh_frame_reader_t *r, const uint8_t *data, size_t n, bool *got)
{
    *got = false;
    for (size_t i = 0; i < n; i++) {
        uint8_t b = data[i];
        if (b == 0u) {
            if (lh_reader_close(r)) {
                *got = true;
                return i + 1u;
            }
            continue;
        }
        if (r->skipping) {
            r->stats.bytes_discarded++;
            continue;
        }
        if (r->n >= sizeof r->buf) {
            r->stats.oversize++;
            r->stats.bytes_discarded += (uint32_t)r->n + 1u;
            r->n = 0;
            r->skipping = true;
            continue;
        }
        r->buf[r->n++] = b;
    }
    return n;
}

/* ---- ANGLES payload ------------------------------------------------------------------- */

static uint32_t lh_f2u(float f)
{
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
}

static float lh_u2f(uint32_t u)
{
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

size_t lh_angles_payload_encode(const lh_frame_t *f, unsigned n_channels, unsigned n_stations,
                                uint8_t *out, size_t cap)
{
    if (n_channels > LH_MAX_CHANNELS || n_stations > LH_MAX_STATIONS || cap < 10u)
        return 0;
    lh_put_u32(out, f->cycle);
    lh_put_u32(out + 4, f->t_ref);
    out[9] = (uint8_t)n_stations;
    size_t pos = 10;
    unsigned entries = 0;
    const unsigned nbits = n_stations * LH_AXES;
    for (unsigned ch = 0; ch < n_channels; ch++) {
        unsigned mask = f->valid[ch] & ((1u << nbits) - 1u);
        if (mask == 0u)
            continue;
        if (pos + 3u > cap)
            return 0;
        out[pos++] = (uint8_t)ch;
        out[pos++] = (uint8_t)mask;
        out[pos++] = (uint8_t)((f->valid[ch] >> 8) & mask);
        for (unsigned b = 0; b < nbits; b++) {
            if (!(mask & (1u << b)))
                continue;
            if (pos + 8u > cap)
                return 0;
            unsigned s = b / LH_AXES, a = b % LH_AXES;
            lh_put_u32(out + pos, lh_f2u(f->angle[ch][s][a]));
            lh_put_u32(out + pos + 4, f->t_hit[ch][s][a]);
            pos += 8;
        }
        entries++;
    }
    out[8] = (uint8_t)entries;
    return pos;
}

bool lh_angles_payload_decode(const uint8_t *in, size_t n, lh_frame_t *f)
{
    memset(f, 0, sizeof *f);
    if (n < 10u)
        return false;
    f->cycle = lh_get_u32(in);
    f->t_ref = lh_get_u32(in + 4);
    unsigned entries = in[8], n_stations = in[9];
    if (n_stations > LH_MAX_STATIONS)
        return false;
    size_t pos = 10;
    const unsigned nbits = n_stations * LH_AXES;
    for (unsigned e = 0; e < entries; e++) {
        if (pos + 3u > n)
            return false;
        unsigned ch = in[pos], mask = in[pos + 1], xmask = in[pos + 2];
        pos += 3;
        if (ch >= LH_MAX_CHANNELS || (mask >> nbits) != 0u || (xmask & ~mask) != 0u)
            return false;
        f->valid[ch] = (uint16_t)(mask | (xmask << 8));
        for (unsigned b = 0; b < nbits; b++) {
            if (!(mask & (1u << b)))
                continue;
            if (pos + 8u > n)
                return false;
            unsigned s = b / LH_AXES, a = b % LH_AXES;
            f->angle[ch][s][a] = lh_u2f(lh_get_u32(in + pos));
            f->t_hit[ch][s][a] = lh_get_u32(in + pos + 4);
            pos += 8;
        }
    }
    return pos == n;
}
