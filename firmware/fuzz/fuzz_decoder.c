/*
 * fuzz_decoder.c - libFuzzer target: bytes -> decoder configuration + pulse records ->
 * lh_decoder_* -> frames -> ANGLES payload round trip.
 *
 * Input: lh_fuzz_input.h (4 bytes of configuration, then 8-byte records as on the wire).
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
#include "lh_fuzz_input.h"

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
    if (size < LH_FUZZ_CONFIG_SIZE)
        return 0;
    lh_config_t cfg;
    lh_fuzz_config(data, &cfg);
    data += LH_FUZZ_CONFIG_SIZE;
    size -= LH_FUZZ_CONFIG_SIZE;
    lh_decoder_init(&dec, &cfg);

    uint32_t t = 0;
    size_t pushed = 0;
    for (; size >= LH_PULSE_RECORD_SIZE; data += LH_PULSE_RECORD_SIZE, size -= LH_PULSE_RECORD_SIZE) {
        const lh_pulse_t p = lh_fuzz_record(data, &t);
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
