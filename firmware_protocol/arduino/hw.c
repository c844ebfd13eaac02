/*
 * hw.c -- the ATmega328P at 16 MHz: the thin layer under the portable core (../c/).
 *
 *   Timer0  clock: prescaler 64 = 4 us per count, overflow every 1024 us (an ISR counts them)
 *   Timer1  servo PWM: fast PWM mode 14, TOP = ICR1 = 39999 at prescaler 8 (0.5 us per count)
 *           = 20 ms frames; OC1A (D9) servo X, OC1B (D10) servo Y; the compare registers are
 *           double-buffered, so a new pulse width takes effect at the next frame, never mid-pulse
 *   USART0  115200 8N1 with U2X (UBRR 16: 117 647 baud, +2.1 %, what every Uno uses); receive
 *           and transmit through interrupt-driven rings
 *   PORTD   74HC165 chain, bit-banged (pins.h)
 */
#include "hw.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "bal_fw.h"
#include "pins.h"
#include "rig_config.h"

/* ------------------------------------------------------------------ reset cause */

/* MCUSR as it was at reset, saved before anything clears it.  Optiboot (the Uno's bootloader)
 * clears MCUSR itself and hands the old value over in r2; take that when MCUSR reads 0. */
static uint8_t mcusr_at_boot __attribute__((section(".noinit")));

void save_mcusr(void) __attribute__((naked, used, section(".init3")));
void save_mcusr(void)
{
    uint8_t from_bootloader;
    __asm__ __volatile__("mov %0, r2" : "=r"(from_bootloader));
    mcusr_at_boot = MCUSR ? MCUSR : from_bootloader;
    MCUSR = 0;
    wdt_disable(); /* a watchdog reset leaves the watchdog running */
}

uint8_t hw_reset_cause(void)
{
    uint8_t f = mcusr_at_boot;
    if (f & _BV(PORF))
        return BAL_RESET_POWER_ON;
    if (f & _BV(WDRF))
        return BAL_RESET_HARDWARE_WATCHDOG;
    if (f & _BV(BORF))
        return BAL_RESET_BROWN_OUT;
    if (f & _BV(EXTRF))
        return BAL_RESET_EXTERNAL_PIN;
    return BAL_RESET_UNKNOWN;
}

/* ------------------------------------------------------------------ clock */

static volatile uint32_t timer0_overflows;

ISR(TIMER0_OVF_vect)
{
    timer0_overflows++;
}

uint32_t hw_micros(void)
{
    uint32_t ovf;
    uint8_t count;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        ovf = timer0_overflows;
        count = TCNT0;
        /* an overflow that happened since interrupts were disabled is not counted yet */
        if ((TIFR0 & _BV(TOV0)) && count < 255)
            ovf++;
    }
    /* 1024 us per overflow, 4 us per count; wraps modulo 2^32 like the protocol's clock */
    return (ovf << 10) | ((uint32_t)count << 2);
}

/* ------------------------------------------------------------------ UART */

#define RX_RING 64u
#define TX_RING 64u
static volatile uint8_t rx_ring[RX_RING], tx_ring[TX_RING];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;

ISR(USART_RX_vect)
{
    uint8_t b = UDR0, next = (uint8_t)((rx_head + 1u) % RX_RING);
    if (next != rx_tail) { /* full: the byte is lost, the frame's CRC will tell */
        rx_ring[rx_head] = b;
        rx_head = next;
    }
}

ISR(USART_UDRE_vect)
{
    if (tx_tail == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_ring[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1u) % TX_RING);
}

uint8_t hw_uart_read(uint8_t *out, uint8_t max)
{
    uint8_t n = 0;
    while (n < max && rx_tail != rx_head) {
        out[n++] = rx_ring[rx_tail];
        rx_tail = (uint8_t)((rx_tail + 1u) % RX_RING);
    }
    return n;
}

uint8_t hw_uart_tx_room(void)
{
    uint8_t used = (uint8_t)((tx_head + TX_RING - tx_tail) % TX_RING);
    return (uint8_t)(TX_RING - 1u - used);
}

void hw_uart_write(const uint8_t *p, uint8_t n)
{
    while (n--) {
        tx_ring[tx_head] = *p++;
        tx_head = (uint8_t)((tx_head + 1u) % TX_RING);
    }
    UCSR0B |= _BV(UDRIE0);
}

/* ------------------------------------------------------------------ servos */

static uint16_t pulse_counts(int32_t centre_us, int8_t sign, int32_t angle_urad)
{
    /* counts = 2 * (centre + sign * angle * us_per_rad), Timer1 counting 0.5 us: computed in
     * counts, so one count (785 urad at 637 us/rad) is the resolution; |angle| <= 1.6e6 urad
     * keeps the product within int32 for us_per_rad < 670 */
    int32_t counts = 2 * centre_us + (int32_t)sign * (angle_urad * (2 * SERVO_US_PER_RAD) / 1000000L);
    if (counts < 2 * SERVO_MIN_US)
        counts = 2 * SERVO_MIN_US;
    if (counts > 2 * SERVO_MAX_US)
        counts = 2 * SERVO_MAX_US;
    return (uint16_t)counts;
}

void hw_servo_set(int32_t x_urad, int32_t y_urad)
{
    OCR1A = pulse_counts(SERVO_X_CENTRE_US, SERVO_X_SIGN, x_urad);
    OCR1B = pulse_counts(SERVO_Y_CENTRE_US, SERVO_Y_SIGN, y_urad);
}

/* ------------------------------------------------------------------ beams */

void hw_beams_read(uint8_t *bits, uint8_t n_beams)
{
    uint8_t b;
    for (b = 0; b < (uint8_t)((n_beams + 7u) / 8u); b++)
        bits[b] = 0;
    /* latch every input at once (SH/LD low >= 20 ns), then shift: QH shows beam 0 first */
    BEAM_PORT &= (uint8_t)~_BV(BEAM_LOAD_BIT);
    __asm__ __volatile__("nop\n\tnop");
    BEAM_PORT |= _BV(BEAM_LOAD_BIT);
    for (b = 0; b < n_beams; b++) {
        uint8_t level = (BEAM_PIN & _BV(BEAM_DATA_BIT)) ? 1u : 0u;
        if (level == BEAM_SHADOWED_LEVEL)
            bits[b >> 3] = (uint8_t)(bits[b >> 3] | (1u << (b & 7u)));
        BEAM_PORT |= _BV(BEAM_CLK_BIT);
        BEAM_PORT &= (uint8_t)~_BV(BEAM_CLK_BIT);
    }
}

void hw_led(uint8_t on)
{
    if (on)
        LED_PORT |= _BV(LED_BIT);
    else
        LED_PORT &= (uint8_t)~_BV(LED_BIT);
}

/* ------------------------------------------------------------------ init */

void hw_init(void)
{
    /* Timer0: normal mode, prescaler 64, overflow interrupt */
    TCCR0A = 0;
    TCCR0B = _BV(CS01) | _BV(CS00);
    TIMSK0 = _BV(TOIE0);

    /* Timer1: fast PWM with ICR1 as TOP (mode 14), non-inverting on OC1A/OC1B, prescaler 8 */
    ICR1 = 39999u;
    hw_servo_set(0, 0); /* level before the outputs are enabled */
    TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);
    SERVO_DDR |= _BV(SERVO_X_BIT) | _BV(SERVO_Y_BIT);

    /* USART0: 115200 8N1, U2X */
    UCSR0A = _BV(U2X0);
    UBRR0 = 16;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);

    /* 74HC165: SH/LD and CLK outputs (SH/LD idle high, CLK idle low), QH input */
    BEAM_PORT |= _BV(BEAM_LOAD_BIT);
    BEAM_PORT &= (uint8_t)~_BV(BEAM_CLK_BIT);
    BEAM_DDR |= _BV(BEAM_LOAD_BIT) | _BV(BEAM_CLK_BIT);
    BEAM_DDR &= (uint8_t)~_BV(BEAM_DATA_BIT);

    LED_DDR |= _BV(LED_BIT);
}
