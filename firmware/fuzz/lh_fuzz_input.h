/*
 * lh_fuzz_input.h - the decoder fuzz input format, shared by fuzz_decoder.c, fuzz_diff.c
 * and the oracle's replay of the corpus (tests/host/lh_diff.c), so one corpus serves all.
 *
 * 4 bytes of configuration, then 8-byte records as on the wire:
 *   byte 0  bits 0-1 tick rate (board, 48, 24, 168 MHz); bit 2 with byte 1 bit 7: 24 bits
 *   byte 1  counter bits (value % 32 + 1), or with bit 7 set the real widths 24 / 32
 *   byte 2  channels (% LH_MAX_CHANNELS + 1)
 *   byte 3  stations (% LH_MAX_STATIONS + 1); bits 4-5: pop schedule (fuzz_diff only)
 * A record's rise is a delta from the previous record's when bit 7 of its flags byte is set
 * (so the fuzzer reaches plausible, locked streams and still explores wraps and garbage),
 * absolute otherwise.
 */
#ifndef LH_FUZZ_INPUT_H
#define LH_FUZZ_INPUT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "lh_decoder.h"

#define LH_FUZZ_CONFIG_SIZE 4u

/* The configuration of an input of at least LH_FUZZ_CONFIG_SIZE bytes. */
static inline void lh_fuzz_config(const uint8_t *data, lh_config_t *cfg)
{
    static const uint32_t rates[4] = {LH_BOARD_TICK_HZ, 48000000u, 24000000u, 168000000u};
    lh_config_default(cfg);
    cfg->tick_hz = rates[data[0] & 3u];
    cfg->counter_bits = (uint8_t)(data[1] % 32u + 1u);
    if (data[1] & 0x80u)
        cfg->counter_bits = (uint8_t)(data[0] & 4u ? 24u : 32u); /* the real widths, often */
    cfg->n_channels = (uint8_t)(data[2] % LH_MAX_CHANNELS + 1u);
    cfg->n_stations = (uint8_t)(data[3] % LH_MAX_STATIONS + 1u);
}

/* The record at rec (LH_PULSE_RECORD_SIZE bytes); *t is the previous record's rise. */
static inline lh_pulse_t lh_fuzz_record(const uint8_t *rec, uint32_t *t)
{
    lh_pulse_t p;
    uint32_t r;
    memcpy(&r, rec, 4);
    memcpy(&p.width, rec + 4, 2);
    p.channel = rec[6];
    p.flags = rec[7];
    if (p.flags & 0x80u) {
        *t += r & 0x3FFFFu; /* delta up to ~3 ms */
        p.flags &= 0x7Fu;
    } else {
        *t = r;
    }
    p.rise = *t;
    return p;
}

#endif /* LH_FUZZ_INPUT_H */
