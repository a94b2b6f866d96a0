/* test_uplink.c - ring -> PULSES/STATUS frames -> bytes -> the core's frame reader, on the
 * Cortex-M4: the board's output path end to end without the UART. */
#include <string.h>

#include "lh_crc32.h"
#include "lh_frame.h"
#include "lh_ring.h"
#include "lh_test.h"
#include "lh_uplink.h"

typedef struct {
    uint8_t buf[24 * 1024];
    size_t n;
    bool busy;
    bool fail;
    unsigned writes;
} sink_t;

static sink_t sink;
static lh_ring_t ring;
static lh_uplink_t up;
static lh_frame_reader_t rd;

static bool sink_busy(void *ctx) { return ((sink_t *)ctx)->busy; }
static bool sink_write(void *ctx, const uint8_t *d, size_t n)
{
    sink_t *s = ctx;
    if (s->fail || s->n + n > sizeof s->buf) {
        return false;
    }
    memcpy(s->buf + s->n, d, n);
    s->n += n;
    s->writes++;
    return true;
}

static const lh_output_t out = {sink_busy, sink_write, &sink};

typedef struct {
    unsigned pulses_frames, status_frames, other;
    uint32_t records;
    uint32_t next_rise;   /* records must come back in order: rise = 10 * index */
    int in_order;
    lh_board_status_t last_status;
    uint16_t first_seq, last_seq;
} parsed_t;

static void parse_all(parsed_t *p)
{
    memset(p, 0, sizeof *p);
    p->in_order = 1;
    lh_frame_reader_init(&rd);
    size_t off = 0;
    int first = 1;
    while (off < sink.n) {
        bool got = false;
        off += lh_frame_reader_feed(&rd, sink.buf + off, sink.n - off, &got);
        if (!got) {
            continue;
        }
        if (first) {
            p->first_seq = rd.seq;
            first = 0;
        }
        p->last_seq = rd.seq;
        if (rd.type == LH_FRAME_PULSES) {
            p->pulses_frames++;
            for (size_t i = 0; i + LH_PULSE_RECORD_SIZE <= rd.payload_len; i += 8) {
                const uint8_t *b = rd.payload + i;
                uint32_t rise = (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 |
                                (uint32_t)b[3] << 24;
                uint16_t width = (uint16_t)(b[4] | b[5] << 8);
                p->in_order &= rise == p->next_rise && width == (uint16_t)(p->next_rise / 10u) &&
                               b[6] == (p->next_rise / 10u) % 3u;
                p->next_rise += 10u;
                p->records++;
            }
        } else if (rd.type == LH_FRAME_STATUS && rd.payload_len == LH_BOARD_STATUS_SIZE) {
            p->status_frames++;
            memcpy(&p->last_status, rd.payload, sizeof p->last_status);
        } else {
            p->other++;
        }
    }
}

static void push_n(uint32_t *idx, uint32_t n)
{
    for (uint32_t k = 0; k < n; k++, (*idx)++) {
        lh_pulse_t p = {10u * *idx, (uint16_t)*idx, (uint8_t)(*idx % 3u), 0u};
        lh_ring_push(&ring, &p);
    }
}

static void test_crc_check_value(void)
{
    LH_CHECK_EQ(lh_crc32(0, "123456789", 9), 0xCBF43926u);
}

static void test_batches_and_status(void)
{
    memset(&sink, 0, sizeof sink);
    lh_ring_init(&ring);
    lh_uplink_init(&up, &out, &ring, NULL, 3, true, 0u);
    uint32_t idx = 0;
    uint32_t now = 0;
    /* 1000 records in bursts, output always free: 7 full frames + partial ones on time-out */
    for (int burst = 0; burst < 10; burst++) {
        push_n(&idx, 100);
        lh_uplink_poll(&up, now);
        now += LH_UPLINK_FLUSH_TICKS / 4u;
    }
    now += LH_UPLINK_FLUSH_TICKS;
    lh_uplink_poll(&up, now);           /* the partial batch is due */
    LH_CHECK_EQ(up.n, 0);
    now += LH_UPLINK_STATUS_TICKS;
    lh_uplink_poll(&up, now);           /* STATUS is due */
    parsed_t p;
    parse_all(&p);
    LH_CHECK_EQ(p.records, 1000);
    LH_CHECK(p.in_order);
    LH_CHECK(p.pulses_frames >= 8u);
    LH_CHECK_EQ(p.status_frames, 1);
    LH_CHECK_EQ(p.other, 0);
    LH_CHECK_EQ(rd.stats.crc_errors + rd.stats.framing_errors + rd.stats.lost, 0);
    LH_CHECK_EQ(p.last_status.pulses_captured, 1000);
    LH_CHECK_EQ(p.last_status.ring_overflows, 0);
    LH_CHECK_EQ(p.last_status.frames_sent, p.pulses_frames); /* frames before this STATUS */
    LH_CHECK_EQ(p.last_status.uptime_ticks, now);
    LH_CHECK_EQ((uint16_t)(p.last_seq - p.first_seq + 1u), p.pulses_frames + 1u);
}

static void test_backpressure_and_drops(void)
{
    memset(&sink, 0, sizeof sink);
    lh_ring_init(&ring);
    lh_uplink_init(&up, &out, &ring, NULL, 3, true, 0u);
    uint32_t idx = 0;
    sink.busy = true;
    push_n(&idx, LH_RING_CAP);
    lh_uplink_poll(&up, 0u);
    /* one batch taken, then held: the rest waits in the ring, nothing lost */
    LH_CHECK_EQ(up.n, LH_UPLINK_BATCH);
    LH_CHECK_EQ(lh_ring_count(&ring), LH_RING_CAP - LH_UPLINK_BATCH);
    push_n(&idx, LH_UPLINK_BATCH + 5u);     /* ring refills; 5 more do not fit */
    LH_CHECK_EQ(lh_ring_overflows(&ring), 5);
    LH_CHECK_EQ(sink.writes, 0);
    sink.busy = false;
    lh_uplink_poll(&up, 1u);
    lh_uplink_flush(&up, 2u);
    parsed_t p;
    parse_all(&p);
    LH_CHECK_EQ(p.records, LH_RING_CAP + LH_UPLINK_BATCH);
    LH_CHECK(p.in_order);
    LH_CHECK_EQ(p.last_status.ring_overflows, 5);

    /* a failing write is an output drop, counted, and the sequence number shows the gap */
    sink.fail = true;
    push_n(&idx, 3);
    lh_uplink_flush(&up, 3u);
    LH_CHECK_EQ(up.output_drops, 2); /* the PULSES frame and the STATUS frame */
    sink.fail = false;
    lh_uplink_flush(&up, 4u);
    size_t before = rd.stats.lost;
    parse_all(&p);
    LH_CHECK_EQ(rd.stats.lost, before + 2u);
    LH_CHECK_EQ(p.last_status.output_drops, 2);
}

int main(void)
{
    lh_test_begin("test_uplink");
    test_crc_check_value();
    test_batches_and_status();
    test_backpressure_and_drops();
    return lh_test_end("test_uplink");
}
