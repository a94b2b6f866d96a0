/* test_decoder.c - the pulse decoder on hand-built pulse trains. */
#include "lh_test.h"
#include "../../src/lh_internal.h"

static train_t T;
static lh_decoder_t D;
static lh_frame_t F[512];

static void dec_init(uint32_t hz, unsigned bits, unsigned n_ch, unsigned n_st)
{
    lh_config_t c;
    lh_config_default(&c);
    c.tick_hz = hz;
    c.counter_bits = (uint8_t)bits;
    c.n_channels = (uint8_t)n_ch;
    c.n_stations = (uint8_t)n_st;
    lh_decoder_init(&D, &c);
}

static size_t run_all(void)
{
    size_t n = lh_decoder_run(&D, T.p, T.n, F, 512);
    lh_decoder_flush(&D);
    while (n < 512 && lh_decoder_pop(&D, &F[n]))
        n++;
    return n;
}

/* cycles of the standard pattern; returns the tick after the last slot */
static uint64_t gen_cycles(const scene_t *sc, uint64_t t0, unsigned n_slots, unsigned vis,
                           unsigned first_k)
{
    uint64_t slot = tr_t48(&T, 400000.0);
    for (unsigned i = 0; i < n_slots; i++)
        tr_slot(&T, sc, t0 + i * slot, (first_k + i) % (2u * sc->n_st), vis, 0xFF, NULL);
    return t0 + n_slots * slot;
}

/* every angle present in frames [from, n) equals the scene's; returns the count */
static unsigned check_angles(const scene_t *sc, size_t from, size_t n, double tol)
{
    unsigned cnt = 0;
    for (size_t i = from; i < n; i++)
        for (unsigned c = 0; c < sc->n_ch; c++)
            for (unsigned s = 0; s < sc->n_st; s++)
                for (unsigned a = 0; a < 2; a++)
                    if (F[i].valid[c] & (1u << (2 * s + a))) {
                        CHECK_NEAR(F[i].angle[c][s][a], sc->ang[c][s][a], tol);
                        cnt++;
                    }
    return cnt;
}

static void test_sync_codes(void)
{
    /* every code at 48, 84 and 24 MHz, at the nominal length and at -50 / +25 ticks */
    const uint32_t hz[3] = {48000000u, 84000000u, 24000000u};
    for (unsigned h = 0; h < 3; h++) {
        dec_init(hz[h], 32, 4, 2);
        for (int code = 0; code < 8; code++)
            for (int off = -50; off <= 25; off += 75) {
                double len48 = 3000.0 + 500.0 * code + off;
                uint32_t w = (uint32_t)llround(len48 * hz[h] / 48e6);
                CHECK_EQ(lh_sync_code(&D, w), code);
            }
        CHECK_EQ(lh_sync_code(&D, (uint32_t)(2400.0 * hz[h] / 48e6)), -1);
    }
}

static void test_angles_station_order(void)
{
    /* two stations, 4 channels, 84 MHz: angles of both stations and rotors, and the
     * station index is the flash position (station 0 = first flash of the slot) */
    scene_t sc;
    scene_default(&sc, 4, 2);
    sc.ang[3][1][1] = 1.1;   /* near the laser-off edge (156 deg phase = 1.15 rad) */
    sc.ang[2][0][0] = -0.9;
    tr_init(&T, 84000000u, 32);
    dec_init(84000000u, 32, 4, 2);
    gen_cycles(&sc, 1000, 40, 3, 0);
    tr_sort_falling(&T);
    size_t n = run_all();
    CHECK(n >= 8);
    unsigned cnt = check_angles(&sc, 0, n, ATOL(T.tick_hz));
    const lh_stats_t *s = lh_decoder_stats(&D);
    CHECK_EQ(s->locks, 1);
    CHECK_EQ(s->angles_out, cnt);
    /* lock bound: slots 0 is lost (first group), slot 1 locks before its sweeps */
    CHECK_EQ(s->angles_out, 4u * 39u);
    CHECK_EQ(s->pulses_in, stats_accounted(s));
    /* whole cycles after the first frame: 4 slots x 4 channels */
    for (size_t i = 1; i + 1 < n; i++) {
        unsigned bits = 0;
        for (unsigned c = 0; c < 4; c++)
            bits += (unsigned)__builtin_popcount(F[i].valid[c] & 0xFu);
        CHECK_EQ(bits, 16);
        CHECK_EQ(F[i].cycle, i);
    }
}

static void test_timer_wrap(void)
{
    /* 32-bit counter wrapping in mid-cycle (48 MHz), and a 24-bit counter at 24 MHz that
     * wraps every 0.7 s, i.e. several times in the train */
    scene_t sc;
    scene_default(&sc, 3, 2);
    tr_init(&T, 48000000u, 32);
    dec_init(48000000u, 32, 3, 2);
    gen_cycles(&sc, 0xFFFFFFFFull - 9u * 400000u + 12345u, 24, 3, 0);
    tr_sort_falling(&T);
    size_t n = run_all();
    CHECK_EQ(check_angles(&sc, 0, n, ATOL(T.tick_hz)), 3u * 23u);
    CHECK_EQ(lh_decoder_stats(&D)->lock_losses, 0);

    tr_init(&T, 24000000u, 24);
    dec_init(24000000u, 24, 3, 2);
    gen_cycles(&sc, 5000, 300, 3, 0);   /* 2.5 s */
    /* sort falling within the wrapping counter: generate already nearly sorted; the
     * decoder's reorder copes with the copy order */
    size_t m = run_all();
    CHECK_EQ(check_angles(&sc, 0, m, ATOL(T.tick_hz)), 3u * 299u);
    CHECK_EQ(lh_decoder_stats(&D)->lock_losses, 0);
    CHECK_EQ(lh_decoder_stats(&D)->late, 0);
}

static void test_missing_sync(void)
{
    /* locked; in one slot the non-sweeping station's flash is missing: the angle still
     * comes from the sweeping flash.  In another the sweeping station's flash is missing:
     * the partner's skip flash names it and its time is extrapolated (flagged). */
    scene_t sc;
    scene_default(&sc, 2, 2);
    tr_init(&T, 48000000u, 32);
    dec_init(48000000u, 32, 2, 2);
    uint64_t slot = 400000, t = 1000;
    for (unsigned i = 0; i < 16; i++) {
        unsigned k = i % 4, vis = 3;
        if (i == 8)
            vis = 2;   /* slot 8: station 0 sweeps (k = 0) and only station 1's flash seen */
        if (i == 10)
            vis = 2;   /* slot 10: station 1 sweeps, station 0's flash missing */
        tr_slot(&T, &sc, t + i * slot, k, vis, 0xFF, NULL);
    }
    tr_sort_falling(&T);
    size_t n = run_all();
    CHECK_EQ(check_angles(&sc, 0, n, ATOL(T.tick_hz)), 2u * 15u);
    CHECK_EQ(lh_decoder_stats(&D)->angles_extrapolated, 2);
    unsigned flagged = 0;
    for (size_t i = 0; i < n; i++)
        for (unsigned c = 0; c < 2; c++)
            if (F[i].valid[c] & (1u << 8))
                flagged++;
    CHECK_EQ(flagged, 2);
}

static void test_sweep_outside_and_noise(void)
{
    scene_t sc;
    scene_default(&sc, 2, 2);
    tr_init(&T, 48000000u, 32);
    dec_init(48000000u, 32, 2, 2);
    gen_cycles(&sc, 1000, 12, 3, 0);
    /* slot 6 (station 1 x): a sweep-width pulse at rotor phase 10 deg, before the lasers
     * come on, and noise pulses (1 us) everywhere */
    uint64_t flash6 = 1000 + 6u * 400000u + 20000u;
    tr_add(&T, tr_sweep_rise(&T, flash6, -80.0 * M_PI / 180.0, 250), 250, 1);
    for (unsigned i = 0; i < 30; i++)
        tr_add(&T, 1000 + 150000ull * i + 777u, 40, i % 2);
    tr_sort_falling(&T);
    size_t n = run_all();
    const lh_stats_t *s = lh_decoder_stats(&D);
    CHECK_EQ(s->sweeps_outside, 1);
    CHECK_EQ(s->noise, 30);
    CHECK_EQ(check_angles(&sc, 0, n, ATOL(T.tick_hz)), 2u * 11u);
    CHECK_EQ(s->pulses_in, stats_accounted(s));
}

static void test_reflection(void)
{
    /* a later second pulse of similar width drops the channel's angle for that slot; a
     * clearly narrower one is ignored and the direct pulse gives the angle */
    scene_t sc;
    scene_default(&sc, 2, 2);
    tr_init(&T, 48000000u, 32);
    dec_init(48000000u, 32, 2, 2);
    gen_cycles(&sc, 1000, 12, 3, 0);
    uint64_t f4 = 1000 + 4u * 400000u;    /* slot 4: station 0, rotor 0 */
    tr_add(&T, tr_sweep_rise(&T, f4, sc.ang[0][0][0] + 0.2, 240), 240, 0);  /* similar */
    tr_add(&T, tr_sweep_rise(&T, f4, sc.ang[1][0][0] + 0.3, 100), 100, 1);  /* narrower */
    uint64_t f5 = 1000 + 5u * 400000u;    /* slot 5: a wider reflection on channel 0 */
    tr_add(&T, tr_sweep_rise(&T, f5, sc.ang[0][0][1] + 0.1, 300), 300, 0);
    tr_sort_falling(&T);
    size_t n = run_all();
    const lh_stats_t *s = lh_decoder_stats(&D);
    CHECK_EQ(check_angles(&sc, 0, n, ATOL(T.tick_hz)), 2u * 11u - 2u);   /* no wrong angle at all */
    CHECK_EQ(s->sweeps_ambiguous, 2u + 1u + 2u);
    CHECK_EQ(s->pulses_in, stats_accounted(s));
}

static void test_out_of_order(void)
{
    /* shuffle neighbouring records (a host link), within the reorder window */
    scene_t sc;
    scene_default(&sc, 6, 2);
    tr_init(&T, 84000000u, 32);
    dec_init(84000000u, 32, 6, 2);
    gen_cycles(&sc, 1000, 20, 3, 0);
    tr_sort_falling(&T);
    srand(7);
    size_t swaps = 0;
    for (size_t i = 0; i + 3 < T.n; i += 2) {
        size_t j = i + 1u + (size_t)(rand() % 2);
        /* a host link reorders records that arrive close together (< 100 us) */
        if (T.p[j].rise - T.p[i].rise > 8400u && T.p[i].rise - T.p[j].rise > 8400u)
            continue;
        lh_pulse_t x = T.p[i];
        T.p[i] = T.p[j];
        T.p[j] = x;
        swaps++;
    }
    CHECK(swaps > 100);
    size_t n = run_all();
    CHECK_EQ(check_angles(&sc, 0, n, ATOL(T.tick_hz)), 6u * 19u);
    CHECK_EQ(lh_decoder_stats(&D)->late, 0);
    /* a record far behind: late */
    lh_pulse_t old = {.rise = 1000, .width = 250, .channel = 0, .flags = 0};
    lh_decoder_push(&D, &old);
    CHECK_EQ(lh_decoder_stats(&D)->late, 1);
}

static void test_lock_loss_and_recovery(void)
{
    scene_t sc;
    scene_default(&sc, 2, 2);
    tr_init(&T, 48000000u, 32);
    dec_init(48000000u, 32, 2, 2);
    uint64_t t = gen_cycles(&sc, 1000, 12, 3, 0);
    /* 30 slots of nothing (stations occluded), then visible again */
    t += 30u * 400000u;
    gen_cycles(&sc, t, 12, 3, 2);
    tr_sort_falling(&T);
    size_t n = run_all();
    const lh_stats_t *s = lh_decoder_stats(&D);
    CHECK_EQ(s->lock_losses, 1);
    CHECK_EQ(s->locks, 2);
    /* each visible stretch loses its first slot (lock bound: angles from the 2nd slot) */
    CHECK_EQ(check_angles(&sc, 0, n, ATOL(T.tick_hz)), 2u * 11u * 2u);
    CHECK_EQ(s->pulses_in, stats_accounted(s));
}

static void test_one_station_visible(void)
{
    /* locked with both, then only station 1 is visible: its angles keep coming, station
     * 0's are simply missing; never a station-1 angle filed as station 0 */
    scene_t sc;
    scene_default(&sc, 2, 2);
    tr_init(&T, 48000000u, 32);
    dec_init(48000000u, 32, 2, 2);
    uint64_t t = gen_cycles(&sc, 1000, 8, 3, 0);
    for (unsigned i = 0; i < 40; i++)
        tr_slot(&T, &sc, t + i * 400000ull, i % 4, 2, 2, NULL);
    tr_sort_falling(&T);
    size_t n = run_all();
    CHECK_EQ(check_angles(&sc, 0, n, ATOL(T.tick_hz)), 2u * 7u + 2u * 20u);
    CHECK_EQ(lh_decoder_stats(&D)->lock_losses, 0);

    /* only one station visible from the start: never locks, no angle */
    tr_init(&T, 48000000u, 32);
    dec_init(48000000u, 32, 2, 2);
    for (unsigned i = 0; i < 40; i++)
        tr_slot(&T, &sc, 1000 + i * 400000ull, i % 4, 2, 2, NULL);
    tr_sort_falling(&T);
    n = run_all();
    CHECK_EQ(n, 0);
    CHECK_EQ(lh_decoder_stats(&D)->locks, 0);
}

static void test_mode_a(void)
{
    /* a single station (mode A): sweeps every slot, never skips; n_stations = 1 */
    scene_t sc;
    scene_default(&sc, 3, 1);
    tr_init(&T, 84000000u, 32);
    dec_init(84000000u, 32, 3, 1);
    gen_cycles(&sc, 1000, 20, 1, 0);
    tr_sort_falling(&T);
    size_t n = run_all();
    /* lock on the 3rd sweeping flash: slots 0 and 1 lost */
    CHECK_EQ(check_angles(&sc, 0, n, ATOL(T.tick_hz)), 3u * 18u);
    CHECK(n >= 8);
}

int main(void)
{
    RUN(test_sync_codes);
    RUN(test_angles_station_order);
    RUN(test_timer_wrap);
    RUN(test_missing_sync);
    RUN(test_sweep_outside_and_noise);
    RUN(test_reflection);
    RUN(test_out_of_order);
    RUN(test_lock_loss_and_recovery);
    RUN(test_one_station_visible);
    RUN(test_mode_a);
    return TEST_EXIT();
}
