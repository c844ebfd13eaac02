/*
 * avr_rig.c -- the ATmega328P image itself (balancer-fw.elf) run by simavr, with the rig's
 * parts around it, as a shared library for Python (balancer_daemon/sim/avr_firmware.py):
 *
 *   UART0        bytes from the host are fed to the MCU's receiver as its FIFO accepts them;
 *                bytes the MCU transmits are collected
 *   74HC165s     SH/LD (PD4) low latches the beam bitmap the caller set; every CLK (PD5) rising
 *                edge shifts; QH drives PD6 -- the chain of pins.h, beam 0 first
 *   servos       the pulse widths are Timer1's compare registers OCR1A / OCR1B (0.5 us counts),
 *                what the timer puts on D9 / D10 at the next 20 ms frame
 *
 * Time is the MCU's: avr_rig_run_until_us runs instructions until the cycle counter reaches
 * the given microsecond at 16 MHz.  Nothing here knows the protocol.
 */
#include <fcntl.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

#define F_CPU_HZ 16000000UL
#define QUEUE 65536
#define MAX_BEAM_BYTES 32
#define OCR1AL_ADDR 0x88
#define OCR1BL_ADDR 0x8A

typedef struct {
    avr_t *avr;
    avr_irq_t *uart_in;
    avr_irq_t *beam_data;
    uint8_t to_mcu[QUEUE];
    uint32_t to_mcu_head, to_mcu_len;
    uint8_t from_mcu[QUEUE];
    uint32_t from_mcu_len;
    int xon;
    uint8_t beams[MAX_BEAM_BYTES];
    uint8_t latched[MAX_BEAM_BYTES];
    uint16_t shift_index;
    uint8_t load_level, clk_level;
} avr_rig_t;

static void put_data_bit(avr_rig_t *r)
{
    uint16_t i = r->shift_index;
    int bit = i < 8 * MAX_BEAM_BYTES ? (r->latched[i >> 3] >> (i & 7)) & 1 : 0;
    avr_raise_irq(r->beam_data, bit);
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    avr_rig_t *r = param;
    (void)irq;
    if (r->from_mcu_len < QUEUE)
        r->from_mcu[r->from_mcu_len++] = (uint8_t)value;
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    ((avr_rig_t *)param)->xon = 1;
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    ((avr_rig_t *)param)->xon = 0;
}

static void on_load(struct avr_irq_t *irq, uint32_t value, void *param)
{
    avr_rig_t *r = param;
    (void)irq;
    if (!value) { /* SH/LD low: parallel load, QH shows beam 0 */
        memcpy(r->latched, r->beams, sizeof r->latched);
        r->shift_index = 0;
        put_data_bit(r);
    }
    r->load_level = (uint8_t)value;
}

static void on_clk(struct avr_irq_t *irq, uint32_t value, void *param)
{
    avr_rig_t *r = param;
    (void)irq;
    if (value && !r->clk_level && r->load_level) { /* rising edge while shifting */
        r->shift_index++;
        put_data_bit(r);
    }
    r->clk_level = (uint8_t)value;
}

/* simavr's loader prints what it loaded on stdout, which belongs to the caller (simrig prints
 * the pty's path there): silence it around the load */
static int mute_stdout(void)
{
    int saved, null = open("/dev/null", O_WRONLY);
    fflush(stdout);
    saved = dup(STDOUT_FILENO);
    if (null >= 0) {
        dup2(null, STDOUT_FILENO);
        close(null);
    }
    return saved;
}

static void unmute_stdout(int saved)
{
    fflush(stdout);
    if (saved >= 0) {
        dup2(saved, STDOUT_FILENO);
        close(saved);
    }
}

void *avr_rig_new(const char *elf_path)
{
    elf_firmware_t fw;
    avr_rig_t *r;
    uint32_t flags = 0;
    int saved, bad;
    memset(&fw, 0, sizeof fw);
    saved = mute_stdout();
    bad = elf_read_firmware(elf_path, &fw) != 0;
    unmute_stdout(saved);
    if (bad)
        return NULL;
    r = calloc(1, sizeof *r);
    if (!r)
        return NULL;
    r->avr = avr_make_mcu_by_name("atmega328p");
    if (!r->avr) {
        free(r);
        return NULL;
    }
    avr_init(r->avr);
    r->avr->frequency = F_CPU_HZ;
    r->avr->log = LOG_NONE;
    saved = mute_stdout();
    avr_load_firmware(r->avr, &fw);
    unmute_stdout(saved);

    /* no console echo, no poll-sleeping (it would sleep in real time) */
    avr_ioctl(r->avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(r->avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    r->uart_in = avr_io_getirq(r->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(r->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_uart_out, r);
    avr_irq_register_notify(avr_io_getirq(r->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            on_xon, r);
    avr_irq_register_notify(avr_io_getirq(r->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            on_xoff, r);
    r->xon = 1;

    r->beam_data = avr_io_getirq(r->avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 6);
    avr_irq_register_notify(avr_io_getirq(r->avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 4), on_load, r);
    avr_irq_register_notify(avr_io_getirq(r->avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 5), on_clk, r);
    r->load_level = 1;
    return r;
}

void avr_rig_free(void *p)
{
    avr_rig_t *r = p;
    if (!r)
        return;
    avr_terminate(r->avr);
    free(r);
}

void avr_rig_set_beams(void *p, const uint8_t *bits, int n)
{
    avr_rig_t *r = p;
    memset(r->beams, 0, sizeof r->beams);
    memcpy(r->beams, bits, n < MAX_BEAM_BYTES ? (size_t)n : MAX_BEAM_BYTES);
}

int avr_rig_uart_write(void *p, const uint8_t *data, int n)
{
    avr_rig_t *r = p;
    int i;
    for (i = 0; i < n && r->to_mcu_len < QUEUE; i++) {
        r->to_mcu[(r->to_mcu_head + r->to_mcu_len) % QUEUE] = data[i];
        r->to_mcu_len++;
    }
    return i;
}

int avr_rig_uart_read(void *p, uint8_t *out, int max)
{
    avr_rig_t *r = p;
    int n = (int)r->from_mcu_len < max ? (int)r->from_mcu_len : max;
    memcpy(out, r->from_mcu, (size_t)n);
    memmove(r->from_mcu, r->from_mcu + n, r->from_mcu_len - (uint32_t)n);
    r->from_mcu_len -= (uint32_t)n;
    return n;
}

/* Run the MCU until its clock reaches t_us; returns its cpu state (0 on success). */
int avr_rig_run_until_us(void *p, uint64_t t_us)
{
    avr_rig_t *r = p;
    avr_cycle_count_t end = (avr_cycle_count_t)t_us * (F_CPU_HZ / 1000000UL);
    while (r->avr->cycle < end) {
        int state;
        /* the UART's receiver takes a byte when its FIFO has room */
        if (r->to_mcu_len && r->xon) {
            avr_raise_irq(r->uart_in, r->to_mcu[r->to_mcu_head]);
            r->to_mcu_head = (r->to_mcu_head + 1) % QUEUE;
            r->to_mcu_len--;
        }
        state = avr_run(r->avr);
        if (state == cpu_Done || state == cpu_Crashed)
            return state;
    }
    return 0;
}

uint64_t avr_rig_now_us(void *p)
{
    return ((avr_rig_t *)p)->avr->cycle / (F_CPU_HZ / 1000000UL);
}

/* Servo pulse widths, Timer1 counts of 0.5 us (OCR1A: servo X on D9, OCR1B: servo Y on D10). */
void avr_rig_servo_counts(void *p, uint16_t *x, uint16_t *y)
{
    avr_rig_t *r = p;
    *x = (uint16_t)(r->avr->data[OCR1AL_ADDR] | (r->avr->data[OCR1AL_ADDR + 1] << 8));
    *y = (uint16_t)(r->avr->data[OCR1BL_ADDR] | (r->avr->data[OCR1BL_ADDR + 1] << 8));
}
