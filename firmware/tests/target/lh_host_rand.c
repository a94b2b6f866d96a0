/*
 * lh_host_rand.c - srand()/rand() with the host C library's sequence, for the core's host
 * unit tests run as Cortex-M4 images.  Those tests draw from rand() (test_decoder.c:
 * test_out_of_order shuffles records and checks that more than 100 swaps happened), and
 * newlib's rand() is a different generator from glibc's, so the same seed gives a
 * different shuffle.  With this file the target replays exactly the host's stream, and
 * every assertion sees the same data on both.
 *
 * The generator is glibc's default (TYPE_3) additive lagged-Fibonacci generator, written
 * here from its published mathematical description: r[0] = seed; r[i] = 16807 r[i-1] mod
 * (2^31 - 1) for i = 1..30; r[i] = r[i-31] for i = 31..33; r[i] = r[i-31] + r[i-3]
 * (mod 2^32) after that; the k-th output is r[k + 344] >> 1.
 */
#include <stdint.h>
#include <stdlib.h>

static uint32_t lh_r[34];
static unsigned lh_pos; /* index of r[i-34] in the circular window */
static int lh_seeded;

void srand(unsigned seed)
{
    int32_t r = (int32_t)(seed == 0u ? 1u : seed);
    lh_r[0] = (uint32_t)r;
    for (unsigned i = 1; i < 31; i++) {
        int64_t v = (16807 * (int64_t)r) % 2147483647;
        if (v < 0) {
            v += 2147483647;
        }
        r = (int32_t)v;
        lh_r[i] = (uint32_t)r;
    }
    for (unsigned i = 31; i < 34; i++) {
        lh_r[i] = lh_r[i - 31];
    }
    lh_pos = 0;
    lh_seeded = 1;
    for (unsigned i = 34; i < 344; i++) {
        (void)rand();
    }
}

int rand(void)
{
    if (!lh_seeded) {
        srand(1u);
    }
    /* window holds r[i-34] .. r[i-1] at lh_pos .. lh_pos+33 (mod 34) */
    uint32_t v = lh_r[(lh_pos + 34u - 31u) % 34u] + lh_r[(lh_pos + 34u - 3u) % 34u];
    lh_r[lh_pos] = v;
    lh_pos = (lh_pos + 1u) % 34u;
    return (int)(v >> 1);
}
