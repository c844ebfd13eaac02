/*
 * pins.h -- the whole pin map and wiring of the reference firmware on an ATmega328P
 * (Arduino Uno or Nano, 16 MHz).  Change a rig's wiring here and nowhere else.
 *
 * Wiring (Arduino pin names; every ground common with the servo supply's):
 *
 *   Host link   USB (the board's USB-serial chip) = UART RX0/TX0 (D0/D1), 115200 8N1.
 *               The Uno/Nano reset on DTR, so every port open reboots the board and the host
 *               sees BOOT with reset_cause 2 (PROTOCOL.md 7.1): expected.
 *   Servo X     signal D9  (PB1, OC1A)   5-6 V supply of its own, NOT the board's 5 V pin
 *   Servo Y     signal D10 (PB2, OC1B)   (two servos stalling draw amps)
 *   IR beams    a chain of 74HC165 parallel-in shift registers, 8 beams each
 *               (ceil(82 / 8) = 11 chips for the 41 + 41 beams of the reference grid):
 *                 SH/LD (pin 1) of every chip  <- D4 (PD4)   low = latch the beams
 *                 CLK   (pin 2) of every chip  <- D5 (PD5)
 *                 CLK INH (pin 15)             -> GND
 *                 QH (pin 9) of chip 0         -> D6 (PD6)   the MCU reads here
 *                 SER (pin 10) of chip k       <- QH (pin 9) of chip k + 1; last chip's SER -> GND
 *               Beam b (x beams 0..40 from -x to +x, then y beams 41..81 from -y to +y) is on
 *               chip b / 8, input H for b % 8 = 0, G for 1, ... A for 7, so the first bit
 *               shifted out is beam 0.  Each receiver output sits on its input with the
 *               level of BEAM_SHADOWED_LEVEL when the ball blocks its beam (a phototransistor
 *               to GND with a 10 k pull-up reads high when shadowed).  Unused inputs -> GND.
 *   Status LED  D13 (PB5): on while a session is open.
 */
#ifndef BAL_PINS_H
#define BAL_PINS_H

#include <avr/io.h>

/* 74HC165 chain */
#define BEAM_PORT PORTD
#define BEAM_DDR DDRD
#define BEAM_PIN PIND
#define BEAM_LOAD_BIT PD4
#define BEAM_CLK_BIT PD5
#define BEAM_DATA_BIT PD6
#define BEAM_SHADOWED_LEVEL 1

/* servo outputs: Timer1's compare outputs (fixed by the timer) */
#define SERVO_DDR DDRB
#define SERVO_X_BIT PB1 /* OC1A, D9 */
#define SERVO_Y_BIT PB2 /* OC1B, D10 */

/* status LED */
#define LED_DDR DDRB
#define LED_PORT PORTB
#define LED_BIT PB5

#endif
