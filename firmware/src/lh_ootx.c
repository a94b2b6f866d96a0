/* lh_ootx.c - OOTX framing, CRC check and the protocol-6 payload (see lh_ootx.h). */
#include "lh_ootx.h"

#include <string.h>

#include "lh_crc32.h"

enum { ST_HUNT = 0, ST_LEN = 1, ST_PAYLOAD = 2, ST_CRC = 3 };

void lh_ootx_init(lh_ootx_t *o)
{
    memset(o, 0, sizeof *o);
}

static void lh_ootx_hunt(lh_ootx_t *o)
{
    o->stage = ST_HUNT;
    o->nbits = 0;
    o->word = 0;
}

void lh_ootx_abort(lh_ootx_t *o)
{
    if (o->stage != ST_HUNT)
        o->aborted++;
    lh_ootx_hunt(o);
    o->zeros = 0;   /* the missing bit may have been a 1: restart the preamble count */
}

float lh_half_to_float(uint16_t h)
{
    uint32_t sign = ((uint32_t)h & 0x8000u) << 16;
    uint32_t exp = ((uint32_t)h >> 10) & 0x1Fu;
    uint32_t man = (uint32_t)h & 0x3FFu;
    uint32_t bits;
    if (exp == 0u) {
        if (man == 0u) {
            bits = sign;
        } else {                         /* subnormal: normalise */
            exp = 127u - 15u + 1u;
            while (!(man & 0x400u)) {
                man <<= 1;
                exp--;
            }
            man &= 0x3FFu;
            bits = sign | (exp << 23) | (man << 13);
        }
    } else if (exp == 0x1Fu) {           /* inf / nan */
        bits = sign | 0x7F800000u | (man << 13);
    } else {
        bits = sign | ((exp + 127u - 15u) << 23) | (man << 13);
    }
    float f;
    memcpy(&f, &bits, sizeof f);
    return f;
}

static uint16_t lh_le16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }

static float lh_f16(const uint8_t *p) { return lh_half_to_float(lh_le16(p)); }

bool lh_ootx_parse_v6(const uint8_t *p, size_t len, lh_ootx_info_t *info)
{
    if (len < 33u)
        return false;
    info->fw_version = lh_le16(p + 0);
    info->id = (uint32_t)lh_le16(p + 2) | ((uint32_t)lh_le16(p + 4) << 16);
    info->phase[0] = lh_f16(p + 6);
    info->phase[1] = lh_f16(p + 8);
    info->tilt[0] = lh_f16(p + 10);
    info->tilt[1] = lh_f16(p + 12);
    info->unlock_count = p[14];
    info->hw_version = p[15];
    info->curve[0] = lh_f16(p + 16);
    info->curve[1] = lh_f16(p + 18);
    for (unsigned i = 0; i < 3u; i++)
        info->accel_dir[i] = (int8_t)p[20 + i];
    info->gibphase[0] = lh_f16(p + 23);
    info->gibphase[1] = lh_f16(p + 25);
    info->gibmag[0] = lh_f16(p + 27);
    info->gibmag[1] = lh_f16(p + 29);
    info->mode = p[31];
    info->faults = p[32];
    return true;
}

static int lh_ootx_word(lh_ootx_t *o, uint16_t w)
{
    switch (o->stage) {
    case ST_LEN:
        /* the low byte of the length is sent first (checked on the real capture: 0x2100
         * arrives for the 33-byte v6 payload) */
        o->len = (uint16_t)((w >> 8) | ((w & 0xFFu) << 8));
        if (o->len == 0u || o->len > LH_OOTX_MAX_PAYLOAD) {
            o->framing_errors++;
            lh_ootx_hunt(o);
            return LH_OOTX_FRAMING_ERROR;
        }
        o->pos = 0;
        o->stage = ST_PAYLOAD;
        return LH_OOTX_NONE;
    case ST_PAYLOAD:
        o->buf[o->pos++] = (uint8_t)(w >> 8);
        if (o->pos < o->len)
            o->buf[o->pos++] = (uint8_t)(w & 0xFFu);   /* else: the pad byte */
        if (o->pos >= o->len) {
            o->stage = ST_CRC;
            o->crc_rx = 0;
            o->crc_bytes = 0;
        }
        return LH_OOTX_NONE;
    case ST_CRC:
        o->crc_rx |= (uint32_t)(w >> 8) << (8u * o->crc_bytes);
        o->crc_rx |= (uint32_t)(w & 0xFFu) << (8u * (o->crc_bytes + 1u));
        o->crc_bytes = (uint8_t)(o->crc_bytes + 2u);
        if (o->crc_bytes < 4u)
            return LH_OOTX_NONE;
        lh_ootx_hunt(o);
        if (lh_crc32(0, o->buf, o->len) != o->crc_rx) {
            o->crc_errors++;
            return LH_OOTX_CRC_ERROR;
        }
        o->frames_ok++;
        lh_ootx_info_t *in = &o->info;
        if (lh_ootx_parse_v6(o->buf, o->len, in)) {
            in->valid = true;
        }
        in->payload_len = o->len;
        memcpy(in->payload, o->buf, o->len);
        return LH_OOTX_FRAME_OK;
    default:
        lh_ootx_hunt(o);
        return LH_OOTX_NONE;
    }
}

int lh_ootx_push_bit(lh_ootx_t *o, unsigned bit)
{
    bit &= 1u;
    bool preamble = bit && o->zeros >= LH_OOTX_PREAMBLE_ZEROS;
    o->zeros = bit ? 0u : o->zeros + 1u;
    if (o->stage == ST_HUNT) {
        if (preamble) {
            o->stage = ST_LEN;
            o->nbits = 0;
            o->word = 0;
        }
        return LH_OOTX_NONE;
    }
    if (o->nbits < 16u) {
        o->word = (uint16_t)(((unsigned)o->word << 1) | bit);
        o->nbits++;
        return LH_OOTX_NONE;
    }
    /* stuffing bit */
    if (!bit) {
        o->framing_errors++;
        lh_ootx_hunt(o);
        return LH_OOTX_FRAMING_ERROR;
    }
    o->nbits = 0;
    uint16_t w = o->word;
    o->word = 0;
    return lh_ootx_word(o, w);
}
