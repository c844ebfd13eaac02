/* hw.h -- the ATmega328P's part: clock, UART, servo PWM, beam shift registers. */
#ifndef BAL_HW_H
#define BAL_HW_H

#include <stdint.h>

/* Reset cause of this boot, as BOOT's reset_cause (read from MCUSR before main). */
uint8_t hw_reset_cause(void);

void hw_init(void);

/* Microseconds since power-up, wrapping (Timer0, 4 us resolution). */
uint32_t hw_micros(void);

/* UART: bytes received (up to max), and room / queueing for bytes to send. */
uint8_t hw_uart_read(uint8_t *out, uint8_t max);
uint8_t hw_uart_tx_room(void);
void hw_uart_write(const uint8_t *p, uint8_t n);

/* Servo angles, urad from level (Timer1 PWM, 50 Hz). */
void hw_servo_set(int32_t x_urad, int32_t y_urad);

/* Latch and shift in every beam: bit b of the bitmap = beam b shadowed. */
void hw_beams_read(uint8_t *bits, uint8_t n_beams);

void hw_led(uint8_t on);

#endif
