/* diff_replay.c - the fast-path oracle (lh_diff.h) over stored streams, for ctest.
 *
 *   diff_replay corpus PATH...                    fuzz inputs (files, or directories of
 *                                                 them), each with every pop schedule
 *   diff_replay pulses FILE TICK_HZ N_CHANNELS    raw lh_pulse_t records (write_pulses.py)
 *                                                 in every variant (lh_diff_variants)
 * Built with -DGOLDEN_HEADER="golden_x.h" (tests/target): that header's stream, in every
 * variant, without arguments.  Exit status 0: identical everywhere. */
#include <dirent.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lh_diff.h"

#ifdef GOLDEN_HEADER
#include GOLDEN_HEADER

int main(void)
{
    static lh_pulse_t p[GOLDEN_N_PULSES];
    for (unsigned i = 0; i < GOLDEN_N_PULSES; i++) {
        const uint32_t w = golden_pulse_words[2u * i + 1u];
        p[i].rise = golden_pulse_words[2u * i];
        p[i].width = (uint16_t)(w & 0xFFFFu);
        p[i].channel = (uint8_t)(w >> 16);
        p[i].flags = (uint8_t)(w >> 24);
    }
    lh_config_t c;
    lh_config_default(&c);
    c.tick_hz = GOLDEN_TICK_HZ;
    c.counter_bits = GOLDEN_COUNTER_BITS;
    c.n_channels = GOLDEN_CHANNELS;
    c.n_stations = GOLDEN_STATIONS;
    return lh_diff_variants(p, GOLDEN_N_PULSES, &c, GOLDEN_HEADER) ? 1 : 0;
}

#else

static uint8_t *read_all(const char *path, size_t *n)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        perror(path);
        return NULL;
    }
    size_t cap = 1u << 16, len = 0;
    uint8_t *b = malloc(cap);
    for (size_t got; b && (got = fread(b + len, 1, cap - len, f)) > 0;) {
        len += got;
        if (len == cap) {
            uint8_t *nb = realloc(b, cap *= 2u);
            if (!nb)
                free(b);
            b = nb;
        }
    }
    fclose(f);
    *n = len;
    return b;
}

/* One fuzz input with every pop schedule; 0 identical, 1 different, -1 unreadable. */
static int corpus_file(const char *path)
{
    size_t n;
    uint8_t *b = read_all(path, &n);
    if (!b)
        return -1;
    int bad = 0;
    for (int s = 0; s < LH_POP_SCHEDULES; s++)
        bad |= lh_diff_fuzz_input(b, n, s, path);
    free(b);
    return bad;
}

static int corpus(int argc, char **argv)
{
    unsigned files = 0, bad = 0;
    for (int i = 0; i < argc; i++) {
        DIR *dir = opendir(argv[i]);
        if (!dir) {
            const int r = corpus_file(argv[i]);
            files++;
            bad += r != 0;
            continue;
        }
        for (struct dirent *e; (e = readdir(dir)) != NULL;) {
            if (e->d_name[0] == '.')
                continue;
            char path[4096];
            snprintf(path, sizeof path, "%s/%s", argv[i], e->d_name);
            const int r = corpus_file(path);
            files++;
            bad += r != 0;
        }
        closedir(dir);
    }
    printf("corpus: %u inputs x %d pop schedules, %u different or unreadable\n", files,
           LH_POP_SCHEDULES, bad);
    return bad || files == 0u;
}

static int pulses(const char *path, const char *tick_hz, const char *n_ch)
{
    size_t n;
    uint8_t *b = read_all(path, &n);
    if (!b || n < sizeof(lh_pulse_t))
        return 1;
    lh_config_t c;
    lh_config_default(&c);
    c.tick_hz = (uint32_t)strtoul(tick_hz, NULL, 10);
    c.counter_bits = 32;
    c.n_channels = (uint8_t)atoi(n_ch);
    c.n_stations = 2;
    const size_t np = n / sizeof(lh_pulse_t);
    lh_pulse_t *p = malloc(np * sizeof *p);
    if (!p)
        return 1;
    memcpy(p, b, np * sizeof *p);   /* the records are the host's lh_pulse_t (little-endian) */
    const int bad = lh_diff_variants(p, np, &c, path);
    free(p);
    free(b);
    return bad != 0;
}

int main(int argc, char **argv)
{
    if (argc >= 3 && strcmp(argv[1], "corpus") == 0)
        return corpus(argc - 2, argv + 2);
    if (argc == 5 && strcmp(argv[1], "pulses") == 0)
        return pulses(argv[2], argv[3], argv[4]);
    fprintf(stderr, "usage: %s corpus PATH... | pulses FILE TICK_HZ N_CHANNELS\n", argv[0]);
    return 2;
}
#endif
