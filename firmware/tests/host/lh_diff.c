/* lh_diff.c - run the default and the reference build side by side (lh_diff.h). */
#include "lh_diff.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lh_fuzz_input.h"

/* the reference build (LH_REFERENCE_PATH=1), renamed */
void lhref_lh_decoder_init(lh_decoder_t *d, const lh_config_t *cfg);
void lhref_lh_decoder_push(lh_decoder_t *d, const lh_pulse_t *p);
void lhref_lh_decoder_flush(lh_decoder_t *d);
bool lhref_lh_decoder_pop(lh_decoder_t *d, lh_frame_t *out);
const lh_stats_t *lhref_lh_decoder_stats(const lh_decoder_t *d);
bool lhref_lh_decoder_locked(const lh_decoder_t *d);
const lh_ootx_t *lhref_lh_decoder_ootx(const lh_decoder_t *d, unsigned station);

static lh_decoder_t fast, ref;
static lh_frame_t f_fast, f_ref;

static int differ(const char *what, size_t i, const char *field)
{
    fprintf(stderr, "lh_diff: %s: %s differs after pulse %zu\n", what, field, i);
    return 1;
}

/* The first stats field that differs, by name (lh_stats_t is all uint32_t). */
static const char *stats_field(const lh_stats_t *a, const lh_stats_t *b)
{
    static const char *const names[] = {
        "pulses_in", "bad_channel", "late", "reorder_overflow", "noise", "ambient",
        "sync_copies", "flashes", "flashes_unplaced", "sweeps_unlocked", "sweeps_no_station",
        "sweeps_outside", "sweeps_ambiguous", "angles_out", "frames_out", "frame_overflow",
        "locks", "lock_losses", "ootx_frames_ok", "ootx_crc_errors", "ootx_framing_errors",
        "sweeps_width", "flashes_bad_code", "ootx_aborted", "angles_extrapolated"};
    _Static_assert(sizeof(lh_stats_t) == sizeof names / sizeof names[0] * sizeof(uint32_t),
                   "lh_stats_t: name the new counter here");
    uint32_t x[sizeof names / sizeof names[0]], y[sizeof names / sizeof names[0]];
    memcpy(x, a, sizeof x);
    memcpy(y, b, sizeof y);
    for (size_t k = 0; k < sizeof names / sizeof names[0]; k++)
        if (x[k] != y[k])
            return names[k];
    return NULL;
}

/* Frames popped now from both: the same number, the same bytes. */
static int pop_both(const char *what, size_t i)
{
    for (;;) {
        const bool a = lh_decoder_pop(&fast, &f_fast), b = lhref_lh_decoder_pop(&ref, &f_ref);
        if (a != b)
            return differ(what, i, "number of frames");
        if (!a)
            return 0;
        if (memcmp(&f_fast, &f_ref, sizeof f_fast) != 0)
            return differ(what, i, "frame");
    }
}

static int same_state(const char *what, size_t i)
{
    const char *s = stats_field(lh_decoder_stats(&fast), lhref_lh_decoder_stats(&ref));
    if (s)
        return differ(what, i, s);
    if (lh_decoder_locked(&fast) != lhref_lh_decoder_locked(&ref))
        return differ(what, i, "locked");
    return 0;
}

static int same_ootx(const char *what, size_t i)
{
    for (unsigned s = 0; s < LH_MAX_STATIONS; s++) {
        const lh_ootx_t *a = lh_decoder_ootx(&fast, s), *b = lhref_lh_decoder_ootx(&ref, s);
        const lh_ootx_info_t *x = &a->info, *y = &b->info;
        /* the framing state, the counters, the last good frame (its fields follow from
         * its payload by the same code) */
        if (a->zeros != b->zeros || a->stage != b->stage || a->nbits != b->nbits ||
            a->word != b->word || a->len != b->len || a->pos != b->pos ||
            a->crc_rx != b->crc_rx || a->crc_bytes != b->crc_bytes ||
            memcmp(a->buf, b->buf, sizeof a->buf) != 0 || a->frames_ok != b->frames_ok ||
            a->crc_errors != b->crc_errors || a->framing_errors != b->framing_errors ||
            a->aborted != b->aborted || x->valid != y->valid || x->id != y->id ||
            x->fw_version != y->fw_version || x->payload_len != y->payload_len ||
            memcmp(x->payload, y->payload, sizeof x->payload) != 0)
            return differ(what, i, "OOTX state");
    }
    return 0;
}

static bool pop_now(unsigned sched, size_t i)
{
    switch (sched) {
    case LH_POP_EVERY: return true;
    case LH_POP_37: return i % 37u == 36u;
    case LH_POP_5: return i % 5u == 4u;
    default: return false;
    }
}

int lh_diff_run(const lh_config_t *cfg, const lh_pulse_t *p, size_t n, unsigned sched,
                const char *what)
{
    lh_decoder_init(&fast, cfg);
    lhref_lh_decoder_init(&ref, cfg);
    for (size_t i = 0; i < n; i++) {
        lh_decoder_push(&fast, &p[i]);
        lhref_lh_decoder_push(&ref, &p[i]);
        if (same_state(what, i) || (pop_now(sched, i) && pop_both(what, i)))
            return 1;
    }
    lh_decoder_flush(&fast);
    lhref_lh_decoder_flush(&ref);
    return same_state(what, n) || pop_both(what, n) || same_ootx(what, n);
}

int lh_diff_fuzz_input(const uint8_t *data, size_t size, int sched, const char *what)
{
    static lh_pulse_t pulses[(1u << 20) / LH_PULSE_RECORD_SIZE];
    if (size < LH_FUZZ_CONFIG_SIZE)
        return 0;
    lh_config_t cfg;
    lh_fuzz_config(data, &cfg);
    const unsigned s = sched < 0 ? (data[3] >> 4) & 3u : (unsigned)sched;
    data += LH_FUZZ_CONFIG_SIZE;
    size -= LH_FUZZ_CONFIG_SIZE;
    size_t n = size / LH_PULSE_RECORD_SIZE;
    if (n > sizeof pulses / sizeof pulses[0])
        n = sizeof pulses / sizeof pulses[0];
    uint32_t t = 0;
    for (size_t i = 0; i < n; i++)
        pulses[i] = lh_fuzz_record(data + i * LH_PULSE_RECORD_SIZE, &t);
    return lh_diff_run(&cfg, pulses, n, s, what);
}

int lh_diff_variants(const lh_pulse_t *p, size_t n, const lh_config_t *cfg, const char *name)
{
    static const unsigned scheds[] = {LH_POP_EVERY, LH_POP_37, LH_POP_END};
    lh_pulse_t *q = malloc(n * sizeof *q + 1u);
    if (!q) {
        fprintf(stderr, "lh_diff: out of memory\n");
        return 1;
    }
    int bad = 0;
    for (unsigned v = 0; v < 4u; v++) {
        lh_config_t c = *cfg;
        memcpy(q, p, n * sizeof *q);
        const char *vname = "as recorded";
        if (v == 1u) {
            vname = "24-bit counter";
            c.counter_bits = 24;
            for (size_t i = 0; i < n; i++)
                q[i].rise &= 0xFFFFFFu;
        } else if (v == 2u) {
            vname = "centre floor";
            c.flags |= LH_CFG_CENTRE_FLOOR;
        } else if (v == 3u) {
            vname = "one station";
            c.n_stations = 1;
        }
        for (unsigned k = 0; k < sizeof scheds / sizeof scheds[0]; k++) {
            char what[160];
            snprintf(what, sizeof what, "%s, %s, pop schedule %u", name, vname, scheds[k]);
            const int r = lh_diff_run(&c, q, n, scheds[k], what);
            bad += r;
            printf("%s: %zu pulses, %u angles, %u frames: %s\n", what, n,
                   lh_decoder_stats(&fast)->angles_out, lh_decoder_stats(&fast)->frames_out,
                   r ? "DIFFERENT" : "identical");
        }
    }
    free(q);
    return bad;
}
