/*
 * hal_host.c - the HAL on Linux, for host-compiled HIL.
 *
 * The firmware runs as a process; its link is one of
 *   --pty          a new pseudo-terminal, its path printed as "PTY <path>" on stdout
 *   --tty PATH     an existing tty (a real serial port or a pty made by the harness)
 *   --tcp PORT     one TCP client on 127.0.0.1:PORT (pyserial's socket://), TCP_NODELAY
 * and the framing is the serial protocol, or with --slcan the link speaks the
 * slcan ASCII protocol of USB-CAN adapters (python-can's "slcan" interface) and
 * carries the CAN mapping.  The period T comes from CLOCK_MONOTONIC.
 * Cycle counts are nanoseconds (saturated at 65535).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "twsbr_hal.h"
#include "twsbr_params.h"
#include "twsbr_proto.h"

static int link_fd = -1;
static uint8_t use_slcan;
static struct timespec next_tick;
static uint8_t rx_buf[4096];
static size_t rx_len, rx_pos;
static char line[64];
static size_t line_len;
static uint8_t tx_buf[1024]; /* output is gathered and written once per poll: one syscall per answer */
static size_t tx_len;

static void die(const char *what)
{
    fprintf(stderr, "twsbr_fw: %s: %s\n", what, strerror(errno));
    exit(2);
}

static void raw_tty(int fd)
{
    struct termios t;
    if (tcgetattr(fd, &t) == 0) {
        cfmakeraw(&t);
        tcsetattr(fd, TCSANOW, &t);
    }
}

static int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static int64_t ts_ns(const struct timespec *ts)
{
    return (int64_t)ts->tv_sec * 1000000000LL + ts->tv_nsec;
}

static void usage(void)
{
    fprintf(stderr, "usage: twsbr_fw (--pty | --tty PATH | --tcp PORT) [--slcan]\n");
    exit(2);
}

static int open_link(int argc, char **argv)
{
    int i, fd = -1;
    for (i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "--slcan") == 0) {
            use_slcan = 1;
        } else if (strcmp(argv[i], "--pty") == 0) {
            fd = posix_openpt(O_RDWR | O_NOCTTY);
            if (fd < 0 || grantpt(fd) != 0 || unlockpt(fd) != 0) {
                die("posix_openpt");
            }
            raw_tty(fd);
            printf("PTY %s\n", ptsname(fd));
            fflush(stdout);
        } else if (strcmp(argv[i], "--tty") == 0 && i + 1 < argc) {
            fd = open(argv[++i], O_RDWR | O_NOCTTY);
            if (fd < 0) {
                die(argv[i]);
            }
            raw_tty(fd);
        } else if (strcmp(argv[i], "--tcp") == 0 && i + 1 < argc) {
            struct sockaddr_in a;
            const int one = 1;
            const int srv = socket(AF_INET, SOCK_STREAM, 0);
            memset(&a, 0, sizeof a);
            a.sin_family = AF_INET;
            a.sin_port = htons((uint16_t)atoi(argv[++i]));
            a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
            setsockopt(srv, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
            if (bind(srv, (struct sockaddr *)&a, sizeof a) != 0 || listen(srv, 1) != 0) {
                die("bind/listen");
            }
            printf("TCP %d\n", ntohs(a.sin_port));
            fflush(stdout);
            fd = accept(srv, NULL, NULL);
            if (fd < 0) {
                die("accept");
            }
            close(srv);
            setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        } else {
            usage();
        }
    }
    if (fd < 0) {
        usage();
    }
    return fd;
}

void hal_init(int argc, char **argv)
{
    signal(SIGPIPE, SIG_IGN);
    link_fd = open_link(argc, argv);
    fcntl(link_fd, F_SETFL, fcntl(link_fd, F_GETFL) | O_NONBLOCK);
    clock_gettime(CLOCK_MONOTONIC, &next_tick);
}

static void write_all(const uint8_t *p, size_t n)
{
    size_t done = 0;
    while (done < n) {
        const ssize_t w = write(link_fd, p + done, n - done);
        if (w > 0) {
            done += (size_t)w;
        } else if (w < 0 && errno != EAGAIN && errno != EINTR) {
            exit(0);
        } else {
            struct pollfd q = {link_fd, POLLOUT, 0};
            poll(&q, 1, 10);
        }
    }
}

static void flush_tx(void)
{
    if (tx_len) {
        write_all(tx_buf, tx_len);
        tx_len = 0;
    }
}

uint8_t hal_tick(void)
{
    flush_tx(); /* the runtime asks once per poll, after handling the input */
    if (now_ns() < ts_ns(&next_tick)) {
        return 0;
    }
    next_tick.tv_nsec += TWSBR_T_US * 1000L;
    while (next_tick.tv_nsec >= 1000000000L) {
        next_tick.tv_nsec -= 1000000000L;
        ++next_tick.tv_sec;
    }
    if (now_ns() > ts_ns(&next_tick)) { /* fell behind (process was stopped): do not burst */
        clock_gettime(CLOCK_MONOTONIC, &next_tick);
    }
    return 1;
}

static void fill(int timeout_ms)
{
    struct pollfd p;
    ssize_t n;
    if (rx_pos < rx_len) {
        return;
    }
    p.fd = link_fd;
    p.events = POLLIN;
    if (poll(&p, 1, timeout_ms) <= 0) {
        return;
    }
    n = read(link_fd, rx_buf, sizeof rx_buf);
    if (n > 0) {
        rx_len = (size_t)n;
        rx_pos = 0;
    } else if (n == 0 || (errno != EAGAIN && errno != EINTR)) {
        exit(0); /* the harness closed the link */
    }
}

void hal_idle(void)
{
    /* spin briefly before sleeping: in lockstep the next sample follows within tens of
     * microseconds, and a wake-up from poll() costs more than the exchange itself */
    const int64_t spin_until = now_ns() + 200000;
    int64_t wait;
    while (rx_pos >= rx_len && now_ns() < spin_until && now_ns() < ts_ns(&next_tick)) {
        fill(0);
        sched_yield(); /* the pty moves bytes in a kernel worker: let it run on this CPU */
    }
    wait = ts_ns(&next_tick) - now_ns();
    fill(wait > 0 ? (int)(wait / 1000000 + 1) : 0);
}

uint16_t hal_cycles_now(void)
{
    return (uint16_t)(now_ns() & 0xFFFF);
}

void hal_watchdog_kick(void)
{
    /* no watchdog: the host is not real time (hal_tick resynchronises instead of reporting a miss) */
}

uint8_t hal_reset_cause(void)
{
    return TWSBR_RESET_POWER_ON;
}

uint16_t hal_entropy(void)
{
    return (uint16_t)((uint64_t)now_ns() ^ ((uint64_t)getpid() << 5));
}

uint16_t hal_cycles_since(uint16_t start)
{
    return (uint16_t)(hal_cycles_now() - start);
}

uint16_t hal_isr_cycles_max(void)
{
    return 0;
}

uint8_t hal_link_kind(void)
{
    return use_slcan ? TWSBR_LINK_CAN : TWSBR_LINK_SERIAL;
}

static int16_t next_byte(void)
{
    fill(0);
    return (rx_pos < rx_len) ? (int16_t)rx_buf[rx_pos++] : (int16_t)-1;
}

int16_t hal_link_read(void)
{
    return next_byte();
}

void hal_link_write(const uint8_t *p, uint8_t n)
{
    if (tx_len + n > sizeof tx_buf) {
        flush_tx();
    }
    memcpy(tx_buf + tx_len, p, n);
    tx_len += n;
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    return -1;
}

/* slcan: one command per '\r'.  't' lines are CAN frames; O/C/S/s/L and the
 * rest are acknowledged with '\r' like an adapter does. */
uint8_t hal_can_read(uint16_t *id, uint8_t data[8], uint8_t *dlc)
{
    int16_t b;
    while ((b = next_byte()) >= 0) {
        if (b != '\r') {
            if (line_len < sizeof line - 1) {
                line[line_len++] = (char)b;
            }
            continue;
        }
        line[line_len] = 0;
        if (line_len >= 5 && line[0] == 't') {
            int k, v = 0, ok = 1;
            for (k = 1; k < 4; ++k) {
                const int h = hexval(line[k]);
                ok = ok && h >= 0;
                v = v * 16 + (h < 0 ? 0 : h);
            }
            *dlc = (uint8_t)(line[4] - '0');
            ok = ok && *dlc <= 8u && line_len == (size_t)(5 + 2 * *dlc);
            for (k = 0; ok && k < *dlc; ++k) {
                const int hi = hexval(line[5 + 2 * k]), lo = hexval(line[6 + 2 * k]);
                ok = hi >= 0 && lo >= 0;
                data[k] = (uint8_t)(hi * 16 + lo);
            }
            line_len = 0;
            if (ok) {
                *id = (uint16_t)v;
                hal_link_write((const uint8_t *)"z\r", 2);
                return 1;
            }
            hal_link_write((const uint8_t *)"\a", 1);
        } else {
            line_len = 0;
            hal_link_write((const uint8_t *)"\r", 1);
        }
    }
    return 0;
}

void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    static const char hex[] = "0123456789ABCDEF";
    char out[32];
    uint8_t k, n = 0;
    out[n++] = 't';
    out[n++] = hex[(id >> 8) & 0xF];
    out[n++] = hex[(id >> 4) & 0xF];
    out[n++] = hex[id & 0xF];
    out[n++] = (char)('0' + dlc);
    for (k = 0; k < dlc; ++k) {
        out[n++] = hex[data[k] >> 4];
        out[n++] = hex[data[k] & 0xF];
    }
    out[n++] = '\r';
    hal_link_write((const uint8_t *)out, n);
}

void hal_motors(int16_t duty_l, int16_t duty_r)
{
    (void)duty_l; /* no motors on the host: in HIL the command frame is the output */
    (void)duty_r;
}

void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z)
{
    /* no sensors on the host: standalone mode there sees a robot at rest, upright */
    *enc_l = *enc_r = *gyro_y = *acc_x = 0;
    *acc_z = 16384;
}
