/*
 * main.c -- the reference firmware of the balancer rig on an ATmega328P (Arduino Uno/Nano).
 *
 * All protocol behaviour is the portable core (../c/bal_fw.c, tested on the host); this loop
 * only moves bytes, time, beams and servo angles between the core and the hardware (hw.c):
 *
 *   bytes from the UART      -> bal_fw_feed
 *   a scan due               -> read the 74HC165 chain -> bal_fw_tick with the beams
 *   a STATUS or PWM event due, or 1 ms -> bal_fw_tick (watchdog, session timeout, servo slew;
 *                              the output at a PWM event is the next frame's pulse)
 *   the core's output angles -> Timer1 pulse widths
 *   the core's frames        -> the UART's transmit ring
 *
 * The MCU's own watchdog (250 ms) resets the board if this loop ever hangs; BOOT then says
 * reset_cause 4 and the servos restart level.
 */
#include <avr/interrupt.h>
#include <avr/wdt.h>

#include "bal_fw.h"
#include "hw.h"
#include "rig_config.h"

#ifndef BAL_FW_BUILD
#define BAL_FW_BUILD 0UL /* the Makefile passes the VCS short hash */
#endif

#define TICK_EVERY_US 1000UL

static bal_fw_t fw;

static const bal_fw_config_t config = {
    BAL_FW_BUILD,              /* firmware_build */
    RIG_GRID_PITCH_UM,         /* grid_pitch_um */
    RIG_SERVO_ANGLE_MAX_URAD,  /* servo_angle_max_urad */
    RIG_SERVO_SLEW_MAX_URAD_S, /* servo_slew_max_urad_s */
    RIG_WATCHDOG_US,           /* watchdog_us */
    RIG_SCAN_PERIOD_US,        /* scan_period_us */
    RIG_SCAN_RATE_MHZ,         /* scan_rate_mhz */
    RIG_PWM_PERIOD_US,         /* pwm_period_us */
    RIG_GRID_BEAMS_X,          /* grid_beams_x */
    RIG_GRID_BEAMS_Y,          /* grid_beams_y */
    RIG_LATENCY_SCANS          /* latency_scans */
};

static int reached(uint32_t now, uint32_t t)
{
    return (uint32_t)(now - t) < 0x80000000UL;
}

static void pass_frames_to_uart(void)
{
    uint8_t chunk[16];
    uint8_t room = hw_uart_tx_room(), n;
    while (room && fw.tx_len) {
        n = (uint8_t)bal_fw_tx_take(&fw, chunk, room < sizeof chunk ? room : sizeof chunk);
        hw_uart_write(chunk, n);
        room = (uint8_t)(room - n);
    }
}

int main(void)
{
    uint8_t beams[BAL_FW_BEAM_BYTES], rx[32], n;
    uint32_t now, last_tick;

    hw_init();
    sei();
    now = hw_micros();
    bal_fw_boot(&fw, &config, now, hw_reset_cause()); /* level, 0x00, BOOT */
    last_tick = now;
    wdt_enable(WDTO_250MS);

    for (;;) {
        wdt_reset();
        now = hw_micros();
        n = hw_uart_read(rx, sizeof rx);
        /* the firmware up to now (a scan with the beams as they are now), then the bytes:
         * the order of PROTOCOL.md 7.0 and of the emulator */
        if (bal_fw_scan_due(&fw, now)) {
            hw_beams_read(beams, (uint8_t)(RIG_GRID_BEAMS_X + RIG_GRID_BEAMS_Y));
            bal_fw_tick(&fw, now, beams);
            last_tick = now;
        } else if (n || reached(now, bal_fw_next_event_us(&fw))
                   || (uint32_t)(now - last_tick) >= TICK_EVERY_US) {
            bal_fw_tick(&fw, now, NULL);
            last_tick = now;
        }
        if (n)
            bal_fw_feed(&fw, rx, n, now);
        hw_servo_set(fw.output_urad[0], fw.output_urad[1]);
        hw_led(fw.session_open);
        pass_frames_to_uart();
    }
}
