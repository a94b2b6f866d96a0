/* bench_replay.c - replay a binary pulse file through the decoder (for callgrind).
 *
 *   bench_replay FILE [tick_hz] [n_channels] [locked_from]
 * FILE: raw lh_pulse_t records (8 bytes, little-endian), as written by
 *   tests/host/write_pulses.py from a recording.
 * The decoder runs once over the file: lh_bench_run() takes the pulses before index
 * locked_from, lh_bench_locked() the rest, so that callgrind separates the locked part
 * (`--toggle-collect=lh_bench_locked`, or the callers of lh_decoder_push).  The
 * baseline lh_bench_baseline() is a trivial pass over the same records (per channel sums
 * of rise and width), the yardstick that experiments/bench_decoder.py divides by.  The
 * three are kept apart (no inlining, no identical-code folding). */
#include <stdio.h>
#include <stdlib.h>

#include "lh_decoder.h"

static lh_decoder_t D;
static lh_frame_t OUT[64];

#if defined(__GNUC__) && !defined(__clang__)
#define LH_BENCH_FN __attribute__((noinline, noipa))
#else
#define LH_BENCH_FN __attribute__((noinline))
#endif

LH_BENCH_FN static uint32_t lh_bench_baseline(const lh_pulse_t *p, size_t n)
{
    static uint32_t sum[256];
    for (size_t i = 0; i < n; i++)
        sum[p[i].channel] += p[i].rise + p[i].width;
    uint32_t x = 0;
    for (unsigned c = 0; c < 256u; c++)
        x ^= sum[c];
    return x;
}

LH_BENCH_FN static size_t lh_bench_run(const lh_pulse_t *p, size_t n)
{
    size_t frames = 0;
    for (size_t i = 0; i < n; i++) {
        lh_decoder_push(&D, &p[i]);
        while (lh_decoder_pop(&D, &OUT[frames % 64]))
            frames++;
    }
    return frames;
}

/* same loop, separate symbol: the pulses after lock */
LH_BENCH_FN static size_t lh_bench_locked(const lh_pulse_t *p, size_t n)
{
    size_t frames = 0;
    for (size_t i = 0; i < n; i++) {
        lh_decoder_push(&D, &p[i]);
        while (lh_decoder_pop(&D, &OUT[frames % 64]))
            frames++;
    }
    return frames;
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        fprintf(stderr, "usage: %s PULSES.bin [tick_hz] [n_channels] [locked_from]\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "rb");
    if (!f) {
        perror(argv[1]);
        return 2;
    }
    fseek(f, 0, SEEK_END);
    long sz = ftell(f);
    fseek(f, 0, SEEK_SET);
    size_t n = (size_t)sz / sizeof(lh_pulse_t);
    lh_pulse_t *p = malloc(n * sizeof *p + 1);
    if (!p || fread(p, sizeof *p, n, f) != n) {
        fprintf(stderr, "read failed\n");
        return 2;
    }
    fclose(f);
    lh_config_t c;
    lh_config_default(&c);
    c.tick_hz = argc > 2 ? (uint32_t)strtoul(argv[2], NULL, 10) : 48000000u;
    c.counter_bits = 32;
    c.n_channels = (uint8_t)(argc > 3 ? atoi(argv[3]) : 32);
    c.n_stations = 2;
    size_t from = argc > 4 ? (size_t)strtoul(argv[4], NULL, 10) : 0;
    if (from > n)
        from = n;
    const uint32_t base = lh_bench_baseline(p, n);
    lh_decoder_init(&D, &c);
    size_t frames = lh_bench_run(p, from);
    frames += lh_bench_locked(p + from, n - from);
    lh_decoder_flush(&D);
    while (lh_decoder_pop(&D, &OUT[0]))
        frames++;
    const lh_stats_t *s = lh_decoder_stats(&D);
    printf("pulses %zu frames %zu angles %u locks %u baseline %08x\n", n, frames, s->angles_out,
           s->locks, (unsigned)base);
    free(p);
    return 0;
}
