/* test_wire.c - CRC-32 and COBS vectors, frame encoder and streaming reader. */
#include "lh_test.h"
#include "lh_cobs.h"
#include "lh_crc32.h"
#include "lh_frame.h"

static void test_crc(void)
{
    CHECK_EQ(lh_crc32(0, "123456789", 9), 0xCBF43926u);
    CHECK_EQ(lh_crc32(0, "", 0), 0);
    /* incremental = one shot */
    CHECK_EQ(lh_crc32(lh_crc32(0, "1234", 4), "56789", 5), 0xCBF43926u);
    uint8_t z[32] = {0};
    CHECK_EQ(lh_crc32(0, z, 32), 0x190A55ADu);
}

static void check_cobs(const uint8_t *in, size_t n, const uint8_t *exp, size_t en)
{
    uint8_t out[600], back[600];
    size_t m = lh_cobs_encode(in, n, out, sizeof out);
    CHECK_EQ(m, en);
    CHECK(memcmp(out, exp, en) == 0);
    CHECK_EQ(lh_cobs_decode(out, m, back, sizeof back), n);
    CHECK(memcmp(back, in, n) == 0);
}

static void test_cobs(void)
{
    /* vectors of Cheshire & Baker / Wikipedia "COBS" */
    check_cobs((const uint8_t *)"", 0, (const uint8_t *)"\x01", 1);
    check_cobs((const uint8_t *)"\x00", 1, (const uint8_t *)"\x01\x01", 2);
    check_cobs((const uint8_t *)"\x00\x00", 2, (const uint8_t *)"\x01\x01\x01", 3);
    check_cobs((const uint8_t *)"\x11\x22\x00\x33", 4, (const uint8_t *)"\x03\x11\x22\x02\x33", 5);
    check_cobs((const uint8_t *)"\x11\x22\x33\x44", 4, (const uint8_t *)"\x05\x11\x22\x33\x44", 5);
    check_cobs((const uint8_t *)"\x11\x00\x00\x00", 4, (const uint8_t *)"\x02\x11\x01\x01\x01", 5);
    /* long runs: round trip, no zero in the output, within the size bound */
    uint8_t in[600], out[700], back[700];
    for (size_t n = 0; n < 600; n += 37) {
        for (size_t i = 0; i < n; i++)
            in[i] = (uint8_t)((i % 5 == 4 && n % 2) ? 0 : 1 + i % 250);
        size_t m = lh_cobs_encode(in, n, out, sizeof out);
        CHECK(m > 0 && m <= LH_COBS_MAX_ENCODED(n) + 1u);
        CHECK(memchr(out, 0, m) == NULL);
        CHECK_EQ(lh_cobs_decode(out, m, back, sizeof back), n);
        CHECK(memcmp(back, in, n) == 0);
    }
    CHECK_EQ(lh_cobs_decode((const uint8_t *)"\x05\x11", 2, back, 10), SIZE_MAX);
    CHECK_EQ(lh_cobs_decode((const uint8_t *)"\x02\x00", 2, back, 10), SIZE_MAX);
}

static uint8_t STREAM[200000];

static void test_frames(void)
{
    /* 100 frames, then corrupt some; every intact frame must come out, the rest counted */
    size_t len = 0, starts[101];
    uint8_t pl[LH_WIRE_MAX_PAYLOAD];
    for (unsigned k = 0; k < 100; k++) {
        unsigned n = (k * 37u) % 300u;
        for (unsigned i = 0; i < n; i++)
            pl[i] = (uint8_t)(i * k + (i % 3 ? 0 : 1) * 0);
        starts[k] = len;
        size_t m = lh_frame_encode(LH_FRAME_PULSES, (uint16_t)(65500u + k), pl, n,
                                   STREAM + len, sizeof STREAM - len);
        CHECK(m > 0);
        len += m;
    }
    starts[100] = len;
    STREAM[starts[10] + 3] ^= 0x10;          /* bit flip: crc error */
    STREAM[starts[20] + 2] = 0;              /* zero inside: splits into two bad frames */
    memmove(STREAM + starts[30] + 4, STREAM + starts[31] - 1, len - starts[31] + 1);  /* truncate */
    len -= starts[31] - 1 - (starts[30] + 4);
    lh_frame_reader_t r;
    lh_frame_reader_init(&r);
    unsigned got = 0;
    size_t pos = 0;
    while (pos < len) {
        bool g;
        size_t chunk = 1 + (pos * 7) % 50;
        if (chunk > len - pos) chunk = len - pos;
        size_t used = lh_frame_reader_feed(&r, STREAM + pos, chunk, &g);
        pos += used;
        if (g) {
            got++;
            CHECK_EQ(r.type, LH_FRAME_PULSES);
        }
    }
    /* lost: 10 (flip), 20 (split in two), 30 (truncated to 4 bytes); 31 survives */
    CHECK_EQ(got, 97);
    CHECK_EQ(r.stats.frames_ok, 97);
    CHECK_EQ(r.stats.lost, 3);
    CHECK(r.stats.crc_errors + r.stats.framing_errors >= 3);
    CHECK(r.stats.bytes_discarded > 0);
    /* oversize: 3000 non-zero bytes, a delimiter, then a good frame */
    lh_frame_reader_init(&r);
    memset(STREAM, 0x55, 3000);
    STREAM[2999] = 0;
    size_t m = lh_frame_encode(LH_FRAME_META, 1, (const uint8_t *)"{}", 2, STREAM + 3000, 2000);
    bool g = false;
    size_t used = 0;
    while (!g && used < 3000 + m)
        used += lh_frame_reader_feed(&r, STREAM + used, 3000 + m - used, &g);
    CHECK(g);
    CHECK_EQ(r.stats.oversize, 1);
    CHECK_EQ(r.payload_len, 2);
    CHECK(memcmp(r.payload, "{}", 2) == 0);
    CHECK_EQ(lh_frame_encode(1, 0, pl, LH_WIRE_MAX_PAYLOAD + 1u, STREAM, sizeof STREAM), 0);
}

static void test_angles_payload(void)
{
    static lh_frame_t f, g;
    memset(&f, 0, sizeof f);
    f.cycle = 77;
    f.t_ref = 0xFFFFFF00u;
    f.valid[3] = 0x5u | (0x4u << 8);
    f.angle[3][0][0] = 0.25f;
    f.angle[3][1][0] = -1.0f;
    f.t_hit[3][1][0] = 1234;
    f.valid[15] = 0x2;
    f.angle[15][0][1] = 0.5f;
    uint8_t buf[LH_WIRE_MAX_PAYLOAD];
    size_t n = lh_angles_payload_encode(&f, 16, 2, buf, sizeof buf);
    CHECK_EQ(n, 10u + 3u + 16u + 3u + 8u);
    CHECK(lh_angles_payload_decode(buf, n, &g));
    CHECK(memcmp(&f, &g, sizeof f) == 0);
    CHECK(!lh_angles_payload_decode(buf, n - 1, &g));
}

int main(void)
{
    RUN(test_crc);
    RUN(test_cobs);
    RUN(test_frames);
    RUN(test_angles_payload);
    return TEST_EXIT();
}
