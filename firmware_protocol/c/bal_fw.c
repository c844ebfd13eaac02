/* bal_fw.c -- see bal_fw.h.  Each rule cites the section of ../PROTOCOL.md it implements;
 * balancer_daemon/sim/firmware.py is the same behaviour in Python, and a test checks that the
 * two send the same bytes for the same input. */
#include "bal_fw.h"

#include <string.h>

#define LEVEL_FLAGS_NONE 0xFFu

/* a - b > limit on the wrapping clock; an a before b (a tick older than the last frame) has
 * not elapsed anything */
static int elapsed_more_than(uint32_t a, uint32_t b, uint32_t limit)
{
    uint32_t d = a - b;
    return d > limit && d < 0x80000000UL;
}

/* a is at or after b on the wrapping clock */
static int reached(uint32_t a, uint32_t b)
{
    return (uint32_t)(a - b) < 0x80000000UL;
}

uint8_t bal_fw_flags(const bal_fw_t *fw)
{
    return (uint8_t)((fw->watchdog_tripped ? BAL_STATUS_WATCHDOG_TRIPPED : 0u)
                     | (fw->servo_fault ? BAL_STATUS_SERVO_FAULT : 0u)
                     | (fw->level_active ? BAL_STATUS_LEVEL_ACTIVE : 0u));
}

size_t bal_fw_sizeof(void)
{
    return sizeof(bal_fw_t);
}

size_t bal_fw_config_sizeof(void)
{
    return sizeof(bal_fw_config_t);
}

size_t bal_fw_state_sizeof(void)
{
    return sizeof(bal_fw_state_t);
}

void bal_fw_state(const bal_fw_t *fw, bal_fw_state_t *out)
{
    out->bad_frames_rx = fw->bad_frames_rx;
    out->commands_rejected = fw->commands_rejected;
    out->tx_dropped = fw->tx_dropped;
    out->next_scan_us = fw->next_scan_us;
    out->next_status_us = fw->next_status_us;
    out->target_urad[0] = fw->target_urad[0];
    out->target_urad[1] = fw->target_urad[1];
    out->output_urad[0] = fw->output_urad[0];
    out->output_urad[1] = fw->output_urad[1];
    out->seq = fw->seq;
    out->session_open = fw->session_open;
    out->armed = fw->armed;
    out->watchdog_tripped = fw->watchdog_tripped;
    out->level_active = fw->level_active;
    out->servo_fault = fw->servo_fault;
    out->status_due = fw->status_due;
}

/* ------------------------------------------------------------------ sending */

static void tx_put(bal_fw_t *fw, const uint8_t *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        uint16_t at = (uint16_t)((fw->tx_head + fw->tx_len) % BAL_FW_TX_CAP);
        fw->tx[at] = p[i];
        fw->tx_len++;
    }
}

/* Queue one frame whole, or drop it whole; seq advances either way (7.7, 3). */
static void send(bal_fw_t *fw, bal_msg_t *m)
{
    uint8_t frame[BAL_V1_MAX_WIRE_BYTES];
    size_t n;
    m->seq = fw->seq;
    fw->seq = (uint16_t)(fw->seq + 1u);
    n = bal_encode_frame(m, frame);
    if (n == 0 || n > (size_t)(BAL_FW_TX_CAP - fw->tx_len)) {
        fw->tx_dropped++;
        return;
    }
    tx_put(fw, frame, n);
}

size_t bal_fw_tx_take(bal_fw_t *fw, uint8_t *out, size_t max)
{
    size_t n = 0;
    while (n < max && fw->tx_len) {
        out[n++] = fw->tx[fw->tx_head];
        fw->tx_head = (uint16_t)((fw->tx_head + 1u) % BAL_FW_TX_CAP);
        fw->tx_len--;
    }
    return n;
}

static void send_identify(bal_fw_t *fw)
{
    bal_msg_t m;
    bal_identify_t *d = &m.u.identify;
    m.type = BAL_IDENTIFY;
    d->protocol_version = BAL_PROTOCOL_VERSION;
    d->schema_hash = BAL_SCHEMA_HASH;
    d->firmware_build = fw->cfg.firmware_build;
    d->grid_pitch_um = fw->cfg.grid_pitch_um;
    d->grid_beams_x = fw->cfg.grid_beams_x;
    d->grid_beams_y = fw->cfg.grid_beams_y;
    d->servo_angle_max_urad = fw->cfg.servo_angle_max_urad;
    d->servo_slew_max_urad_s = fw->cfg.servo_slew_max_urad_s;
    d->watchdog_us = fw->cfg.watchdog_us;
    d->scan_rate_mhz = fw->cfg.scan_rate_mhz;
    send(fw, &m);
}

static void send_status(bal_fw_t *fw, uint32_t now_us)
{
    bal_msg_t m;
    uint8_t flags = bal_fw_flags(fw);
    fw->last_flags = flags;
    /* every STATUS restarts the period (7.2) */
    fw->next_status_us = now_us + BAL_FW_STATUS_PERIOD_US;
    m.type = BAL_STATUS;
    m.u.status.flags = flags;
    m.u.status.bad_frames_rx = fw->bad_frames_rx;
    m.u.status.commands_rejected = fw->commands_rejected;
    send(fw, &m);
}

static void send_ball(bal_fw_t *fw, const bal_scan_t *s)
{
    bal_msg_t m;
    m.type = BAL_BALL;
    /* the latch time of the scan described, on the clock since boot (9) */
    m.u.ball.sensor_time_us = s->t_us - fw->boot_us;
    m.u.ball.x_um = s->present ? s->x_um : 0;
    m.u.ball.y_um = s->present ? s->y_um : 0;
    m.u.ball.flags = s->present ? BAL_BALL_PRESENT : 0u;
    m.u.ball.beam_count = s->present ? s->beam_count : 0u;
    send(fw, &m);
}

/* ------------------------------------------------------------------ servo outputs */

static int32_t clamp32(int32_t v, int32_t lim)
{
    return v > lim ? lim : (v < -lim ? -lim : v);
}

/* Move the outputs toward the goal (level while level_active) at most slew * elapsed (7.4). */
static void update_output(bal_fw_t *fw, uint32_t now_us)
{
    uint32_t dt = now_us - fw->last_output_us;
    int32_t goal[2];
    uint32_t step;
    uint8_t i;
    if (dt == 0 || dt >= 0x80000000UL)
        return; /* no time has passed (or it went back) */
    fw->last_output_us = now_us;
    goal[0] = fw->level_active ? 0 : fw->target_urad[0];
    goal[1] = fw->level_active ? 0 : fw->target_urad[1];
    if (goal[0] == fw->output_urad[0] && goal[1] == fw->output_urad[1]) {
        fw->slew_rem_uurad = 0;
        return;
    }
    {
        /* step = slew [urad/s] * dt [us] / 1e6, the remainder carried to the next update so
         * that frequent small updates lose nothing; saturated, as an output never moves more
         * than 2 * BAL_ANGLE_RANGE_URAD */
        uint64_t s = (uint64_t)fw->cfg.servo_slew_max_urad_s * dt + fw->slew_rem_uurad;
        uint64_t q = s / 1000000UL;
        fw->slew_rem_uurad = (uint32_t)(s - q * 1000000UL);
        step = q > 4000000UL ? 4000000UL : (uint32_t)q;
    }
    for (i = 0; i < 2; i++) {
        int32_t d = goal[i] - fw->output_urad[i];
        fw->output_urad[i] += clamp32(d, (int32_t)step);
    }
}

/* ------------------------------------------------------------------ boot */

void bal_fw_boot(bal_fw_t *fw, const bal_fw_config_t *cfg, uint32_t now_us, uint8_t reset_cause)
{
    static const uint8_t delimiter = 0;
    bal_msg_t m;
    memset(fw, 0, sizeof *fw);
    fw->cfg = *cfg;
    if (fw->cfg.servo_angle_max_urad > (uint32_t)BAL_ANGLE_RANGE_URAD)
        fw->cfg.servo_angle_max_urad = (uint32_t)BAL_ANGLE_RANGE_URAD;
    if (fw->cfg.latency_scans > BAL_FW_MAX_LATENCY_SCANS)
        fw->cfg.latency_scans = BAL_FW_MAX_LATENCY_SCANS;
    if (fw->cfg.scan_period_us == 0)
        fw->cfg.scan_period_us = 1;
    if (fw->cfg.pwm_period_us <= BAL_FW_PWM_LEAD_US)
        fw->cfg.pwm_period_us = BAL_FW_DEFAULT_PWM_PERIOD_US;
    bal_rx_init(&fw->rx, fw->rx_buf, BAL_FW_RX_CAP);
    fw->level_active = 1; /* the boot pose is level (7.1) */
    fw->last_flags = LEVEL_FLAGS_NONE;
    fw->boot_us = now_us;
    fw->last_output_us = now_us;
    fw->next_scan_us = now_us + fw->cfg.scan_period_us;
    /* PWM frames begin at k * period after the reset (the timer restarts with the MCU) */
    fw->next_pwm_us = now_us + fw->cfg.pwm_period_us - BAL_FW_PWM_LEAD_US;
    tx_put(fw, &delimiter, 1); /* ends whatever partial frame the host holds */
    m.type = BAL_BOOT;
    m.u.boot.reset_cause = reset_cause;
    m.u.boot.firmware_build = cfg->firmware_build;
    send(fw, &m);
}

void bal_fw_set_servo_fault(bal_fw_t *fw)
{
    fw->servo_fault = 1;
}

/* ------------------------------------------------------------------ host -> firmware */

static void on_servo(bal_fw_t *fw, const bal_servo_t *s, uint32_t now_us)
{
    int32_t lim = (int32_t)fw->cfg.servo_angle_max_urad;
    if (!fw->session_open) {
        fw->commands_rejected++; /* refused: nothing changes, the watchdog is not fed (7.4) */
        return;
    }
    update_output(fw, now_us); /* the outputs so far moved toward the old target */
    fw->target_urad[0] = clamp32(s->phi_x_urad, lim);
    fw->target_urad[1] = clamp32(s->phi_y_urad, lim);
    fw->last_servo_us = now_us;
    fw->armed = 1;
    fw->level_active = 0;
    fw->watchdog_tripped = 0;
    /* from here the outputs move toward the new target; the servo reads them at the next
     * PWM event (bal_fw_tick) */
}

static void on_message(bal_fw_t *fw, const bal_msg_t *m, uint32_t now_us)
{
    /* any valid frame keeps the session alive, refused ones included (7.2) */
    fw->last_host_frame_us = now_us;
    switch (m->type) {
    case BAL_HELLO:
        send_identify(fw);
        fw->session_open = 1; /* the scan grid runs on from boot (7.3) */
        fw->status_due = 1;   /* a STATUS right after IDENTIFY */
        fw->next_status_us = now_us;
        break;
    case BAL_SERVO:
        on_servo(fw, &m->u.servo, now_us);
        break;
    case BAL_LEVEL:
        update_output(fw, now_us);
        fw->level_active = 1;
        fw->armed = 0; /* LEVEL disarms the watchdog (7.6) */
        break;
    case BAL_HEARTBEAT:
        break; /* the session only, never the watchdog (7.5) */
    default:
        fw->commands_rejected++; /* a firmware -> host type (7.5) */
        break;
    }
}

/* A HELLO of another version: exactly 7 raw bytes, type 0x81, length 0, CRC right (2.4). */
static int is_foreign_hello(const bal_rx_t *rx)
{
    return rx->raw_len == BAL_MIN_RAW_BYTES && rx->buf[1] == BAL_HELLO && rx->buf[4] == 0;
}

void bal_fw_feed(bal_fw_t *fw, const uint8_t *data, size_t n, uint32_t now_us)
{
    size_t i;
    for (i = 0; i < n; i++) {
        bal_msg_t m;
        int r = bal_rx_push(&fw->rx, data[i], &m);
        if (r == BAL_OK) {
            on_message(fw, &m, now_us);
        } else if (r > 0) {
            fw->bad_frames_rx++; /* dropped, never acted on (7.8) ... */
            if (r == BAL_DROP_VERSION && is_foreign_hello(&fw->rx))
                send_identify(fw); /* ... but a foreign HELLO is answered (7.3) */
        }
    }
}

/* ------------------------------------------------------------------ time */

static void check_timers(bal_fw_t *fw, uint32_t now_us)
{
    if (fw->armed && elapsed_more_than(now_us, fw->last_servo_us, fw->cfg.watchdog_us)) {
        update_output(fw, now_us);
        fw->watchdog_tripped = 1; /* level by itself, report, disarm (7.6) */
        fw->level_active = 1;
        fw->armed = 0;
    }
    if (fw->session_open
        && elapsed_more_than(now_us, fw->last_host_frame_us, BAL_FW_SESSION_TIMEOUT_US)) {
        fw->session_open = 0; /* quiet again, as after boot (7.2) */
        fw->status_due = 0;
    }
    if (fw->session_open && bal_fw_flags(fw) != fw->last_flags) {
        fw->status_due = 1; /* at once on a flag change */
        fw->next_status_us = now_us;
    }
}

static void scan(bal_fw_t *fw, uint32_t now_us, const uint8_t *beams)
{
    bal_scan_t s;
    uint8_t i;
    /* the scan grid: k * period after boot; a late tick resynchronises rather than bursts */
    fw->next_scan_us += fw->cfg.scan_period_us;
    if (reached(now_us, fw->next_scan_us))
        fw->next_scan_us = now_us + fw->cfg.scan_period_us;
    if (beams) {
        bal_grid_measure(&fw->cfg, beams, &s);
    } else {
        memset(&s, 0, sizeof s);
        s.valid = 0;
    }
    s.t_us = now_us;
    fw->pipe[fw->pipe_len++] = s;
    while (fw->pipe_len > fw->cfg.latency_scans) {
        bal_scan_t out = fw->pipe[0];
        for (i = 1; i < fw->pipe_len; i++)
            fw->pipe[i - 1] = fw->pipe[i];
        fw->pipe_len--;
        if (out.valid && fw->session_open)
            send_ball(fw, &out); /* a lost scan sends nothing */
    }
}

int bal_fw_scan_due(const bal_fw_t *fw, uint32_t now_us)
{
    return reached(now_us, fw->next_scan_us);
}

uint32_t bal_fw_next_event_us(const bal_fw_t *fw)
{
    uint32_t next = fw->next_scan_us;
    if (!reached(fw->next_pwm_us, next))
        next = fw->next_pwm_us;
    if (fw->status_due && !reached(fw->next_status_us, next))
        next = fw->next_status_us;
    return next;
}

/* The PWM event: the output just computed is the next frame's pulse; a late tick
 * resynchronises, as a scan does. */
static void pwm_event(bal_fw_t *fw, uint32_t now_us)
{
    fw->next_pwm_us += fw->cfg.pwm_period_us;
    if (reached(now_us, fw->next_pwm_us))
        fw->next_pwm_us = now_us + fw->cfg.pwm_period_us;
}

void bal_fw_tick(bal_fw_t *fw, uint32_t now_us, const uint8_t *beams)
{
    /* the order of 7.0: outputs, watchdog, session, flag change, BALL, STATUS */
    update_output(fw, now_us);
    if (reached(now_us, fw->next_pwm_us))
        pwm_event(fw, now_us);
    check_timers(fw, now_us);
    if (reached(now_us, fw->next_scan_us))
        scan(fw, now_us, beams);
    if (fw->status_due && reached(now_us, fw->next_status_us))
        send_status(fw, now_us);
}

/* ------------------------------------------------------------------ the IR grid */

static int beam(const uint8_t *bits, uint16_t i)
{
    return (bits[i >> 3] >> (i & 7u)) & 1u;
}

/* Longest run of shadowed beams among beams first .. first + n - 1 (the lowest if two are as
 * long): its ends, relative to the axis; returns the number of shadowed beams on the axis. */
static uint16_t axis_run(const uint8_t *bits, uint16_t first, uint16_t n, int16_t *lo, int16_t *hi)
{
    uint16_t i, count = 0, best = 0, run = 0;
    for (i = 0; i < n; i++) {
        if (beam(bits, (uint16_t)(first + i))) {
            count++;
            run++;
            if (run > best) {
                best = run;
                *hi = (int16_t)i;
                *lo = (int16_t)(i + 1u - run);
            }
        } else {
            run = 0;
        }
    }
    return count;
}

/* (i_lo + i_hi - 2K) * pitch / 2, rounded half to even, within the wire's range (6.3.1) */
static int32_t run_middle_um(int16_t lo, int16_t hi, uint16_t n, uint32_t pitch_um)
{
    int32_t s = (int32_t)lo + hi - (int32_t)(n - 1u);
    int32_t twice = s * (int32_t)pitch_um, half;
    if (twice % 2 == 0) {
        half = twice / 2;
    } else {
        half = (twice - 1) / 2; /* exact: twice - 1 is even */
        if (half % 2 != 0)
            half += 1;      /* of half and half + 1, the even one */
    }
    return clamp32(half, BAL_POSITION_RANGE_UM);
}

void bal_grid_measure(const bal_fw_config_t *cfg, const uint8_t *beams, bal_scan_t *out)
{
    int16_t xlo = 0, xhi = 0, ylo = 0, yhi = 0;
    uint16_t nx = cfg->grid_beams_x, ny = cfg->grid_beams_y, cx, cy, total;
    if (nx > BAL_FW_MAX_BEAMS_PER_AXIS)
        nx = BAL_FW_MAX_BEAMS_PER_AXIS;
    if (ny > BAL_FW_MAX_BEAMS_PER_AXIS)
        ny = BAL_FW_MAX_BEAMS_PER_AXIS;
    cx = axis_run(beams, 0, nx, &xlo, &xhi);
    cy = axis_run(beams, nx, ny, &ylo, &yhi);
    out->valid = 1;
    out->present = (uint8_t)(cx && cy);
    if (!out->present) {
        out->x_um = out->y_um = 0;
        out->beam_count = 0;
        return;
    }
    out->x_um = run_middle_um(xlo, xhi, nx, cfg->grid_pitch_um);
    out->y_um = run_middle_um(ylo, yhi, ny, cfg->grid_pitch_um);
    total = (uint16_t)(cx + cy);
    out->beam_count = (uint8_t)(total > 255u ? 255u : total);
}
