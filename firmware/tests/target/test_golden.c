/*
 * test_golden.c - the Cortex-M4 build of the decoder against the host build's output.
 * The vectors (GOLDEN_HEADER, made by make_golden.py) hold a pulse stream and every frame
 * the host decoder (x86-64, lighthouse/firmware.py) produced for it.  Two passes:
 *   direct   pulses -> lh_decoder_push/pop
 *   wire     pulses -> lh_ring -> lh_uplink (PULSES frames, bytes) -> lh_frame_reader ->
 *            lh_decoder: the board's whole output path, then the host's input path
 * Both must reproduce every frame: cycle, t_ref, valid/extrapolated bits and t_hit exactly,
 * angles within LH_GOLDEN_MAX_ULP units in the last place (0 by default: bit-identical,
 * which is what the same C code with -ffp-contract=off and IEEE single precision gives).
 */
#include <stdint.h>
#include <string.h>

#include "lh_decoder.h"
#include "lh_frame.h"
#include "lh_ring.h"
#include "lh_test.h"
#include "lh_uplink.h"

#include GOLDEN_HEADER

#ifndef LH_GOLDEN_MAX_ULP
#define LH_GOLDEN_MAX_ULP 0
#endif

static lh_decoder_t dec;
static lh_frame_t fr;
static lh_ring_t ring;
static lh_uplink_t up;
static lh_frame_reader_t rd;
static uint8_t wire[48 * 1024];
static size_t wire_n;

typedef struct {
    unsigned frames, angles, bit_exact, mismatches;
    uint32_t max_ulp;
} cmp_t;

static lh_pulse_t golden_pulse(unsigned i)
{
    lh_pulse_t p;
    uint32_t w = golden_pulse_words[2u * i + 1u];
    p.rise = golden_pulse_words[2u * i];
    p.width = (uint16_t)(w & 0xFFFFu);
    p.channel = (uint8_t)((w >> 16) & 0xFFu);
    p.flags = (uint8_t)(w >> 24);
    return p;
}

static uint32_t ulp_diff(uint32_t a, uint32_t b)
{
    /* map the float bit patterns onto a monotonic integer line */
    int64_t ia = (a & 0x80000000u) ? -(int64_t)(a & 0x7FFFFFFFu) : (int64_t)a;
    int64_t ib = (b & 0x80000000u) ? -(int64_t)(b & 0x7FFFFFFFu) : (int64_t)b;
    int64_t d = ia - ib;
    return (uint32_t)(d < 0 ? -d : d);
}

static void compare_frame(cmp_t *c, const lh_frame_t *f)
{
    unsigned k = c->frames++;
    if (k >= GOLDEN_N_FRAMES) {
        c->mismatches++;
        return;
    }
    int ok = f->cycle == golden_cycle[k] && f->t_ref == golden_t_ref[k];
    for (unsigned ch = 0; ch < GOLDEN_CHANNELS; ch++) {
        uint16_t v = golden_valid[k * GOLDEN_CHANNELS + ch];
        ok &= f->valid[ch] == v;
        for (unsigned s = 0; s < GOLDEN_STATIONS; s++) {
            for (unsigned a = 0; a < LH_AXES; a++) {
                if (!(v & (1u << (LH_AXES * s + a)))) {
                    continue;
                }
                unsigned idx = ((k * GOLDEN_CHANNELS + ch) * GOLDEN_STATIONS + s) * LH_AXES + a;
                uint32_t bits;
                memcpy(&bits, &f->angle[ch][s][a], sizeof bits);
                uint32_t d = ulp_diff(bits, golden_angle_bits[idx]);
                c->angles++;
                c->bit_exact += d == 0u;
                if (d > c->max_ulp) {
                    c->max_ulp = d;
                }
                ok &= d <= LH_GOLDEN_MAX_ULP;
                ok &= f->t_hit[ch][s][a] == golden_t_hit[idx];
            }
        }
    }
    if (!ok) {
        if (c->mismatches < 5u) {
            printf("  frame %u differs (cycle %lu vs %lu)\n", k, (unsigned long)f->cycle,
                   (unsigned long)golden_cycle[k]);
        }
        c->mismatches++;
    }
}

static void decoder_begin(void)
{
    lh_config_t cfg;
    lh_config_default(&cfg);
    cfg.tick_hz = GOLDEN_TICK_HZ;
    cfg.counter_bits = (uint8_t)GOLDEN_COUNTER_BITS;
    cfg.n_channels = (uint8_t)GOLDEN_CHANNELS;
    cfg.n_stations = (uint8_t)GOLDEN_STATIONS;
    lh_decoder_init(&dec, &cfg);
}

static void report(const char *pass, const cmp_t *c)
{
    printf("%s: %u/%u frames, %u angles, %u bit-exact, max %lu ulp, %u mismatching frames\n",
           pass, c->frames, (unsigned)GOLDEN_N_FRAMES, c->angles, c->bit_exact,
           (unsigned long)c->max_ulp, c->mismatches);
    LH_CHECK_EQ(c->frames, GOLDEN_N_FRAMES);
    LH_CHECK_EQ(c->mismatches, 0);
    LH_CHECK(c->max_ulp <= LH_GOLDEN_MAX_ULP);
}

static void pass_direct(void)
{
    cmp_t c = {0};
    decoder_begin();
    for (unsigned i = 0; i < GOLDEN_N_PULSES; i++) {
        lh_pulse_t p = golden_pulse(i);
        lh_decoder_push(&dec, &p);
        while (lh_decoder_pop(&dec, &fr)) {
            compare_frame(&c, &fr);
        }
    }
    lh_decoder_flush(&dec);
    while (lh_decoder_pop(&dec, &fr)) {
        compare_frame(&c, &fr);
    }
    LH_CHECK_EQ(lh_decoder_stats(&dec)->pulses_in, GOLDEN_N_PULSES);
    report("direct", &c);
}

static bool sink_write(void *ctx, const uint8_t *d, size_t n)
{
    (void)ctx;
    if (wire_n + n > sizeof wire) {
        return false;
    }
    memcpy(wire + wire_n, d, n);
    wire_n += n;
    return true;
}

static void pass_wire(void)
{
    static const lh_output_t out = {NULL, sink_write, NULL};
    lh_ring_init(&ring);
    lh_uplink_init(&up, &out, &ring, NULL, GOLDEN_CHANNELS, true, 0u);
    wire_n = 0;
    uint32_t now = 0;
    for (unsigned i = 0; i < GOLDEN_N_PULSES; i++) {
        lh_pulse_t p = golden_pulse(i);
        LH_CHECK(lh_ring_push(&ring, &p));
        if (i % 37u == 0u) { /* the main loop comes round at irregular times */
            lh_uplink_poll(&up, now);
            now += LH_UPLINK_FLUSH_TICKS / 3u;
        }
    }
    lh_uplink_flush(&up, now);
    LH_CHECK_EQ(up.output_drops, 0);

    cmp_t c = {0};
    decoder_begin();
    lh_frame_reader_init(&rd);
    unsigned records = 0;
    for (size_t off = 0; off < wire_n;) {
        bool got = false;
        off += lh_frame_reader_feed(&rd, wire + off, wire_n - off, &got);
        if (!got || rd.type != LH_FRAME_PULSES) {
            continue;
        }
        for (size_t j = 0; j + LH_PULSE_RECORD_SIZE <= rd.payload_len; j += LH_PULSE_RECORD_SIZE) {
            lh_pulse_t p;
            memcpy(&p, rd.payload + j, sizeof p);
            records++;
            lh_decoder_push(&dec, &p);
            while (lh_decoder_pop(&dec, &fr)) {
                compare_frame(&c, &fr);
            }
        }
    }
    lh_decoder_flush(&dec);
    while (lh_decoder_pop(&dec, &fr)) {
        compare_frame(&c, &fr);
    }
    LH_CHECK_EQ(records, GOLDEN_N_PULSES);
    LH_CHECK_EQ(rd.stats.crc_errors + rd.stats.framing_errors + rd.stats.lost, 0);
    printf("wire: %u bytes in %lu frames\n", (unsigned)wire_n, (unsigned long)rd.stats.frames_ok);
    report("wire", &c);
}

int main(void)
{
    lh_test_begin("test_golden (" GOLDEN_HEADER ")");
    pass_direct();
    pass_wire();
    return lh_test_end("test_golden");
}
