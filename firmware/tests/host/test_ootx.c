/* test_ootx.c - OOTX framing round trip (a tiny encoder lives here), bad CRC, framing. */
#include "lh_test.h"
#include "lh_crc32.h"
#include "lh_ootx.h"

static unsigned BITS[4096];
static size_t NB;

static void put_bit(unsigned b) { BITS[NB++] = b & 1u; }

static void put_word(unsigned w, int stuff)
{
    for (int i = 15; i >= 0; i--)
        put_bit((w >> i) & 1u);
    put_bit((unsigned)stuff);
}

/* preamble, length (low byte first), payload padded, crc32 little-endian */
static void encode(const uint8_t *pl, unsigned len, uint32_t crc_xor, int bad_stuff_word)
{
    int word = 0;
    for (int i = 0; i < 17; i++)
        put_bit(0);
    put_bit(1);
    put_word(((len & 0xFFu) << 8) | (len >> 8), word++ == bad_stuff_word ? 0 : 1);
    for (unsigned i = 0; i < len; i += 2) {
        unsigned hi = pl[i], lo = i + 1 < len ? pl[i + 1] : 0u;
        put_word((hi << 8) | lo, word++ == bad_stuff_word ? 0 : 1);
    }
    uint32_t crc = lh_crc32(0, pl, len) ^ crc_xor;
    put_word(((crc & 0xFFu) << 8) | ((crc >> 8) & 0xFFu), word++ == bad_stuff_word ? 0 : 1);
    put_word((((crc >> 16) & 0xFFu) << 8) | (crc >> 24), word++ == bad_stuff_word ? 0 : 1);
}

static uint16_t f2h(float f)   /* normal halves only, for the test payload */
{
    uint32_t u;
    memcpy(&u, &f, 4);
    if ((u & 0x7FFFFFFFu) == 0)
        return (uint16_t)(u >> 16);
    uint32_t sign = (u >> 16) & 0x8000u;
    int e = (int)((u >> 23) & 0xFF) - 127 + 15;
    uint32_t m = (u >> 13) & 0x3FFu;
    return (uint16_t)(sign | ((uint32_t)e << 10) | m);
}

static void make_v6(uint8_t *p)
{
    memset(p, 0, 34);
    p[0] = 0x06; p[1] = 0x6D;                    /* fw_version 0x6D06 (protocol 6) */
    uint32_t id = 0xF77E21F3u;
    for (int i = 0; i < 4; i++) p[2 + i] = (uint8_t)(id >> (8 * i));
    const float v[10] = {0.0228424f, 0.0290985f, -0.0094528f, -0.0078506f, 0.0023136f,
                         0.0020542f, 1.8105469f, -1.1767578f, 0.0206146f, -0.0122757f};
    const int off[10] = {6, 8, 10, 12, 16, 18, 23, 25, 27, 29};
    for (int i = 0; i < 10; i++) {
        uint16_t h = f2h(v[i]);
        p[off[i]] = (uint8_t)h;
        p[off[i] + 1] = (uint8_t)(h >> 8);
    }
    p[14] = 3; p[15] = 9; p[20] = 0x7F; p[21] = 0x80; p[22] = 0x01; p[31] = 1; p[32] = 0;
}

static void feed(lh_ootx_t *o, int *ok, int *crc, int *fr)
{
    for (size_t i = 0; i < NB; i++) {
        int r = lh_ootx_push_bit(o, BITS[i]);
        *ok += r == LH_OOTX_FRAME_OK;
        *crc += r == LH_OOTX_CRC_ERROR;
        *fr += r == LH_OOTX_FRAMING_ERROR;
    }
}

static void test_round_trip(void)
{
    uint8_t pl[34];
    make_v6(pl);
    lh_ootx_t o;
    lh_ootx_init(&o);
    NB = 0;
    for (int i = 0; i < 5; i++) put_bit(1);   /* junk before */
    encode(pl, 33, 0, -1);
    encode(pl, 33, 0, -1);
    int ok = 0, crc = 0, fr = 0;
    feed(&o, &ok, &crc, &fr);
    CHECK_EQ(ok, 2);
    CHECK_EQ(crc, 0);
    CHECK_EQ(fr, 0);
    CHECK(o.info.valid);
    CHECK_EQ(o.info.id, 0xF77E21F3u);
    CHECK_EQ(o.info.fw_version & 0x3F, 6);
    CHECK_NEAR(o.info.phase[0], 0.0228424, 2e-5);
    CHECK_NEAR(o.info.tilt[1], -0.0078506, 2e-5);
    CHECK_NEAR(o.info.gibphase[0], 1.8105469, 1e-3);
    CHECK_NEAR(o.info.gibmag[1], -0.0122757, 2e-5);
    CHECK_EQ(o.info.accel_dir[0], 127);
    CHECK_EQ(o.info.accel_dir[1], -128);
    CHECK_EQ(o.info.mode, 1);
    CHECK_EQ(o.info.payload_len, 33);
    CHECK(memcmp(o.info.payload, pl, 33) == 0);
}

static void test_bad_crc_and_framing(void)
{
    uint8_t pl[34];
    make_v6(pl);
    lh_ootx_t o;
    lh_ootx_init(&o);
    NB = 0;
    encode(pl, 33, 0x00010000u, -1);  /* CRC off by one bit */
    encode(pl, 33, 0, 5);             /* stuffing bit of word 5 is 0 */
    encode(pl, 33, 0, -1);            /* a good one after: resync */
    int ok = 0, crc = 0, fr = 0;
    feed(&o, &ok, &crc, &fr);
    CHECK_EQ(crc, 1);
    CHECK_EQ(fr, 1);
    CHECK_EQ(ok, 1);
    CHECK_EQ(o.crc_errors, 1);
    CHECK_EQ(o.framing_errors, 1);
    /* an abort (missed bit) mid-frame drops the frame, the next one decodes */
    lh_ootx_init(&o);
    NB = 0;
    encode(pl, 33, 0, -1);
    size_t half = NB / 2;
    for (size_t i = 0; i < half; i++) lh_ootx_push_bit(&o, BITS[i]);
    lh_ootx_abort(&o);
    CHECK_EQ(o.aborted, 1);
    NB = 0;
    encode(pl, 33, 0, -1);
    ok = crc = fr = 0;
    feed(&o, &ok, &crc, &fr);
    CHECK_EQ(ok, 1);
}

static void test_half(void)
{
    CHECK_EQ(lh_half_to_float(0x3C00), 1.0f);
    CHECK_EQ(lh_half_to_float(0xC000), -2.0f);
    CHECK_NEAR(lh_half_to_float(0x0001), 5.960464477539063e-08, 1e-15);  /* subnormal */
    CHECK_EQ(lh_half_to_float(0x7BFF), 65504.0f);
    CHECK(isinf(lh_half_to_float(0x7C00)));
    CHECK(isnan(lh_half_to_float(0x7E00)));
    CHECK_EQ(lh_half_to_float(0x8000), 0.0f);
}

int main(void)
{
    RUN(test_round_trip);
    RUN(test_bad_crc_and_framing);
    RUN(test_half);
    return TEST_EXIT();
}
