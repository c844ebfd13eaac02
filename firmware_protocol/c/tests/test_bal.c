/*
 * Unit tests of the C core: every vector of vectors.json both ways, the firmware rules of
 * PROTOCOL.md section 7, the grid's position rule, and a bounded fuzz loop.
 * Built by `make firmware-test` with -Werror and the address and undefined-behaviour
 * sanitizers; prints one line per failure and "N passed, N failed" at the end.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "bal_fw.h"
#include "vectors.h"

static int passed, failed;

#define CHECK(cond)                                                                  \
    do {                                                                             \
        if (cond) {                                                                  \
            passed++;                                                                \
        } else {                                                                     \
            failed++;                                                                \
            printf("%s:%d: %s: CHECK(%s) failed\n", __FILE__, __LINE__, __func__, #cond); \
        }                                                                            \
    } while (0)

/* ------------------------------------------------------------------ helpers */

static int msg_equal(const bal_msg_t *a, const bal_msg_t *b)
{
    if (a->type != b->type || a->seq != b->seq)
        return 0;
    switch (a->type) {
    case BAL_BOOT:
        return a->u.boot.reset_cause == b->u.boot.reset_cause
               && a->u.boot.firmware_build == b->u.boot.firmware_build;
    case BAL_IDENTIFY: {
        const bal_identify_t *x = &a->u.identify, *y = &b->u.identify;
        return x->protocol_version == y->protocol_version && x->schema_hash == y->schema_hash
               && x->firmware_build == y->firmware_build && x->grid_pitch_um == y->grid_pitch_um
               && x->grid_beams_x == y->grid_beams_x && x->grid_beams_y == y->grid_beams_y
               && x->servo_angle_max_urad == y->servo_angle_max_urad
               && x->servo_slew_max_urad_s == y->servo_slew_max_urad_s
               && x->watchdog_us == y->watchdog_us && x->scan_rate_mhz == y->scan_rate_mhz;
    }
    case BAL_BALL:
        return a->u.ball.sensor_time_us == b->u.ball.sensor_time_us
               && a->u.ball.x_um == b->u.ball.x_um && a->u.ball.y_um == b->u.ball.y_um
               && a->u.ball.flags == b->u.ball.flags && a->u.ball.beam_count == b->u.ball.beam_count;
    case BAL_STATUS:
        return a->u.status.flags == b->u.status.flags
               && a->u.status.bad_frames_rx == b->u.status.bad_frames_rx
               && a->u.status.commands_rejected == b->u.status.commands_rejected;
    case BAL_SERVO:
        return a->u.servo.phi_x_urad == b->u.servo.phi_x_urad
               && a->u.servo.phi_y_urad == b->u.servo.phi_y_urad;
    default:
        return 1;
    }
}

/* A host-side decoder (255-byte buffer, like the Python FrameDecoder). */
typedef struct {
    bal_rx_t rx;
    uint8_t buf[BAL_MAX_ENCODED_BYTES];
    bal_msg_t msgs[512];
    int n;
    int dropped[8];
} host_t;

static void host_init(host_t *h)
{
    memset(h, 0, sizeof *h);
    bal_rx_init(&h->rx, h->buf, BAL_MAX_ENCODED_BYTES);
}

static void host_feed(host_t *h, const uint8_t *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        bal_msg_t m;
        int r = bal_rx_push(&h->rx, p[i], &m);
        if (r == BAL_OK && h->n < 512)
            h->msgs[h->n++] = m;
        else if (r > 0)
            h->dropped[r]++;
    }
}

/* Everything the firmware sends goes to the sink as soon as it is queued (the UART drains
 * the transmit queue between events), so the tests never fill the 256-byte queue by accident. */
static host_t sink;

static void collect(bal_fw_t *fw)
{
    uint8_t out[BAL_FW_TX_CAP];
    size_t n = bal_fw_tx_take(fw, out, sizeof out);
    host_feed(&sink, out, n);
}

/* What the firmware sent since the last call, decoded into h. */
static void drain(bal_fw_t *fw, host_t *h)
{
    collect(fw);
    *h = sink;
    host_init(&sink);
}

static int count_type(const host_t *h, uint8_t type)
{
    int i, c = 0;
    for (i = 0; i < h->n; i++)
        c += h->msgs[i].type == type;
    return c;
}

static const bal_msg_t *first_of(const host_t *h, uint8_t type)
{
    int i;
    for (i = 0; i < h->n; i++)
        if (h->msgs[i].type == type)
            return &h->msgs[i];
    return NULL;
}

static bal_fw_config_t reference_config(void)
{
    bal_fw_config_t c;
    memset(&c, 0, sizeof c);
    c.firmware_build = 0x51D00001UL;
    c.grid_pitch_um = 2500;
    c.grid_beams_x = 41;
    c.grid_beams_y = 41;
    c.servo_angle_max_urad = 300000UL;
    c.servo_slew_max_urad_s = 5000000UL;
    c.watchdog_us = 100000UL;
    c.scan_period_us = 5000;
    c.scan_rate_mhz = 200000UL;
    c.pwm_period_us = 20000UL;
    c.latency_scans = 1;
    return c;
}

static size_t frame_of(uint8_t type, uint16_t seq, int32_t a, int32_t b, uint8_t *out)
{
    bal_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = type;
    m.seq = seq;
    m.u.servo.phi_x_urad = a;
    m.u.servo.phi_y_urad = b;
    return bal_encode_frame(&m, out);
}

static void host_sends(bal_fw_t *fw, uint8_t type, int32_t a, int32_t b, uint32_t now)
{
    uint8_t f[BAL_V1_MAX_WIRE_BYTES];
    size_t n = frame_of(type, 0, a, b, f);
    bal_fw_feed(fw, f, n, now);
    collect(fw);
}

/* tick at every event up to t (the way the hardware layer does), with a ball at the centre */
static void run_to(bal_fw_t *fw, uint32_t t, const uint8_t *beams)
{
    for (;;) {
        uint32_t e = bal_fw_next_event_us(fw);
        uint32_t te = (uint32_t)(e - t) < 0x80000000UL ? t : e;
        bal_fw_tick(fw, te, beams);
        collect(fw);
        if (te == t)
            break;
    }
}

static void set_beam(uint8_t *bits, unsigned i)
{
    bits[i >> 3] = (uint8_t)(bits[i >> 3] | (1u << (i & 7u)));
}

static void ball_beams(uint8_t *bits, unsigned xlo, unsigned xhi, unsigned ylo, unsigned yhi)
{
    unsigned i;
    memset(bits, 0, BAL_FW_BEAM_BYTES);
    for (i = xlo; i <= xhi; i++)
        set_beam(bits, i);
    for (i = ylo; i <= yhi; i++)
        set_beam(bits, 41 + i);
}

/* ------------------------------------------------------------------ codec */

static void test_crc_check_value(void)
{
    CHECK(bal_crc16((const uint8_t *)"123456789", 9) == 0x29B1u);
    CHECK(CRC_CHECK_VALUE == 0x29B1u);
    CHECK(VECTORS_SCHEMA_HASH == BAL_SCHEMA_HASH);
}

static void test_cobs_vectors(void)
{
    int i;
    for (i = 0; i < N_COBS; i++) {
        uint8_t enc[300], dec[300];
        size_t n = bal_cobs_encode(COBS[i].raw, COBS[i].raw_len, enc);
        int d = bal_cobs_decode(COBS[i].enc, COBS[i].enc_len, dec, sizeof dec);
        CHECK(n == COBS[i].enc_len && memcmp(enc, COBS[i].enc, n) == 0);
        CHECK(d == (int)COBS[i].raw_len && memcmp(dec, COBS[i].raw, COBS[i].raw_len) == 0);
        if (n != COBS[i].enc_len || d != (int)COBS[i].raw_len)
            printf("  cobs vector %s\n", COBS[i].name);
    }
}

static void test_valid_vectors_both_ways(void)
{
    int i;
    for (i = 0; i < N_VALID; i++) {
        uint8_t raw[64], frame[64], again[64];
        size_t nr = bal_encode_raw(&VALID[i].msg, raw);
        size_t nf = bal_encode_frame(&VALID[i].msg, frame);
        host_t h;
        CHECK(nr == VALID[i].raw_len && memcmp(raw, VALID[i].raw, nr) == 0);
        CHECK(nf == VALID[i].frame_len && memcmp(frame, VALID[i].frame, nf) == 0);
        host_init(&h);
        host_feed(&h, VALID[i].frame, VALID[i].frame_len);
        CHECK(h.n == 1 && msg_equal(&h.msgs[0], &VALID[i].msg));
        if (h.n == 1)
            CHECK(bal_encode_frame(&h.msgs[0], again) == VALID[i].frame_len
                  && memcmp(again, VALID[i].frame, VALID[i].frame_len) == 0);
        if (h.n != 1 || !msg_equal(&h.msgs[0], &VALID[i].msg))
            printf("  valid vector %s\n", VALID[i].name);
    }
}

static void test_invalid_vectors_are_dropped_for_their_reason(void)
{
    int i;
    for (i = 0; i < N_INVALID; i++) {
        host_t h;
        int r, k, total = 0;
        bal_fw_t fw;
        bal_fw_config_t c = reference_config();
        host_init(&h);
        host_feed(&h, INVALID[i].frame, INVALID[i].frame_len);
        for (k = 0; k < 8; k++)
            total += h.dropped[k];
        CHECK(h.n == 0 && total == 1 && h.dropped[INVALID[i].reason] == 1);
        if (h.dropped[INVALID[i].reason] != 1)
            printf("  invalid vector %s\n", INVALID[i].name);
        /* the firmware's smaller buffer drops it too, counted once */
        bal_fw_boot(&fw, &c, 0, BAL_RESET_POWER_ON);
        bal_fw_feed(&fw, INVALID[i].frame, INVALID[i].frame_len, 10);
        CHECK(fw.bad_frames_rx == 1 && fw.commands_rejected == 0);
        r = (int)fw.session_open;
        CHECK(r == 0);
    }
}

static void test_encoder_refuses_out_of_range_fields(void)
{
    uint8_t f[64];
    bal_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = BAL_SERVO;
    m.u.servo.phi_x_urad = BAL_ANGLE_RANGE_URAD + 1;
    CHECK(bal_encode_frame(&m, f) == 0);
    m.u.servo.phi_x_urad = -BAL_ANGLE_RANGE_URAD;
    CHECK(bal_encode_frame(&m, f) == 17);
    m.type = BAL_BALL;
    m.u.ball.flags = 2;
    CHECK(bal_encode_frame(&m, f) == 0);
    m.type = 0x7F;
    CHECK(bal_encode_frame(&m, f) == 0);
}

static void test_overlong_run_is_counted_at_its_256th_byte(void)
{
    bal_rx_t rx;
    uint8_t buf[48];
    bal_msg_t m;
    int i, r = 0;
    bal_rx_init(&rx, buf, sizeof buf);
    for (i = 0; i < 255; i++)
        CHECK(bal_rx_push(&rx, 0x11, &m) == BAL_RX_PENDING);
    r = bal_rx_push(&rx, 0x11, &m);
    CHECK(r == BAL_DROP_OVERSIZE);
    for (i = 0; i < 100; i++)
        CHECK(bal_rx_push(&rx, 0x22, &m) == BAL_RX_PENDING);
    CHECK(bal_rx_push(&rx, 0, &m) == BAL_RX_PENDING);   /* end of the run: already counted */
    CHECK(bal_rx_push(&rx, 0, &m) == BAL_RX_EMPTY);
    /* a 100-byte run overflows the 48-byte buffer: counted at its delimiter */
    for (i = 0; i < 100; i++)
        CHECK(bal_rx_push(&rx, 0x33, &m) == BAL_RX_PENDING);
    CHECK(bal_rx_push(&rx, 0, &m) == BAL_DROP_OVERSIZE);
}

/* ------------------------------------------------------------------ firmware rules */

static void test_boot_sends_delimiter_and_boot_then_stays_quiet(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    uint8_t out[64];
    host_t h;
    bal_fw_boot(&fw, &c, 0, BAL_RESET_EXTERNAL_PIN);
    CHECK(bal_fw_tx_take(&fw, out, 1) == 1 && out[0] == 0);
    host_init(&sink);
    drain(&fw, &h);
    CHECK(h.n == 1 && h.msgs[0].type == BAL_BOOT && h.msgs[0].seq == 0);
    CHECK(h.msgs[0].u.boot.reset_cause == BAL_RESET_EXTERNAL_PIN);
    CHECK(h.msgs[0].u.boot.firmware_build == 0x51D00001UL);
    run_to(&fw, 2000000UL, NULL);
    drain(&fw, &h);
    CHECK(h.n == 0);                             /* no host: no BALL, no STATUS */
    CHECK(fw.level_active && fw.output_urad[0] == 0 && fw.output_urad[1] == 0);
}

static void test_hello_gives_identify_status_and_balls(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    host_t h;
    uint8_t beams[BAL_FW_BEAM_BYTES];
    const bal_msg_t *id, *ball;
    int i, balls = 0;
    uint32_t last = 0;
    ball_beams(beams, 20 - 4 + 1, 20 + 4, 10, 17);     /* x run 17..24, y run 10..17 */
    bal_fw_boot(&fw, &c, 0, BAL_RESET_POWER_ON);
    drain(&fw, &h);
    run_to(&fw, 10100, beams);
    host_sends(&fw, BAL_HELLO, 0, 0, 10100);
    run_to(&fw, 210100UL, beams);
    drain(&fw, &h);
    id = first_of(&h, BAL_IDENTIFY);
    CHECK(h.n > 2 && h.msgs[0].type == BAL_IDENTIFY && h.msgs[1].type == BAL_STATUS);
    CHECK(id && id->seq == 1 && id->u.identify.schema_hash == BAL_SCHEMA_HASH
          && id->u.identify.grid_beams_x == 41 && id->u.identify.scan_rate_mhz == 200000UL
          && id->u.identify.servo_angle_max_urad == 300000UL);
    CHECK(h.msgs[1].u.status.flags == BAL_STATUS_LEVEL_ACTIVE);
    for (i = 0; i < h.n; i++) {
        CHECK(h.msgs[i].seq == (uint16_t)(i + 1));  /* one counter for all, BOOT was 0 */
        if (h.msgs[i].type == BAL_BALL) {
            if (balls)
                CHECK(h.msgs[i].u.ball.sensor_time_us - last == 5000);
            last = h.msgs[i].u.ball.sensor_time_us;
            balls++;
        }
    }
    CHECK(balls == 40);                          /* 200 Hz for 0.2 s */
    ball = first_of(&h, BAL_BALL);
    /* first BALL at the 15 ms scan reports the 10 ms scan (one scan of latency) */
    CHECK(ball && ball->u.ball.sensor_time_us == 10000);
    CHECK(ball && ball->u.ball.x_um == 1250 && ball->u.ball.y_um == -16250
          && ball->u.ball.flags == BAL_BALL_PRESENT && ball->u.ball.beam_count == 16);
    CHECK(count_type(&h, BAL_STATUS) == 3);      /* at 10.1 ms, then every 100 ms */
}

static bal_fw_t *in_session(bal_fw_t *fw, bal_fw_config_t *c)
{
    host_t h;
    bal_fw_boot(fw, c, 0, BAL_RESET_POWER_ON);
    host_sends(fw, BAL_HELLO, 0, 0, 0);
    run_to(fw, 0, NULL);
    drain(fw, &h);
    return fw;
}

static void test_servo_refused_outside_a_session(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    bal_fw_boot(&fw, &c, 0, BAL_RESET_POWER_ON);
    host_sends(&fw, BAL_SERVO, 100000, 100000, 10000);
    run_to(&fw, 100000UL, NULL);
    CHECK(fw.commands_rejected == 1 && !fw.armed && fw.target_urad[0] == 0);
    CHECK(fw.output_urad[0] == 0 && fw.level_active);
}

static void test_servo_is_clamped_and_slew_limited(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    in_session(&fw, &c);
    host_sends(&fw, BAL_SERVO, 1000000L, -20000L, 10000);
    CHECK(fw.target_urad[0] == 300000L && fw.target_urad[1] == -20000L);
    CHECK(!fw.level_active && fw.armed);
    run_to(&fw, 20000, NULL);                  /* 10 ms at 5 rad/s: 50 000 urad */
    CHECK(fw.output_urad[0] == 50000L && fw.output_urad[1] == -20000L);
    host_sends(&fw, BAL_SERVO, -1000000L, 0, 20000);
    CHECK(fw.target_urad[0] == -300000L);
}

/* A SERVO between scans reaches the servo at the next PWM frame: the core's next event is the
 * PWM event BAL_FW_PWM_LEAD_US before that frame (not the next scan), and the output then has
 * moved toward the new target since the SERVO arrived. */
static void test_servo_reaches_the_next_pwm_frame(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    in_session(&fw, &c);
    run_to(&fw, 17000, NULL);
    host_sends(&fw, BAL_SERVO, 40000L, -5000L, 17000);
    CHECK(bal_fw_next_event_us(&fw) == 20000UL - BAL_FW_PWM_LEAD_US);
    bal_fw_tick(&fw, 20000UL - BAL_FW_PWM_LEAD_US, NULL);
    /* 2 999 us at 5 rad/s from the arrival: 14 995 urad on x; y is within the slew */
    CHECK(fw.output_urad[0] == 14995L && fw.output_urad[1] == -5000L);
    CHECK(bal_fw_next_event_us(&fw) == 20000UL);  /* the scan, then the next frame's event */
    bal_fw_tick(&fw, 20000UL, NULL);
    CHECK(bal_fw_next_event_us(&fw) == 25000UL);
    run_to(&fw, 35000UL, NULL);
    CHECK(bal_fw_next_event_us(&fw) == 40000UL - BAL_FW_PWM_LEAD_US);
}

static void test_watchdog_levels_after_more_than_100000_us(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    host_t h;
    uint32_t t;
    in_session(&fw, &c);
    for (t = 5123; t < 200000UL; t += 5000) {
        run_to(&fw, t, NULL);
        host_sends(&fw, BAL_SERVO, 100000L, 50000L, t);
    }
    t -= 5000;                                  /* the last SERVO */
    CHECK(fw.output_urad[0] == 100000L && fw.output_urad[1] == 50000L);
    drain(&fw, &h);
    host_sends(&fw, BAL_HEARTBEAT, 0, 0, t + 50000UL); /* heartbeats do not feed it */
    run_to(&fw, t + 100000UL, NULL);
    CHECK(!fw.watchdog_tripped && fw.armed);
    drain(&fw, &h);
    CHECK(h.n == 0 || h.msgs[h.n - 1].u.status.flags == 0);
    run_to(&fw, t + 100001UL, NULL);
    CHECK(fw.watchdog_tripped && fw.level_active && !fw.armed);
    drain(&fw, &h);                              /* the trip's STATUS at once */
    CHECK(h.n == 1 && h.msgs[0].type == BAL_STATUS
          && h.msgs[0].u.status.flags == (BAL_STATUS_WATCHDOG_TRIPPED | BAL_STATUS_LEVEL_ACTIVE));
    run_to(&fw, t + 300000UL, NULL);
    CHECK(fw.output_urad[0] == 0 && fw.output_urad[1] == 0);
    host_sends(&fw, BAL_SERVO, 20000L, 0, t + 300000UL);
    run_to(&fw, t + 320000UL, NULL);
    CHECK(!fw.watchdog_tripped && fw.output_urad[0] == 20000L);
}

static void test_level_holds_until_the_next_servo_and_disarms(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    in_session(&fw, &c);
    host_sends(&fw, BAL_SERVO, 100000L, 100000L, 1000);
    run_to(&fw, 60000UL, NULL);
    host_sends(&fw, BAL_LEVEL, 0, 0, 60000UL);
    CHECK(fw.level_active && !fw.armed);
    run_to(&fw, 400000UL, NULL);
    CHECK(fw.output_urad[0] == 0 && !fw.watchdog_tripped);
    CHECK(fw.target_urad[0] == 100000L);       /* the target is kept, level overrides it */
}

static void test_level_is_accepted_outside_a_session(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    bal_fw_boot(&fw, &c, 0, BAL_RESET_POWER_ON);
    host_t h;
    drain(&fw, &h);
    host_sends(&fw, BAL_LEVEL, 0, 0, 1000);
    run_to(&fw, 500000UL, NULL);
    drain(&fw, &h);
    CHECK(fw.level_active && fw.commands_rejected == 0 && h.n == 0);  /* no STATUS outside */
}

static void test_session_ends_after_a_second_of_silence(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    host_t h;
    in_session(&fw, &c);
    host_sends(&fw, 0x03, 0, 0, 500000UL); /* a firmware -> host type: refused, keeps alive */
    CHECK(fw.commands_rejected == 1);
    run_to(&fw, 1500000UL, NULL);
    CHECK(fw.session_open);
    run_to(&fw, 1500001UL, NULL);
    CHECK(!fw.session_open);
    drain(&fw, &h);
    run_to(&fw, 3000000UL, NULL);
    CHECK(fw.tx_len == 0);
}

static void test_foreign_hello_is_answered_counted_and_opens_nothing(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    host_t h;
    uint8_t body[7] = {2, 0x81, 0, 0, 0, 0, 0}, enc[16];
    uint16_t crc = bal_crc16(body, 5);
    size_t n;
    body[5] = (uint8_t)crc;
    body[6] = (uint8_t)(crc >> 8);
    n = bal_cobs_encode(body, 7, enc);
    enc[n++] = 0;
    bal_fw_boot(&fw, &c, 0, BAL_RESET_POWER_ON);
    drain(&fw, &h);
    bal_fw_feed(&fw, enc, n, 1000);
    drain(&fw, &h);
    CHECK(h.n == 1 && h.msgs[0].type == BAL_IDENTIFY);
    CHECK(fw.bad_frames_rx == 1 && !fw.session_open);
    /* the same frame with a payload byte is not a HELLO: dropped, not answered */
    {
        uint8_t body8[8] = {2, 0x81, 0, 0, 1, 0x55, 0, 0};
        crc = bal_crc16(body8, 6);
        body8[6] = (uint8_t)crc;
        body8[7] = (uint8_t)(crc >> 8);
        n = bal_cobs_encode(body8, 8, enc);
        enc[n++] = 0;
        bal_fw_feed(&fw, enc, n, 2000);
        CHECK(fw.tx_len == 0 && fw.bad_frames_rx == 2);
    }
}

static void test_status_period_restarts_on_every_status(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    host_t h;
    in_session(&fw, &c);                       /* STATUS at 0 */
    run_to(&fw, 30000UL, NULL);
    host_sends(&fw, BAL_SERVO, 1000, 0, 30000UL);   /* flag change: STATUS at the next event */
    run_to(&fw, 30001UL, NULL);
    drain(&fw, &h);
    CHECK(count_type(&h, BAL_STATUS) == 1);
    CHECK(fw.next_status_us == 130001UL);
}

static void test_a_full_transmit_queue_drops_whole_frames(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    host_t h;
    uint8_t hellos[9 * 20];
    size_t n = 0;
    int i;
    for (i = 0; i < 20; i++)
        n += frame_of(BAL_HELLO, 0, 0, 0, hellos + n);
    bal_fw_boot(&fw, &c, 0, BAL_RESET_POWER_ON);
    host_init(&sink);
    bal_fw_feed(&fw, hellos, n, 1000);           /* 20 IDENTIFY = 840 bytes in one go */
    drain(&fw, &h);
    CHECK(fw.tx_dropped > 0 && h.dropped[BAL_DROP_COBS] + h.dropped[BAL_DROP_CRC] == 0);
    CHECK(h.n == 1 + (int)(20 - fw.tx_dropped));
    CHECK(fw.seq == 21);                       /* BOOT + 20 IDENTIFY, sent or not */
}

static void test_clock_wrap_is_harmless(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    host_t h;
    uint32_t t0 = 0xFFFFFFFFUL - 50000UL, t;
    int balls;
    uint8_t beams[BAL_FW_BEAM_BYTES];
    ball_beams(beams, 17, 24, 17, 24);
    bal_fw_boot(&fw, &c, t0, BAL_RESET_POWER_ON);
    host_sends(&fw, BAL_HELLO, 0, 0, t0 + 100);
    for (t = t0 + 1000u; t != (uint32_t)(t0 + 201000UL); t += 5000u) {
        run_to(&fw, t, beams);
        host_sends(&fw, BAL_SERVO, 10000, 0, t);
    }
    CHECK(!fw.watchdog_tripped && fw.session_open);
    run_to(&fw, t0 + 400000UL, beams);
    CHECK(fw.watchdog_tripped);
    drain(&fw, &h);
    balls = count_type(&h, BAL_BALL);
    CHECK(balls == 79);                          /* scans 2 .. 80 after boot, across the wrap */
    CHECK(first_of(&h, BAL_BALL)->u.ball.sensor_time_us == 5000);
}

/* ------------------------------------------------------------------ grid */

static void test_grid_rule(void)
{
    bal_fw_config_t c = reference_config();
    uint8_t b[BAL_FW_BEAM_BYTES];
    bal_scan_t s;
    /* centred ball: 8 beams each axis around beam 20, run 17..24 -> +1.25 mm */
    ball_beams(b, 17, 24, 16, 23);
    bal_grid_measure(&c, b, &s);
    CHECK(s.present && s.x_um == 1250 && s.y_um == -1250 && s.beam_count == 16);
    /* edge: run clipped at beam 40 */
    ball_beams(b, 37, 40, 0, 3);
    bal_grid_measure(&c, b, &s);
    CHECK(s.x_um == 46250L && s.y_um == -46250L && s.beam_count == 8);
    /* one axis empty: absent */
    memset(b, 0, sizeof b);
    set_beam(b, 3);
    bal_grid_measure(&c, b, &s);
    CHECK(!s.present && s.beam_count == 0 && s.x_um == 0);
    /* a stray beam does not move the reading; it is counted */
    ball_beams(b, 17, 24, 16, 23);
    set_beam(b, 2);
    bal_grid_measure(&c, b, &s);
    CHECK(s.x_um == 1250 && s.beam_count == 17);
    /* two runs as long: the lower one */
    ball_beams(b, 5, 7, 20, 20);
    set_beam(b, 30);
    set_beam(b, 31);
    set_beam(b, 32);
    bal_grid_measure(&c, b, &s);
    CHECK(s.x_um == (6 - 20) * 2500L && s.y_um == 0);
    /* odd pitch: half to even */
    c.grid_pitch_um = 2501;
    ball_beams(b, 20, 21, 19, 20);           /* +0.5 pitch, -0.5 pitch */
    bal_grid_measure(&c, b, &s);
    CHECK(s.x_um == 1250 && s.y_um == -1250); /* 1250.5 -> 1250, -1250.5 -> -1250 */
    ball_beams(b, 20, 23, 17, 20);           /* +1.5 pitch = 3751.5 -> 3752 */
    bal_grid_measure(&c, b, &s);
    CHECK(s.x_um == 3752 && s.y_um == -3752);
}

/* ------------------------------------------------------------------ fuzz */

static uint32_t rng_state = 0x12345678UL;

static uint32_t rnd(void)
{
    /* xorshift32: seeded, so a failure reproduces */
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

static void test_fuzz_corrupted_input_never_breaks_the_rules(void)
{
    bal_fw_t fw;
    bal_fw_config_t c = reference_config();
    host_t *h = malloc(sizeof *h);
    uint8_t beams[BAL_FW_BEAM_BYTES], buf[600];
    clock_t start = clock();
    long iter, bytes = 0, frames_out = 0, bad_out = 0;
    uint32_t t = 0;
    int ok = 1;
    bal_fw_boot(&fw, &c, 0, BAL_RESET_POWER_ON);
    host_init(h);
    for (iter = 0; iter < 300000L; iter++) {
        size_t n = 0, k;
        int kind = (int)(rnd() % 8);
        if ((iter & 1023) == 0 && (double)(clock() - start) / CLOCKS_PER_SEC > 20.0)
            break;                              /* bounded time even on a slow machine */
        if (kind < 4) {                         /* a valid host frame, maybe corrupted */
            static const uint8_t types[] = {BAL_HELLO, BAL_SERVO, BAL_LEVEL, BAL_HEARTBEAT,
                                            BAL_SERVO, BAL_SERVO, 0x03, 0x7F};
            n = frame_of(types[rnd() % 8], (uint16_t)rnd(), (int32_t)(rnd() % 4000001UL) - 2000000L,
                         (int32_t)(rnd() % 400001UL) - 200000L, buf);
            if (n == 0) {
                buf[0] = 0x42;
                buf[1] = 0;
                n = 2;
            }
            if (kind == 3 && n > 1)
                buf[rnd() % (n - 1)] ^= (uint8_t)(1u << (rnd() % 8));
        } else if (kind < 6) {                  /* garbage */
            n = rnd() % 80;
            for (k = 0; k < n; k++)
                buf[k] = (uint8_t)((rnd() % 5 == 0) ? 0 : rnd());
        } else if (kind == 6) {                 /* an overlong run */
            n = 200 + rnd() % 400;
            for (k = 0; k < n; k++)
                buf[k] = (uint8_t)(rnd() | 1u);
        }
        bal_fw_feed(&fw, buf, n, t);
        bytes += (long)n;
        memset(beams, 0, sizeof beams);
        for (k = 0; k < 4; k++)
            set_beam(beams, rnd() % 82);
        t += rnd() % 30000UL;
        run_to(&fw, t, (rnd() % 10) ? beams : NULL);
        {
            int dsum = 0, j;
            drain(&fw, h);                      /* what it sent, decoded by a host */
            for (j = 1; j < 8; j++)
                dsum += h->dropped[j];
            frames_out += h->n;
            bad_out += dsum;
        }
        /* the rules that must hold whatever came in */
        if (fw.output_urad[0] > 300000L || fw.output_urad[0] < -300000L
            || fw.output_urad[1] > 300000L || fw.output_urad[1] < -300000L
            || fw.tx_len > BAL_FW_TX_CAP || fw.rx.len > BAL_FW_RX_CAP
            || (fw.armed && fw.level_active) || (fw.status_due && !fw.session_open))
            ok = 0;
    }
    CHECK(ok);
    CHECK(bad_out == 0);                        /* everything it sent decodes */
    CHECK(frames_out > 1000 && fw.bad_frames_rx > 1000 && fw.commands_rejected > 100);
    printf("fuzz: %ld rounds, %ld bytes in, %ld frames out, %lu bad frames counted (%.1f s)\n",
           iter, bytes, frames_out, (unsigned long)fw.bad_frames_rx,
           (double)(clock() - start) / CLOCKS_PER_SEC);
    free(h);
}

int main(void)
{
    test_crc_check_value();
    test_cobs_vectors();
    test_valid_vectors_both_ways();
    test_invalid_vectors_are_dropped_for_their_reason();
    test_encoder_refuses_out_of_range_fields();
    test_overlong_run_is_counted_at_its_256th_byte();
    test_boot_sends_delimiter_and_boot_then_stays_quiet();
    test_hello_gives_identify_status_and_balls();
    test_servo_refused_outside_a_session();
    test_servo_is_clamped_and_slew_limited();
    test_servo_reaches_the_next_pwm_frame();
    test_watchdog_levels_after_more_than_100000_us();
    test_level_holds_until_the_next_servo_and_disarms();
    test_level_is_accepted_outside_a_session();
    test_session_ends_after_a_second_of_silence();
    test_foreign_hello_is_answered_counted_and_opens_nothing();
    test_status_period_restarts_on_every_status();
    test_a_full_transmit_queue_drops_whole_frames();
    test_clock_wrap_is_harmless();
    test_grid_rule();
    test_fuzz_corrupted_input_never_breaks_the_rules();
    printf("firmware C core: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
