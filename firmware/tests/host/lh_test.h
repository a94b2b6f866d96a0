/* lh_test.h - minimal host test harness and a synthetic Lighthouse V1 pulse-train writer. */
#ifndef LH_TEST_H
#define LH_TEST_H

#include <math.h>
#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lh_decoder.h"

static int lh_test_failures;

#define CHECK(cond)                                                                        \
    do {                                                                                   \
        if (!(cond)) {                                                                     \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond);       \
            lh_test_failures++;                                                            \
        }                                                                                  \
    } while (0)
#define CHECK_EQ(a, b)                                                                     \
    do {                                                                                   \
        long long va_ = (long long)(a), vb_ = (long long)(b);                              \
        if (va_ != vb_) {                                                                  \
            fprintf(stderr, "%s:%d: CHECK_EQ failed: %s = %lld, %s = %lld\n", __FILE__,    \
                    __LINE__, #a, va_, #b, vb_);                                           \
            lh_test_failures++;                                                            \
        }                                                                                  \
    } while (0)
#define CHECK_NEAR(a, b, tol)                                                              \
    do {                                                                                   \
        double va_ = (double)(a), vb_ = (double)(b);                                       \
        if (!(fabs(va_ - vb_) <= (tol))) {                                                 \
            fprintf(stderr, "%s:%d: CHECK_NEAR failed: %s = %.9g, %s = %.9g\n", __FILE__,  \
                    __LINE__, #a, va_, #b, vb_);                                           \
            lh_test_failures++;                                                            \
        }                                                                                  \
    } while (0)
#define RUN(fn)                                                                            \
    do {                                                                                   \
        int before_ = lh_test_failures;                                                    \
        fn();                                                                              \
        printf("%s %s\n", lh_test_failures == before_ ? "ok  " : "FAIL", #fn);             \
    } while (0)
#define TEST_EXIT() (lh_test_failures ? (printf("%d failures\n", lh_test_failures), 1) : 0)

/* ---- synthetic pulse trains ------------------------------------------------------------
 * Times are kept as 64-bit virtual ticks and wrapped to the counter when written. */
#define TR_MAX 20000
/* angle tolerance: half a tick of rounding in the generator plus float32 */
#define TICK_RAD(hz) (2.0 * M_PI * 60.0 / (double)(hz))
#define ATOL(hz) (0.5 * TICK_RAD(hz) + 1e-6)

typedef struct {
    lh_pulse_t p[TR_MAX];
    size_t n;
    uint32_t tick_hz;
    unsigned counter_bits;
} train_t;

static inline void tr_init(train_t *t, uint32_t tick_hz, unsigned counter_bits)
{
    t->n = 0;
    t->tick_hz = tick_hz;
    t->counter_bits = counter_bits;
}

static inline uint64_t tr_t48(const train_t *t, double ticks48)
{
    return (uint64_t)llround(ticks48 * (double)t->tick_hz / 48e6);
}

static inline void tr_add(train_t *t, uint64_t rise, uint64_t width, unsigned ch)
{
    if (t->n >= TR_MAX)
        abort();
    uint64_t mask = t->counter_bits >= 32 ? 0xFFFFFFFFull : ((1ull << t->counter_bits) - 1u);
    lh_pulse_t *p = &t->p[t->n++];
    p->rise = (uint32_t)(rise & mask);
    p->width = (uint16_t)(width > 0xFFFFu ? 0xFFFFu : width);
    p->flags = width > 0xFFFFu ? LH_PULSE_F_WIDTH_SATURATED : 0;
    p->channel = (uint8_t)ch;
}

/* a sync flash of `code` seen on channels [0, n_ch): copies end together, channel c rises
 * 7 c ticks (48 MHz) late; nominal length 3000 + 500 code - 20 */
static inline void tr_flash(train_t *t, uint64_t at, unsigned code, unsigned n_ch)
{
    double len48 = 3000.0 + 500.0 * code - 20.0;
    for (unsigned c = 0; c < n_ch; c++)
        tr_add(t, at + tr_t48(t, 7.0 * c), tr_t48(t, len48 - 7.0 * c), c);
}

/* a sweep pulse whose centre (rise + width/2) lies where `angle` puts it after `flash` */
static inline uint64_t tr_sweep_rise(const train_t *t, uint64_t flash, double angle, uint64_t width)
{
    double turn = (double)t->tick_hz / 60.0;
    double centre = (double)flash + (angle + M_PI / 2.0) / (2.0 * M_PI) * turn;
    /* the decoder's centre is rise + width/2 to the half tick (no LH_CFG_CENTRE_FLOOR) */
    return (uint64_t)llround(centre - (double)width / 2.0);
}

/* Standard mode-B cycle: slot k (0..3): station k/2 sweeps rotor k%2.  Each station's
 * flash is seen when its bit is in vis_mask; the sweeping station's fan hits channel c at
 * angle ang[c][s][a].  bits: the data bit of each station's flash (ootx stream). */
typedef struct {
    unsigned n_ch;
    unsigned n_st;
    double ang[LH_MAX_CHANNELS][LH_MAX_STATIONS][2];
    double sweep_w48;
} scene_t;

static inline void tr_slot(train_t *t, const scene_t *sc, uint64_t slot_start, unsigned k,
                    unsigned vis_mask, unsigned sweep_mask, const unsigned *data_bits)
{
    unsigned sweeper = sc->n_st == 1 ? 0 : (k / 2) % sc->n_st;
    unsigned axis = k % 2;
    for (unsigned s = 0; s < sc->n_st; s++) {
        unsigned skip = s != sweeper;
        unsigned data = data_bits ? data_bits[s] & 1u : 0u;
        uint64_t at = slot_start + tr_t48(t, 20000.0 * s);
        if (vis_mask & (1u << s))
            tr_flash(t, at, (skip << 2) | (data << 1) | axis, sc->n_ch);
    }
    if (!(sweep_mask & (1u << sweeper)))
        return;
    uint64_t flash = slot_start + tr_t48(t, 20000.0 * sweeper);
    uint64_t w = tr_t48(t, sc->sweep_w48);
    for (unsigned c = 0; c < sc->n_ch; c++) {
        double a = sc->ang[c][sweeper][axis];
        if (isnan(a))
            continue;
        tr_add(t, tr_sweep_rise(t, flash, a, w), w, c);
    }
}

/* Put records in falling-edge order (stable), given that the train was generated in
 * virtual time and that it spans less than half the counter range. */
static inline void tr_sort_falling(train_t *t)
{
    if (t->n < 2)
        return;
    uint64_t mask = t->counter_bits >= 32 ? 0xFFFFFFFFull : ((1ull << t->counter_bits) - 1u);
    uint32_t base = t->p[0].rise;
    /* insertion sort on (rise - base) + width, modulo the counter */
    for (size_t i = 1; i < t->n; i++) {
        lh_pulse_t x = t->p[i];
        uint64_t fx = (((uint64_t)x.rise - base) & mask) + x.width;
        size_t j = i;
        while (j > 0) {
            const lh_pulse_t *y = &t->p[j - 1];
            uint64_t fy = (((uint64_t)y->rise - base) & mask) + y->width;
            if (fy <= fx)
                break;
            t->p[j] = t->p[j - 1];
            j--;
        }
        t->p[j] = x;
    }
}

static inline void scene_default(scene_t *sc, unsigned n_ch, unsigned n_st)
{
    memset(sc, 0, sizeof *sc);
    sc->n_ch = n_ch;
    sc->n_st = n_st;
    sc->sweep_w48 = 250.0;
    for (unsigned c = 0; c < n_ch; c++)
        for (unsigned s = 0; s < n_st; s++)
            for (unsigned a = 0; a < 2; a++)
                sc->ang[c][s][a] = -0.6 + 0.05 * c + 0.3 * s - 0.2 * a;
}

/* Sum of every pulse's final counter: must equal pulses_in after a flush. */
static inline uint64_t stats_accounted(const lh_stats_t *s)
{
    return (uint64_t)s->bad_channel + s->late + s->noise + s->ambient + s->sync_copies +
           s->sweeps_unlocked + s->sweeps_no_station + s->sweeps_outside + s->sweeps_ambiguous +
           s->sweeps_width + s->angles_out;
}

#endif /* LH_TEST_H */
