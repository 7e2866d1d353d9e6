/* twsbr_sim.c - see twsbr_sim.h: the core, USART0 and its pty. */
#define _XOPEN_SOURCE 600 /* posix_openpt, grantpt, unlockpt, ptsname */
#define _DEFAULT_SOURCE   /* cfmakeraw */
#include "twsbr_sim.h"

#include <errno.h>
#include <fcntl.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_cycle_timers.h"
#include "sim_elf.h"
#include "sim_irq.h"
#include "twsbr_sim_priv.h"

/* simavr's loader and core log to stdout; keep stdout for the UART only */
static void quiet_log(avr_t *avr, const int level, const char *format, va_list ap)
{
    (void)avr;
    if (level <= LOG_ERROR) {
        vfprintf(stderr, format, ap);
    }
}

/* Emulated time advances without waiting on the host.  After this call simavr 1.6
 * adds 1 + how_long to the cycle (measured), which would carry a run past its
 * until_cycle up to the next timer: land on until_cycle instead.  The next run
 * sleeps the rest, so the emulation is the same; only the runs end on time. */
static void no_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
    const twsbr_sim_t *s = (const twsbr_sim_t *)avr->custom.data;
    if (avr->cycle + 1u + how_long > s->run_until) {
        avr->cycle = s->run_until - 1u - how_long; /* unsigned: wraps back to run_until */
    }
}

int twsbr_sim_fail(twsbr_sim_t *s, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(s->err, sizeof s->err, fmt, ap);
    va_end(ap);
    return -1;
}

const char *twsbr_sim_error(const twsbr_sim_t *s)
{
    return s->err;
}

static int queue_free(const twsbr_sim_t *s)
{
    return (s->in_tail - s->in_head - 1 + TWSBR_SIM_QSIZE) % TWSBR_SIM_QSIZE;
}

static void push_input(twsbr_sim_t *s)
{
    if (s->xon && s->in_head != s->in_tail) {
        const uint8_t b = s->in[s->in_tail];
        s->in_tail = (s->in_tail + 1) % TWSBR_SIM_QSIZE;
        avr_raise_irq(s->uart_in, b);
    }
}

/* In pty mode s->out holds what the pty has not taken yet. */
static void pty_flush(twsbr_sim_t *s)
{
    ssize_t n;
    if (s->out_len == 0) {
        return;
    }
    n = write(s->pty_master, s->out, (size_t)s->out_len);
    if (n > 0) {
        memmove(s->out, s->out + n, (size_t)(s->out_len - n));
        s->out_len -= (int)n;
    }
}

static void on_output(struct avr_irq_t *irq, uint32_t value, void *param)
{
    twsbr_sim_t *s = (twsbr_sim_t *)param;
    (void)irq;
    if (s->out_len < TWSBR_SIM_QSIZE) {
        s->out[s->out_len++] = (uint8_t)value;
    } else if (s->pty_master >= 0) {
        ++s->pty_dropped; /* the slave's reader is too slow: like a UART overrun on its side */
    }
}

/* The pty is polled in emulated time, so that the emulation never waits on the host. */
static avr_cycle_count_t pty_poll(avr_t *avr, avr_cycle_count_t when, void *param)
{
    twsbr_sim_t *s = (twsbr_sim_t *)param;
    uint8_t buf[256];
    const int room = queue_free(s);
    (void)avr;
    pty_flush(s);
    if (room > 0) {
        const ssize_t n = read(s->pty_master, buf, (size_t)(room < (int)sizeof buf ? room : (int)sizeof buf));
        if (n > 0) {
            (void)twsbr_sim_feed(s, buf, (int)n);
        }
    }
    return when + (avr_cycle_count_t)s->avr->frequency / 1000000u * TWSBR_SIM_PTY_POLL_US;
}

uint32_t twsbr_sim_pty_dropped(const twsbr_sim_t *s)
{
    return s->pty_dropped;
}

int twsbr_sim_pty_open(twsbr_sim_t *s, char *path, int len)
{
    struct termios tio;
    const char *name;
    if (s->pty_master >= 0) {
        return twsbr_sim_fail(s, "the UART is already on the pty %s", s->pty_path);
    }
    s->pty_master = posix_openpt(O_RDWR | O_NOCTTY);
    if (s->pty_master < 0 || grantpt(s->pty_master) != 0 || unlockpt(s->pty_master) != 0 ||
        (name = ptsname(s->pty_master)) == NULL || strlen(name) >= sizeof s->pty_path) {
        const int e = errno;
        if (s->pty_master >= 0) {
            close(s->pty_master);
        }
        s->pty_master = -1;
        return twsbr_sim_fail(s, "cannot create a pty: %s", strerror(e));
    }
    strcpy(s->pty_path, name);
    /* the harness keeps the slave open: a reader may come and go without the master seeing a hangup */
    s->pty_slave = open(s->pty_path, O_RDWR | O_NOCTTY);
    if (s->pty_slave < 0 || tcgetattr(s->pty_slave, &tio) != 0) {
        const int e = errno;
        if (s->pty_slave >= 0) {
            close(s->pty_slave);
        }
        close(s->pty_master);
        s->pty_master = s->pty_slave = -1;
        return twsbr_sim_fail(s, "cannot open the pty slave %s: %s", s->pty_path, strerror(e));
    }
    cfmakeraw(&tio);
    tcsetattr(s->pty_slave, TCSANOW, &tio);
    fcntl(s->pty_master, F_SETFL, fcntl(s->pty_master, F_GETFL) | O_NONBLOCK);
    snprintf(path, (size_t)len, "%s", s->pty_path);
    avr_cycle_timer_register_usec(s->avr, TWSBR_SIM_PTY_POLL_US, pty_poll, s);
    return 0;
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    twsbr_sim_t *s = (twsbr_sim_t *)param;
    (void)irq;
    (void)value;
    s->xon = 1;
    push_input(s);
}

/* The core's reset (simavr 1.6 calls it from avr_reset, before the I/O modules' own): noted, and
 * handled once avr_run returns, when the registers are as the reset left them. */
static void on_reset(avr_t *avr)
{
    twsbr_sim_t *s = (twsbr_sim_t *)avr->custom.data;
    if (s->core_reset != NULL) {
        s->core_reset(avr);
    }
    s->reset_pending = 1;
}

static void after_reset(twsbr_sim_t *s)
{
    s->reset_pending = 0;
    ++s->resets;
    if (s->pty_master >= 0) { /* avr_reset cancelled every cycle timer: poll the pty again */
        avr_cycle_timer_cancel(s->avr, pty_poll, s);
        avr_cycle_timer_register_usec(s->avr, TWSBR_SIM_PTY_POLL_US, pty_poll, s);
    }
    if (s->board != NULL) {
        twsbr_board_after_reset(s->board);
    }
}

int twsbr_sim_peek(const twsbr_sim_t *s, uint16_t addr, uint8_t *out, int n)
{
    if (n < 0 || (uint32_t)addr + (uint32_t)n > (uint32_t)s->avr->ramend + 1u) {
        return twsbr_sim_fail((twsbr_sim_t *)s, "peek of %d bytes from 0x%04x: past the end of RAM (0x%04x)", n, addr,
                              s->avr->ramend);
    }
    memcpy(out, &s->avr->data[addr], (size_t)n);
    return n;
}

uint32_t twsbr_sim_resets(const twsbr_sim_t *s)
{
    return s->resets;
}

int twsbr_sim_hang(twsbr_sim_t *s)
{
    const uint32_t at = (s->avr->flashend - 1u) & ~1u;
    s->avr->flash[at] = 0xFFu; /* rjmp . (0xCFFF), little-endian */
    s->avr->flash[at + 1u] = 0xCFu;
    s->avr->pc = at;
    return 0;
}

int twsbr_sim_reset_pin(twsbr_sim_t *s)
{
    const uint64_t now = s->avr->cycle;
    avr_reset(s->avr); /* the core and its I/O modules; the EEPROM keeps what it holds, as the chip's does */
    s->avr->cycle = now; /* the emulated time goes on (the board's windows count from it) */
    avr_regbit_clear(s->avr, s->avr->reset_flags.porf);
    avr_regbit_clear(s->avr, s->avr->reset_flags.wdrf);
    avr_regbit_clear(s->avr, s->avr->reset_flags.borf);
    avr_regbit_set(s->avr, s->avr->reset_flags.extrf);
    return 0;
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
    s->pty_master = s->pty_slave = -1;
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
    s->avr->custom.data = s; /* for no_sleep and on_reset; custom.init/deinit stay unset */
    s->core_reset = s->avr->reset;
    s->avr->reset = on_reset;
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

int twsbr_sim_feed_room(const twsbr_sim_t *s)
{
    return queue_free(s);
}

int twsbr_sim_feed(twsbr_sim_t *s, const uint8_t *data, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        const int next = (s->in_head + 1) % TWSBR_SIM_QSIZE;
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
    s->run_until = until_cycle;
    /* in pty mode s->out is the pty's backlog, not output for the caller: run to until_cycle */
    while ((s->pty_master >= 0 || s->out_len < want) && s->avr->cycle < until_cycle) {
        const int st = avr_run(s->avr);
        if (st == cpu_Done || st == cpu_Crashed) {
            break;
        }
        if (s->reset_pending) {
            after_reset(s);
        }
        push_input(s);
    }
    if (s->pty_master >= 0) {
        pty_flush(s);
        return (s->avr->state == cpu_Done || s->avr->state == cpu_Crashed) ? -1 : 0;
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
        twsbr_board_free(s->board);
        if (s->pty_master >= 0) {
            close(s->pty_master);
        }
        if (s->pty_slave >= 0) {
            close(s->pty_slave);
        }
        free(s);
    }
}
