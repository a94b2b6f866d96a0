/* test_rate.c - the receiver clock-rate correction (lh_lock.c, "receiver clock rate") on the
 * twin's golden pulses (tests/target/golden_twin.h) with the receiver's ticks scaled by
 * (1 + ppm 1e-6): every angle against the unscaled stream's, with the correction and with
 * LH_CFG_NOMINAL_RATE.  Prints the table (DECODER.md, "Clock rate"). */
#include "golden_twin.h"
#include "lh_test.h"

#define N_FRAMES_MAX 128

static lh_decoder_t dec;
static lh_frame_t ideal[N_FRAMES_MAX], got[N_FRAMES_MAX];
static lh_pulse_t pulses[GOLDEN_N_PULSES];

static void load(double ppm)
{
    const uint32_t t0 = golden_pulse_words[0];
    for (unsigned i = 0; i < GOLDEN_N_PULSES; i++) {
        const uint32_t w = golden_pulse_words[2u * i + 1u];
        const int32_t dt = (int32_t)(golden_pulse_words[2u * i] - t0);   /* < 2^31: 3 s */
        const double k = 1.0 + ppm * 1e-6;
        pulses[i].rise = t0 + (uint32_t)(int32_t)lround((double)dt * k);
        pulses[i].width = (uint16_t)lround((double)(w & 0xFFFFu) * k);
        pulses[i].channel = (uint8_t)(w >> 16);
        pulses[i].flags = (uint8_t)(w >> 24);
    }
}

static unsigned decode(lh_frame_t *out, uint8_t flags, float *ppm)
{
    lh_config_t c;
    lh_config_default(&c);
    c.tick_hz = GOLDEN_TICK_HZ;
    c.counter_bits = GOLDEN_COUNTER_BITS;
    c.n_channels = GOLDEN_CHANNELS;
    c.n_stations = GOLDEN_STATIONS;
    c.flags = flags;
    lh_decoder_init(&dec, &c);
    unsigned n = 0;
    for (unsigned i = 0; i < GOLDEN_N_PULSES; i++) {
        lh_decoder_push(&dec, &pulses[i]);
        while (n < N_FRAMES_MAX && lh_decoder_pop(&dec, &out[n]))
            n++;
    }
    lh_decoder_flush(&dec);
    while (n < N_FRAMES_MAX && lh_decoder_pop(&dec, &out[n]))
        n++;
    *ppm = lh_decoder_rate_ppm(&dec);
    return n;
}

/* Largest |angle - ideal| over frames [from, n) with the same valid bits; -1 if the
 * frames or their valid bits differ. */
static double max_error(const lh_frame_t *f, unsigned n, unsigned n_ideal, unsigned from)
{
    if (n != n_ideal)
        return -1.0;
    double m = 0.0;
    for (unsigned k = from; k < n; k++)
        for (unsigned ch = 0; ch < GOLDEN_CHANNELS; ch++) {
            if (f[k].valid[ch] != ideal[k].valid[ch])
                return -1.0;
            for (unsigned s = 0; s < GOLDEN_STATIONS; s++)
                for (unsigned a = 0; a < LH_AXES; a++)
                    if (f[k].valid[ch] & (1u << (LH_AXES * s + a))) {
                        const double e = fabs((double)f[k].angle[ch][s][a] -
                                              (double)ideal[k].angle[ch][s][a]);
                        m = e > m ? e : m;
                    }
        }
    return m;
}

/* The first frame from which the error stays within tol. */
static unsigned settled(const lh_frame_t *f, unsigned n, double tol)
{
    unsigned k = n;
    while (k > 0u && max_error(f, k, k, k - 1u) <= tol)
        k--;
    return k;
}

static void test_rate_correction(void)
{
    /* one tick of rotor phase: 2 pi / (tick_hz / 60).  Scaling re-rounds every rise and
     * width to whole ticks, so even a perfect correction leaves up to 1.25 ticks (centre
     * 0.5 + 0.25, reference flash 0.5) */
    const double tick = 2.0 * M_PI * 60.0 / (double)GOLDEN_TICK_HZ, quant = 1.25 * tick;
    const unsigned from = 30;   /* frames after ~1 s (a frame per 4 slots, 33 ms) */
    float ppm_ideal;
    load(0.0);
    const unsigned n_ideal = decode(ideal, 0, &ppm_ideal);
    CHECK(n_ideal > from + 20u);
    printf("clock rate, golden_twin.h (%u frames, 1 tick = %.3g rad): max |angle error| vs "
           "the unscaled stream in ticks, all frames / from frame %u; frame from which the "
           "corrected error stays <= 1.25 ticks\n", n_ideal, tick, from);
    printf("%8s %10s %18s %18s %8s\n", "ppm", "measured", "nominal rate", "corrected", "settled");
    static const double ppms[] = {0.0, 20.0, 50.0, 100.0, -50.0};
    for (unsigned i = 0; i < sizeof ppms / sizeof ppms[0]; i++) {
        float m_nom, m_cor;
        load(ppms[i]);
        const unsigned n_nom = decode(got, LH_CFG_NOMINAL_RATE, &m_nom);
        const double e_nom = max_error(got, n_nom, n_ideal, 0);
        const double e_nom1 = max_error(got, n_nom, n_ideal, from);
        const unsigned n_cor = decode(got, 0, &m_cor);
        const double e_cor = max_error(got, n_cor, n_ideal, 0);
        const double e_cor1 = max_error(got, n_cor, n_ideal, from);
        const unsigned k = settled(got, n_cor, quant);
        printf("%8.0f %10.2f %8.2f / %7.2f %8.2f / %7.2f %8u\n", ppms[i], (double)m_cor,
               e_nom / tick, e_nom1 / tick, e_cor / tick, e_cor1 / tick, k);
        CHECK(e_nom >= 0.0 && e_cor >= 0.0);   /* same frames, same angles present */
        CHECK_NEAR(m_cor, ppms[i], 0.5);        /* the rate is measured */
        CHECK(e_cor1 <= quant);                 /* and corrected, once measured */
        CHECK(e_cor <= e_nom);                  /* never worse, also before */
        if (ppms[i] == 0.0)
            CHECK(e_cor == 0.0 && e_nom == 0.0);   /* a perfect clock: bit for bit */
        else
            CHECK(e_nom1 > 3.0 * tick);            /* without correction: visibly off */
    }
}

int main(void)
{
    RUN(test_rate_correction);
    return TEST_EXIT();
}
