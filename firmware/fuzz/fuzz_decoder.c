/*
 * fuzz_decoder.c - libFuzzer target: bytes -> decoder configuration + pulse records ->
 * lh_decoder_* -> frames -> ANGLES payload round trip.
 *
 * Input: 4 bytes of configuration (tick rate choice, counter bits, channels, stations),
 * then 8-byte records as on the wire.  Rise ticks are taken as deltas from the previous
 * record when bit 7 of the flags byte is set (so the fuzzer reaches plausible, locked
 * streams from the seed corpus and still explores wraps and garbage), absolute otherwise.
 * Checks beyond the sanitizers: every pulse is counted in pulses_in; valid bits only for
 * configured stations; every valid angle is finite; the ANGLES payload decodes back to
 * the same frame.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "lh_decoder.h"
#include "lh_frame.h"

#define CHECK(c)                                                                          \
    do {                                                                                  \
        if (!(c))                                                                         \
            abort();                                                                      \
    } while (0)

static lh_decoder_t dec;
static lh_frame_t frame, back;
static uint8_t payload[LH_WIRE_MAX_PAYLOAD];

static void check_frame(const lh_config_t *cfg)
{
    unsigned valid_bits = (1u << (LH_AXES * cfg->n_stations)) - 1u;
    for (unsigned c = 0; c < LH_MAX_CHANNELS; c++) {
        unsigned v = frame.valid[c] & 0xFFu;
        if (c >= cfg->n_channels) {
            CHECK(v == 0u);
            continue;
        }
        CHECK((v & ~valid_bits) == 0u);
        for (unsigned s = 0; s < LH_MAX_STATIONS; s++)
            for (unsigned a = 0; a < LH_AXES; a++)
                if (v & (1u << (LH_AXES * s + a)))
                    CHECK(isfinite(frame.angle[c][s][a]));
    }
    size_t n = lh_angles_payload_encode(&frame, cfg->n_channels, cfg->n_stations, payload,
                                        sizeof payload);
    CHECK(n > 0u);
    CHECK(lh_angles_payload_decode(payload, n, &back));
    CHECK(back.cycle == frame.cycle && back.t_ref == frame.t_ref);
    for (unsigned c = 0; c < cfg->n_channels; c++) {
        unsigned v = frame.valid[c] & 0xFFu;
        CHECK((back.valid[c] & 0xFFu) == v);
        for (unsigned s = 0; s < LH_MAX_STATIONS; s++)
            for (unsigned a = 0; a < LH_AXES; a++)
                if (v & (1u << (LH_AXES * s + a))) {
                    CHECK(memcmp(&back.angle[c][s][a], &frame.angle[c][s][a], sizeof(float)) == 0);
                    CHECK(back.t_hit[c][s][a] == frame.t_hit[c][s][a]);
                }
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size < 4)
        return 0;
    static const uint32_t rates[4] = {LH_BOARD_TICK_HZ, 48000000u, 24000000u, 168000000u};
    lh_config_t cfg;
    lh_config_default(&cfg);
    cfg.tick_hz = rates[data[0] & 3u];
    cfg.counter_bits = (uint8_t)(data[1] % 32u + 1u);
    if (data[1] & 0x80u)
        cfg.counter_bits = (uint8_t)(data[0] & 4u ? 24u : 32u); /* the real widths, often */
    cfg.n_channels = (uint8_t)(data[2] % LH_MAX_CHANNELS + 1u);
    cfg.n_stations = (uint8_t)(data[3] % LH_MAX_STATIONS + 1u);
    data += 4;
    size -= 4;
    lh_decoder_init(&dec, &cfg);

    uint32_t t = 0;
    size_t pushed = 0;
    for (; size >= LH_PULSE_RECORD_SIZE; data += 8, size -= 8) {
        lh_pulse_t p;
        uint32_t r;
        memcpy(&r, data, 4);
        memcpy(&p.width, data + 4, 2);
        p.channel = data[6];
        p.flags = data[7];
        if (p.flags & 0x80u) {
            t += r & 0x3FFFFu; /* delta up to ~3 ms */
            p.rise = t;
            p.flags &= 0x7Fu;
        } else {
            p.rise = r;
            t = r;
        }
        lh_decoder_push(&dec, &p);
        pushed++;
        while (lh_decoder_pop(&dec, &frame))
            check_frame(&cfg);
    }
    lh_decoder_flush(&dec);
    while (lh_decoder_pop(&dec, &frame))
        check_frame(&cfg);
    CHECK(lh_decoder_stats(&dec)->pulses_in == pushed);
    return 0;
}
