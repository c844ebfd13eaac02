/* bal_wire.c -- see bal_wire.h.  Little-endian on the wire whatever the host's byte order. */
#include "bal_wire.h"

uint16_t bal_crc16(const uint8_t *p, size_t n)
{
    uint16_t crc = 0xFFFFu;
    while (n--) {
        uint8_t i;
        crc ^= (uint16_t)((uint16_t)(*p++) << 8);
        for (i = 0; i < 8; i++)
            crc = (uint16_t)((crc & 0x8000u) ? ((unsigned)(crc << 1) ^ 0x1021u) : (unsigned)(crc << 1));
    }
    return crc;
}

size_t bal_cobs_encode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    for (i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            code++;
            /* a full block (254 data bytes): close it; open the next only if data follows,
             * so that a final full block gets no trailing code byte */
            if (code == 0xFF) {
                out[code_at] = code;
                code = 1;
                if (i + 1 < n)
                    code_at = o++;
                else
                    return o;
            }
        }
    }
    out[code_at] = code;
    return o;
}

int bal_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t out_max)
{
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i++], k;
        if (code == 0 || i + code - 1 > n)
            return -1; /* a zero byte, or a block that runs past the end */
        for (k = 1; k < code; k++) {
            if (o >= out_max || in[i] == 0)
                return -1;
            out[o++] = in[i++];
        }
        if (code != 0xFF && i < n) { /* the implicit zero between blocks */
            if (o >= out_max)
                return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}

/* ------------------------------------------------------------------ little-endian fields */

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (uint16_t)((uint16_t)p[1] << 8));
}

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* two's complement without implementation-defined conversions */
static int32_t as_i32(uint32_t u)
{
    return (u & 0x80000000UL) ? (int32_t)-(int32_t)(~u) - 1 : (int32_t)u;
}

static int in_range(int32_t v, int32_t bound)
{
    return v >= -bound && v <= bound;
}

int bal_payload_size(uint8_t type)
{
    switch (type) {
    case BAL_BOOT: return 5;
    case BAL_IDENTIFY: return 33;
    case BAL_BALL: return 14;
    case BAL_STATUS: return 9;
    case BAL_HELLO: return 0;
    case BAL_SERVO: return 8;
    case BAL_LEVEL: return 0;
    case BAL_HEARTBEAT: return 0;
    default: return -1;
    }
}

/* ------------------------------------------------------------------ encode */

static int encode_payload(const bal_msg_t *m, uint8_t *p)
{
    switch (m->type) {
    case BAL_BOOT:
        p[0] = m->u.boot.reset_cause;
        put32(p + 1, m->u.boot.firmware_build);
        return 1;
    case BAL_IDENTIFY: {
        const bal_identify_t *d = &m->u.identify;
        if (d->servo_angle_max_urad > (uint32_t)BAL_ANGLE_RANGE_URAD)
            return 0;
        p[0] = d->protocol_version;
        put32(p + 1, d->schema_hash);
        put32(p + 5, d->firmware_build);
        put32(p + 9, d->grid_pitch_um);
        put16(p + 13, d->grid_beams_x);
        put16(p + 15, d->grid_beams_y);
        put32(p + 17, d->servo_angle_max_urad);
        put32(p + 21, d->servo_slew_max_urad_s);
        put32(p + 25, d->watchdog_us);
        put32(p + 29, d->scan_rate_mhz);
        return 1;
    }
    case BAL_BALL: {
        const bal_ball_t *b = &m->u.ball;
        if (!in_range(b->x_um, BAL_POSITION_RANGE_UM) || !in_range(b->y_um, BAL_POSITION_RANGE_UM)
            || (b->flags & (uint8_t)~BAL_BALL_PRESENT))
            return 0;
        put32(p, b->sensor_time_us);
        put32(p + 4, (uint32_t)b->x_um);
        put32(p + 8, (uint32_t)b->y_um);
        p[12] = b->flags;
        p[13] = b->beam_count;
        return 1;
    }
    case BAL_STATUS: {
        const bal_status_t *s = &m->u.status;
        if (s->flags & 0xF8u)
            return 0;
        p[0] = s->flags;
        put32(p + 1, s->bad_frames_rx);
        put32(p + 5, s->commands_rejected);
        return 1;
    }
    case BAL_SERVO:
        if (!in_range(m->u.servo.phi_x_urad, BAL_ANGLE_RANGE_URAD)
            || !in_range(m->u.servo.phi_y_urad, BAL_ANGLE_RANGE_URAD))
            return 0;
        put32(p, (uint32_t)m->u.servo.phi_x_urad);
        put32(p + 4, (uint32_t)m->u.servo.phi_y_urad);
        return 1;
    case BAL_HELLO:
    case BAL_LEVEL:
    case BAL_HEARTBEAT:
        return 1;
    default:
        return 0;
    }
}

size_t bal_encode_raw(const bal_msg_t *m, uint8_t *raw)
{
    int size = bal_payload_size(m->type);
    size_t n;
    uint16_t crc;
    if (size < 0 || !encode_payload(m, raw + BAL_HEADER_BYTES))
        return 0;
    raw[0] = BAL_PROTOCOL_VERSION;
    raw[1] = m->type;
    put16(raw + 2, m->seq);
    raw[4] = (uint8_t)size;
    n = BAL_HEADER_BYTES + (size_t)size;
    crc = bal_crc16(raw, n);
    put16(raw + n, crc);
    return n + BAL_CRC_BYTES;
}

size_t bal_encode_frame(const bal_msg_t *m, uint8_t *out)
{
    uint8_t raw[BAL_V1_MAX_RAW_BYTES];
    size_t n = bal_encode_raw(m, raw), e;
    if (n == 0)
        return 0;
    e = bal_cobs_encode(raw, n, out);
    out[e] = 0;
    return e + 1;
}

/* ------------------------------------------------------------------ decode */

static int decode_payload(const uint8_t *p, bal_msg_t *m)
{
    switch (m->type) {
    case BAL_BOOT:
        m->u.boot.reset_cause = p[0];
        m->u.boot.firmware_build = get32(p + 1);
        return BAL_OK;
    case BAL_IDENTIFY: {
        bal_identify_t *d = &m->u.identify;
        d->protocol_version = p[0];
        d->schema_hash = get32(p + 1);
        d->firmware_build = get32(p + 5);
        d->grid_pitch_um = get32(p + 9);
        d->grid_beams_x = get16(p + 13);
        d->grid_beams_y = get16(p + 15);
        d->servo_angle_max_urad = get32(p + 17);
        d->servo_slew_max_urad_s = get32(p + 21);
        d->watchdog_us = get32(p + 25);
        d->scan_rate_mhz = get32(p + 29);
        return d->servo_angle_max_urad > (uint32_t)BAL_ANGLE_RANGE_URAD ? BAL_DROP_MALFORMED : BAL_OK;
    }
    case BAL_BALL: {
        bal_ball_t *b = &m->u.ball;
        b->sensor_time_us = get32(p);
        b->x_um = as_i32(get32(p + 4));
        b->y_um = as_i32(get32(p + 8));
        b->flags = p[12];
        b->beam_count = p[13];
        if (!in_range(b->x_um, BAL_POSITION_RANGE_UM) || !in_range(b->y_um, BAL_POSITION_RANGE_UM)
            || (b->flags & (uint8_t)~BAL_BALL_PRESENT))
            return BAL_DROP_MALFORMED;
        return BAL_OK;
    }
    case BAL_STATUS: {
        bal_status_t *s = &m->u.status;
        s->flags = p[0];
        s->bad_frames_rx = get32(p + 1);
        s->commands_rejected = get32(p + 5);
        return (s->flags & 0xF8u) ? BAL_DROP_MALFORMED : BAL_OK;
    }
    case BAL_SERVO:
        m->u.servo.phi_x_urad = as_i32(get32(p));
        m->u.servo.phi_y_urad = as_i32(get32(p + 4));
        if (!in_range(m->u.servo.phi_x_urad, BAL_ANGLE_RANGE_URAD)
            || !in_range(m->u.servo.phi_y_urad, BAL_ANGLE_RANGE_URAD))
            return BAL_DROP_MALFORMED;
        return BAL_OK;
    default: /* HELLO, LEVEL, HEARTBEAT */
        return BAL_OK;
    }
}

int bal_decode_raw(const uint8_t *raw, size_t n, bal_msg_t *m)
{
    int size;
    if (n < BAL_MIN_RAW_BYTES)
        return BAL_DROP_LENGTH;
    if (bal_crc16(raw, n - BAL_CRC_BYTES) != get16(raw + n - BAL_CRC_BYTES))
        return BAL_DROP_CRC;
    if (raw[0] != BAL_PROTOCOL_VERSION)
        return BAL_DROP_VERSION;
    size = bal_payload_size(raw[1]);
    if (size < 0)
        return BAL_DROP_UNKNOWN_TYPE;
    if (raw[4] != (uint8_t)size || n - BAL_MIN_RAW_BYTES != (size_t)size)
        return BAL_DROP_LENGTH;
    m->type = raw[1];
    m->seq = get16(raw + 2);
    return decode_payload(raw + BAL_HEADER_BYTES, m);
}

/* ------------------------------------------------------------------ receiver */

void bal_rx_init(bal_rx_t *rx, uint8_t *buf, uint16_t cap)
{
    rx->buf = buf;
    rx->cap = cap;
    rx->len = 0;
    rx->run = 0;
    rx->raw_len = 0;
}

int bal_rx_push(bal_rx_t *rx, uint8_t byte, bal_msg_t *m)
{
    if (byte != 0) {
        if (rx->run <= BAL_MAX_ENCODED_BYTES) {
            rx->run++;
            if (rx->len < rx->cap)
                rx->buf[rx->len++] = byte;
            /* the 256th byte: longer than any frame can be, counted now, skipped to 0x00 */
            if (rx->run > BAL_MAX_ENCODED_BYTES)
                return BAL_DROP_OVERSIZE;
        }
        return BAL_RX_PENDING;
    } else {
        uint16_t run = rx->run, len = rx->len;
        int n;
        rx->run = 0;
        rx->len = 0;
        rx->raw_len = 0;
        if (run == 0)
            return BAL_RX_EMPTY;
        if (run > BAL_MAX_ENCODED_BYTES)
            return BAL_RX_PENDING; /* the end of an overlong run, already counted */
        if (run > len)
            return BAL_DROP_OVERSIZE; /* did not fit this receiver's buffer */
        n = bal_cobs_decode(rx->buf, len, rx->buf, rx->cap);
        if (n < 0)
            return BAL_DROP_COBS;
        rx->raw_len = (uint16_t)n;
        return bal_decode_raw(rx->buf, (size_t)n, m);
    }
}
