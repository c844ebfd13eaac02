/*
 * bal_fw.h -- the firmware side of the balancer protocol (../PROTOCOL.md section 7) as a pure
 * state machine: no hardware, no clock of its own, no allocation, no floating point.
 *
 * The hardware layer (or a test, or Python through ctypes) owns time and I/O:
 *
 *   bal_fw_boot(fw, &cfg, now_us, cause);        at reset: level outputs, queue 0x00 + BOOT
 *   bal_fw_feed(fw, bytes, n, now_us);           bytes from the host
 *   bal_fw_tick(fw, now_us, beams);              at every instant bal_fw_next_event_us() names
 *                                                (and whenever convenient in between): moves the
 *                                                outputs, runs the timers, scans if a scan is due
 *                                                (one event is BAL_FW_PWM_LEAD_US before each PWM
 *                                                frame: the output then is that frame's pulse)
 *   bal_fw_tx_take(fw, out, max);                bytes to send to the host
 *   fw->output_urad[0..1]                        servo angles to apply (urad from level)
 *
 * All times are the firmware clock: a uint32_t count of microseconds that wraps (PROTOCOL.md
 * 7.0); every comparison is done modulo 2^32, so the wrap every 71.6 min is harmless.
 */
#ifndef BAL_FW_H
#define BAL_FW_H

#include "bal_wire.h"

/* Receive buffer: any valid version-1 frame fits (PROTOCOL.md 2.3 asks for >= 41). */
#ifndef BAL_FW_RX_CAP
#define BAL_FW_RX_CAP 48u
#endif
/* Transmit queue: a few frames (IDENTIFY 42 + STATUS 18 + BALL 23 per event at most, unless a
 * host floods HELLO); a frame that does not fit is dropped whole (PROTOCOL.md 7.7). */
#ifndef BAL_FW_TX_CAP
#define BAL_FW_TX_CAP 256u
#endif
/* Beams per axis, at most; the bitmap of one scan holds both axes. */
#define BAL_FW_MAX_BEAMS_PER_AXIS 64u
#define BAL_FW_BEAM_BYTES ((2u * BAL_FW_MAX_BEAMS_PER_AXIS + 7u) / 8u)
/* Scans the firmware may hold back before reporting (a sensor pipeline). */
#define BAL_FW_MAX_LATENCY_SCANS 4u

#define BAL_FW_STATUS_PERIOD_US 100000UL
/* A PWM frame takes the pulse width written before its edge (a double-buffered compare
 * register): the core's PWM event is this long before each edge, so the pulse the servo reads
 * is the slew-limited output of that instant (sim/firmware.py PWM_LEAD_US). */
#define BAL_FW_PWM_LEAD_US 1u
/* Used when the config's pwm_period_us is not above the lead: a hobby servo's 50 Hz. */
#define BAL_FW_DEFAULT_PWM_PERIOD_US 20000UL
#define BAL_FW_SESSION_TIMEOUT_US 1000000UL

/* Reset causes of BOOT (PROTOCOL.md 6.1). */
enum bal_reset_cause {
    BAL_RESET_UNKNOWN = 0,
    BAL_RESET_POWER_ON = 1,
    BAL_RESET_EXTERNAL_PIN = 2,
    BAL_RESET_BROWN_OUT = 3,
    BAL_RESET_HARDWARE_WATCHDOG = 4,
    BAL_RESET_SOFTWARE = 5
};

typedef struct {
    uint32_t firmware_build;
    uint32_t grid_pitch_um;
    uint32_t servo_angle_max_urad;   /* commands are clamped to +- this (<= BAL_ANGLE_RANGE_URAD) */
    uint32_t servo_slew_max_urad_s;  /* outputs move at most this fast */
    uint32_t watchdog_us;            /* command watchdog, 100 000 by the spec's default */
    uint32_t scan_period_us;         /* whole us between scans (5 000 at 200 Hz) */
    uint32_t scan_rate_mhz;          /* what IDENTIFY reports: 1e9 / scan_period_us */
    uint32_t pwm_period_us;          /* servo PWM frame, whole us (20 000 at 50 Hz); frames at k * it */
    uint16_t grid_beams_x;           /* odd, <= BAL_FW_MAX_BEAMS_PER_AXIS */
    uint16_t grid_beams_y;
    uint8_t latency_scans;           /* report scan k - latency at scan k (<= BAL_FW_MAX_LATENCY_SCANS) */
} bal_fw_config_t;

/* One scan's result, as measured from the beam states (PROTOCOL.md 6.3.1). */
typedef struct {
    uint32_t t_us;      /* when the beams were latched */
    int32_t x_um;
    int32_t y_um;
    uint8_t present;
    uint8_t beam_count;
    uint8_t valid;      /* 0: the scan was lost, nothing is reported for it */
} bal_scan_t;

typedef struct {
    bal_fw_config_t cfg;
    /* link */
    bal_rx_t rx;
    uint8_t rx_buf[BAL_FW_RX_CAP];
    uint8_t tx[BAL_FW_TX_CAP];
    uint16_t tx_head;        /* index of the oldest queued byte */
    uint16_t tx_len;         /* bytes queued */
    uint32_t tx_dropped;     /* frames that did not fit (not on the wire: seq shows them) */
    uint16_t seq;
    uint32_t bad_frames_rx;
    uint32_t commands_rejected;
    /* session */
    uint8_t session_open;
    uint32_t last_host_frame_us;
    /* commands and watchdog */
    uint8_t armed;           /* a SERVO was accepted and the watchdog watches */
    uint32_t last_servo_us;
    uint8_t watchdog_tripped;
    uint8_t level_active;
    uint8_t servo_fault;
    int32_t target_urad[2];  /* clamped command */
    int32_t output_urad[2];  /* slew-limited output */
    uint32_t last_output_us;
    uint32_t slew_rem_uurad; /* slew step remainder, 1e-6 urad */
    /* timers */
    uint32_t boot_us;
    uint32_t next_scan_us;
    uint32_t next_pwm_us;    /* the next PWM event: BAL_FW_PWM_LEAD_US before a frame edge */
    uint8_t status_due;      /* a STATUS is scheduled at next_status_us (only in a session) */
    uint32_t next_status_us;
    uint8_t last_flags;      /* flags of the last STATUS sent; 0xFF before the first */
    /* the scan pipeline: oldest first */
    bal_scan_t pipe[BAL_FW_MAX_LATENCY_SCANS + 1];
    uint8_t pipe_len;
} bal_fw_t;

/* Reset: everything forgotten, outputs level, 0x00 and BOOT (seq 0) queued. */
void bal_fw_boot(bal_fw_t *fw, const bal_fw_config_t *cfg, uint32_t now_us, uint8_t reset_cause);

/* Bytes from the host arrived at now_us (tick up to now_us first). */
void bal_fw_feed(bal_fw_t *fw, const uint8_t *data, size_t n, uint32_t now_us);

/* One step of the firmware at now_us: move the outputs, run the watchdog and session timers,
 * note a flag change, and, when due, take the scan (beams: the bitmap of bal_grid_measure, or
 * NULL when the scan was lost) and send STATUS.  Call it at every bal_fw_next_event_us(). */
void bal_fw_tick(bal_fw_t *fw, uint32_t now_us, const uint8_t *beams);

/* 1 when a scan is due at now_us (read the beams, then tick). */
int bal_fw_scan_due(const bal_fw_t *fw, uint32_t now_us);

/* The next instant at which the firmware must tick: the next scan, PWM event or due STATUS. */
uint32_t bal_fw_next_event_us(const bal_fw_t *fw);

/* Take up to max queued bytes for the host; returns how many. */
size_t bal_fw_tx_take(bal_fw_t *fw, uint8_t *out, size_t max);

/* The hardware layer found a servo-side fault: latched until reset (PROTOCOL.md 6.4). */
void bal_fw_set_servo_fault(bal_fw_t *fw);

/* The STATUS flags now. */
uint8_t bal_fw_flags(const bal_fw_t *fw);

/* The IR grid's position rule (PROTOCOL.md 6.3.1) on a beam bitmap: bit i (byte i / 8, bit
 * i % 8) is beam i; x beams are 0 .. beams_x - 1 from -x to +x, y beams follow them. */
void bal_grid_measure(const bal_fw_config_t *cfg, const uint8_t *beams, bal_scan_t *out);

/* For callers that hold bal_fw_t opaquely (Python through ctypes): its size, the size of
 * bal_fw_config_t (to check a mirrored layout), and a flat copy of the state worth showing. */
typedef struct {
    uint32_t bad_frames_rx;
    uint32_t commands_rejected;
    uint32_t tx_dropped;
    uint32_t next_scan_us;
    uint32_t next_status_us;
    int32_t target_urad[2];
    int32_t output_urad[2];
    uint16_t seq;
    uint8_t session_open;
    uint8_t armed;
    uint8_t watchdog_tripped;
    uint8_t level_active;
    uint8_t servo_fault;
    uint8_t status_due;
} bal_fw_state_t;

size_t bal_fw_sizeof(void);
size_t bal_fw_config_sizeof(void);
size_t bal_fw_state_sizeof(void);
void bal_fw_state(const bal_fw_t *fw, bal_fw_state_t *out);

#endif
