/*
 * bal_wire.h -- the balancer wire protocol, version 1 (see ../PROTOCOL.md): CRC-16, COBS,
 * every message's encode/decode and a byte-at-a-time frame receiver.
 *
 * Portable C99: no allocation, no floating point, no hardware; the same file builds on the
 * host (tests, ctypes) and on an 8-bit AVR (where int is 16 bits: every constant that can
 * exceed 32767 carries an L suffix and every shift is done on a widened type).
 * All quantities are the wire's integer counts (um, urad, us, mHz), named with that unit.
 */
#ifndef BAL_WIRE_H
#define BAL_WIRE_H

#include <stddef.h>
#include <stdint.h>

#define BAL_PROTOCOL_VERSION 1u
#define BAL_SCHEMA_HASH 0x1C8E8F3CUL
#define BAL_HEADER_BYTES 5u
#define BAL_CRC_BYTES 2u
#define BAL_MIN_RAW_BYTES (BAL_HEADER_BYTES + BAL_CRC_BYTES)
/* Largest raw frame of any protocol version, and its COBS encoding (delimiter excluded). */
#define BAL_MAX_RAW_BYTES 254u
#define BAL_MAX_ENCODED_BYTES 255u
/* Largest version-1 frame (IDENTIFY): raw, encoded, and on the wire with its delimiter. */
#define BAL_V1_MAX_RAW_BYTES 40u
#define BAL_V1_MAX_ENCODED_BYTES 41u
#define BAL_V1_MAX_WIRE_BYTES 42u

#define BAL_ANGLE_RANGE_URAD 1570796L   /* |SERVO angle| and IDENTIFY's angle limit */
#define BAL_POSITION_RANGE_UM 1000000L  /* |BALL x|, |BALL y| */

enum bal_type {
    BAL_BOOT = 0x01,
    BAL_IDENTIFY = 0x02,
    BAL_BALL = 0x03,
    BAL_STATUS = 0x04,
    BAL_HELLO = 0x81,
    BAL_SERVO = 0x82,
    BAL_LEVEL = 0x83,
    BAL_HEARTBEAT = 0x84
};

/* Flag bits. */
#define BAL_BALL_PRESENT 0x01u
#define BAL_STATUS_WATCHDOG_TRIPPED 0x01u
#define BAL_STATUS_SERVO_FAULT 0x02u
#define BAL_STATUS_LEVEL_ACTIVE 0x04u

/* Why a frame was dropped: the checks of PROTOCOL.md 2.4, in their order (0 = accepted). */
enum bal_drop {
    BAL_OK = 0,
    BAL_DROP_OVERSIZE,
    BAL_DROP_COBS,
    BAL_DROP_LENGTH,
    BAL_DROP_CRC,
    BAL_DROP_VERSION,
    BAL_DROP_UNKNOWN_TYPE,
    BAL_DROP_MALFORMED
};

typedef struct {
    uint8_t reset_cause;
    uint32_t firmware_build;
} bal_boot_t;

typedef struct {
    uint8_t protocol_version;
    uint32_t schema_hash;
    uint32_t firmware_build;
    uint32_t grid_pitch_um;
    uint16_t grid_beams_x;
    uint16_t grid_beams_y;
    uint32_t servo_angle_max_urad;
    uint32_t servo_slew_max_urad_s;
    uint32_t watchdog_us;
    uint32_t scan_rate_mhz;
} bal_identify_t;

typedef struct {
    uint32_t sensor_time_us;
    int32_t x_um;
    int32_t y_um;
    uint8_t flags;
    uint8_t beam_count;
} bal_ball_t;

typedef struct {
    uint8_t flags;
    uint32_t bad_frames_rx;
    uint32_t commands_rejected;
} bal_status_t;

typedef struct {
    int32_t phi_x_urad;
    int32_t phi_y_urad;
} bal_servo_t;

typedef struct {
    uint8_t type;  /* enum bal_type */
    uint16_t seq;
    union {
        bal_boot_t boot;
        bal_identify_t identify;
        bal_ball_t ball;
        bal_status_t status;
        bal_servo_t servo;  /* HELLO, LEVEL, HEARTBEAT: no payload */
    } u;
} bal_msg_t;

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0): "123456789" -> 0x29B1. */
uint16_t bal_crc16(const uint8_t *p, size_t n);

/* COBS-encode n bytes into out (room for n + 1 + n / 254 bytes); returns the encoded length.
 * A final full 254-byte block gets no trailing code byte (PROTOCOL.md 2.3). */
size_t bal_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);

/* COBS-decode one frame (delimiter excluded); returns the decoded length, or -1 when the input
 * is not valid COBS or does not fit out_max.  out may be in (decoding in place is safe). */
int bal_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t out_max);

/* Payload size of a known type, or -1 for an unassigned id. */
int bal_payload_size(uint8_t type);

/* Header, payload and CRC of m into raw (>= BAL_V1_MAX_RAW_BYTES); returns the length, or 0
 * when m's type is unknown or a field is outside its valid range (nothing invalid is sent). */
size_t bal_encode_raw(const bal_msg_t *m, uint8_t *raw);

/* A whole wire frame, COBS and 0x00 delimiter, into out (>= BAL_V1_MAX_WIRE_BYTES); returns
 * its length, or 0 as bal_encode_raw does. */
size_t bal_encode_frame(const bal_msg_t *m, uint8_t *out);

/* Checks 3-8 of PROTOCOL.md 2.4 on a raw (COBS-decoded) frame; fills m and returns BAL_OK, or
 * returns the reason of the drop. */
int bal_decode_raw(const uint8_t *raw, size_t n, bal_msg_t *m);

/* Byte-at-a-time receiver with a caller-given buffer of cap bytes (>= BAL_V1_MAX_ENCODED_BYTES
 * for a firmware, BAL_MAX_ENCODED_BYTES for a host-equivalent decoder). */
typedef struct {
    uint8_t *buf;
    uint16_t cap;
    uint16_t len;      /* bytes stored of the current frame */
    uint16_t run;      /* bytes seen of the current frame, saturating above 256 */
    uint16_t raw_len;  /* after a complete frame: its decoded length (0 if COBS failed) */
} bal_rx_t;

/* bal_rx_push results besides BAL_OK and enum bal_drop's reasons: */
#define BAL_RX_PENDING (-1)  /* nothing complete yet */
#define BAL_RX_EMPTY (-2)    /* a zero-length frame (0x00 0x00): not an error */

void bal_rx_init(bal_rx_t *rx, uint8_t *buf, uint16_t cap);

/* Feed one byte.  Returns BAL_RX_PENDING, BAL_RX_EMPTY, BAL_OK (m filled) or a drop reason
 * (counted once per frame; an overlong run when its 256th byte arrives, or at its delimiter if
 * the buffer is smaller and it ends sooner).  After a result >= 0 other than OVERSIZE/COBS,
 * rx->buf[0 .. rx->raw_len) holds the raw frame. */
int bal_rx_push(bal_rx_t *rx, uint8_t byte, bal_msg_t *m);

#endif
