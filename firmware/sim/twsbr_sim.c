/* twsbr_sim.c - see twsbr_sim.h. */
#include "twsbr_sim.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"

#define QSIZE 4096

struct twsbr_sim {
    avr_t *avr;
    avr_irq_t *uart_in;
    uint8_t in[QSIZE];
    int in_head, in_tail;
    uint8_t out[QSIZE];
    int out_len;
    int xon;
};

/* simavr's loader and core log to stdout; keep stdout for the UART only */
static void quiet_log(avr_t *avr, const int level, const char *format, va_list ap)
{
    (void)avr;
    if (level <= LOG_ERROR) {
        vfprintf(stderr, format, ap);
    }
}

static void no_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr; /* emulated time advances without waiting on the host */
    (void)how_long;
}

static void push_input(twsbr_sim_t *s)
{
    if (s->xon && s->in_head != s->in_tail) {
        const uint8_t b = s->in[s->in_tail];
        s->in_tail = (s->in_tail + 1) % QSIZE;
        avr_raise_irq(s->uart_in, b);
    }
}

static void on_output(struct avr_irq_t *irq, uint32_t value, void *param)
{
    twsbr_sim_t *s = (twsbr_sim_t *)param;
    (void)irq;
    if (s->out_len < QSIZE) {
        s->out[s->out_len++] = (uint8_t)value;
    }
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    twsbr_sim_t *s = (twsbr_sim_t *)param;
    (void)irq;
    (void)value;
    s->xon = 1;
    push_input(s);
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    twsbr_sim_t *s = (twsbr_sim_t *)param;
    (void)irq;
    (void)value;
    s->xon = 0;
}

twsbr_sim_t *twsbr_sim_open(const char *elf, uint32_t freq)
{
    elf_firmware_t fw;
    uint32_t flags = 0;
    twsbr_sim_t *s;
    memset(&fw, 0, sizeof fw);
    avr_global_logger_set(quiet_log);
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "twsbr_sim: cannot read %s\n", elf);
        return NULL;
    }
    s = (twsbr_sim_t *)calloc(1, sizeof *s);
    if (s == NULL) {
        return NULL;
    }
    s->avr = avr_make_mcu_by_name("atmega328p");
    if (s->avr == NULL) {
        fprintf(stderr, "twsbr_sim: libsimavr has no atmega328p\n");
        free(s);
        return NULL;
    }
    avr_init(s->avr);
    fw.frequency = freq;
    avr_load_firmware(s->avr, &fw);
    s->avr->frequency = freq;
    s->avr->sleep = no_sleep;
    s->avr->log = 0;
    /* no poll-sleep: an empty UART poll must not stall the emulation */
    avr_ioctl(s->avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(s->avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    s->uart_in = avr_io_getirq(s->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(s->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_output, s);
    avr_irq_register_notify(avr_io_getirq(s->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_xon, s);
    avr_irq_register_notify(avr_io_getirq(s->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_xoff, s);
    return s;
}

int twsbr_sim_feed(twsbr_sim_t *s, const uint8_t *data, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        const int next = (s->in_head + 1) % QSIZE;
        if (next == s->in_tail) {
            break;
        }
        s->in[s->in_head] = data[i];
        s->in_head = next;
    }
    push_input(s);
    return i;
}

int twsbr_sim_run(twsbr_sim_t *s, uint8_t *out, int max, int want, uint64_t until_cycle)
{
    int n;
    while (s->out_len < want && s->avr->cycle < until_cycle) {
        const int st = avr_run(s->avr);
        if (st == cpu_Done || st == cpu_Crashed) {
            break;
        }
        push_input(s);
    }
    n = s->out_len < max ? s->out_len : max;
    memcpy(out, s->out, (size_t)n);
    memmove(s->out, s->out + n, (size_t)(s->out_len - n));
    s->out_len -= n;
    if (n == 0 && (s->avr->state == cpu_Done || s->avr->state == cpu_Crashed)) {
        return -1;
    }
    return n;
}

uint64_t twsbr_sim_cycle(const twsbr_sim_t *s)
{
    return s->avr->cycle;
}

int twsbr_sim_state(const twsbr_sim_t *s)
{
    return s->avr->state;
}

void twsbr_sim_close(twsbr_sim_t *s)
{
    if (s != NULL) {
        avr_terminate(s->avr);
        free(s);
    }
}
