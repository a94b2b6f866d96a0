/*
 * fuzz_reader.c - libFuzzer target: bytes -> lh_frame_reader_feed in chunks.
 *
 * The first byte picks the chunk size (1..256), so frames split across feeds are covered.
 * Checks beyond the sanitizers: consumed counts add up; a delivered frame has a payload
 * inside the reader's buffer and <= LH_WIRE_MAX_PAYLOAD; re-encoding it and reading that
 * back gives the same type, seq and payload; an ANGLES payload either decodes or is
 * rejected, never crashes.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "lh_frame.h"

#define CHECK(c)                                                                          \
    do {                                                                                  \
        if (!(c))                                                                         \
            abort();                                                                      \
    } while (0)

static lh_frame_reader_t rd, rd2;
static uint8_t enc[LH_WIRE_MAX_ENCODED];
static uint8_t copy[LH_WIRE_MAX_PAYLOAD];
static lh_frame_t frame;

static void roundtrip(uint8_t type, uint16_t seq, const uint8_t *p, uint16_t len)
{
    memcpy(copy, p, len);
    size_t n = lh_frame_encode(type, seq, copy, len, enc, sizeof enc);
    /* 0x00, COBS body (no zeros), 0x00 (WIRE.md) */
    CHECK(n > 2u && n <= sizeof enc && enc[0] == 0u && enc[n - 1] == 0u);
    for (size_t i = 1; i + 1 < n; i++)
        CHECK(enc[i] != 0u);
    lh_frame_reader_init(&rd2);
    bool got = false;
    size_t used = lh_frame_reader_feed(&rd2, enc, n, &got);
    CHECK(got && used == n);
    CHECK(rd2.type == type && rd2.seq == seq && rd2.payload_len == len);
    CHECK(memcmp(rd2.payload, copy, len) == 0);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size < 1)
        return 0;
    size_t chunk = (size_t)data[0] + 1u;
    data++;
    size--;
    lh_frame_reader_init(&rd);
    size_t off = 0;
    while (off < size) {
        size_t n = size - off < chunk ? size - off : chunk;
        size_t used_total = 0;
        while (used_total < n) {
            bool got = false;
            size_t used = lh_frame_reader_feed(&rd, data + off + used_total, n - used_total, &got);
            CHECK(used <= n - used_total);
            used_total += used;
            if (got) {
                CHECK(rd.payload_len <= LH_WIRE_MAX_PAYLOAD);
                CHECK(rd.payload_len == 0u || (rd.payload >= rd.buf &&
                                               rd.payload + rd.payload_len <= rd.buf + sizeof rd.buf));
                roundtrip(rd.type, rd.seq, rd.payload, rd.payload_len);
                if (rd.type == LH_FRAME_ANGLES)
                    (void)lh_angles_payload_decode(rd.payload, rd.payload_len, &frame);
            } else {
                CHECK(used == n - used_total || used > 0u); /* progress */
                if (used == 0u)
                    break;
            }
        }
        off += n;
    }
    return 0;
}
