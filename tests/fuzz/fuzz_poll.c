/*
 * fuzz_poll.c - libFuzzer target: the embedded loop body, twsbr_rt_poll(), of the
 * standalone+telemetry profile (runtime, calibration, estimator, fixed-point law and the real
 * parser) against a HAL the input drives: when the period's tick is due, and what bytes the link
 * has.  Whatever the link brings, the period must run (twsbr_runtime.h, docs/board.md).
 *
 * Input: records, each starting with a kind byte k; k % 3 selects:
 *   0  the timer: 1 more byte, the periods that pass (1 + its bit 0: 2 is a period the loop missed);
 *   1  bytes arrive: 1 more byte n, then n bytes (fewer at the end of the input), queued on the link;
 *   2  the loop runs: 1 more byte, 1 + its value % 64 polls.
 * The HAL's sensors read a robot held still upright (with a little noise), the IMU answering.
 *
 * Asserts, after every poll:
 *  - a poll that finds the tick due handles it before it reads any byte, and restarts the
 *    watchdog once then; a poll without the tick never restarts it;
 *  - a poll reads at most TWSBR_RX_CHUNK bytes, and between two ticks at most TWSBR_RX_BUDGET;
 *  - a poll idles only when it had nothing to do: no tick, and no byte it could read;
 *  - a tick after a missed period disarms with overrun latched (the model of fuzz_telemetry.c
 *    has the rest of the tick's rules);
 *  - nothing the link brings is lost while the budget allows: every byte queued is read once the
 *    loop has run long enough (checked at the end: the loop runs until the queue is empty).
 */
#include <string.h>

#include "fuzz.h"
#include "twsbr_hal.h"
#include "twsbr_params.h"
#include "twsbr_runtime.h"

#define FUZZ_QUEUE 4096u

static twsbr_rt_t fuzz_rt;
static int16_t fuzz_sensor[5];

void twsbr_link_send(twsbr_rt_t *rt, const twsbr_msg_t *m)
{
    FUZZ_CHECK(rt == &fuzz_rt && m != NULL, "messages are sent for the runtime instance that makes them");
}

static int32_t fuzz_abs(int32_t v)
{
    return v < 0 ? -v : v;
}

static uint8_t fuzz_q[FUZZ_QUEUE];
static size_t fuzz_head, fuzz_tail; /* queued link bytes: [tail, head) */
static uint8_t fuzz_due;            /* timer periods not yet seen by hal_tick */
static uint8_t fuzz_ticked, fuzz_sensed_before_read, fuzz_read_any;
static unsigned fuzz_kicks, fuzz_idles;
static unsigned fuzz_reads, fuzz_since_tick;
static uint16_t fuzz_noise;

uint8_t hal_tick(void)
{
    const uint8_t t = fuzz_due;
    FUZZ_CHECK(!fuzz_read_any, "the tick is looked at before any byte is read");
    fuzz_due = 0;
    fuzz_ticked = t;
    if (t) {
        fuzz_since_tick = 0;
    }
    return t;
}

void hal_idle(void)
{
    ++fuzz_idles;
}

void hal_watchdog_kick(void)
{
    ++fuzz_kicks;
}

int16_t hal_link_read(void)
{
    if (fuzz_tail == fuzz_head) {
        return -1;
    }
    FUZZ_CHECK(!fuzz_ticked || fuzz_sensed_before_read, "the tick's work runs before any byte is read");
    fuzz_read_any = 1;
    ++fuzz_reads;
    ++fuzz_since_tick;
    return fuzz_q[fuzz_tail++ % FUZZ_QUEUE];
}

void hal_link_write(const uint8_t *p, uint8_t n)
{
    (void)p;
    (void)n;
}

void hal_init(int argc, char **argv)
{
    (void)argc;
    (void)argv;
}

uint16_t hal_cycles_now(void)
{
    return 0;
}

uint16_t hal_cycles_since(uint16_t start)
{
    (void)start;
    return 0;
}

uint16_t hal_isr_cycles_max(void)
{
    return 0;
}

uint8_t hal_reset_cause(void)
{
    return TWSBR_RESET_POWER_ON;
}

uint16_t hal_entropy(void)
{
    return fuzz_noise;
}

void hal_motors(int16_t duty_l, int16_t duty_r)
{
    FUZZ_CHECK(fuzz_abs(duty_l) <= TWSBR_DUTY_LIMIT_Q && fuzz_abs(duty_r) <= TWSBR_DUTY_LIMIT_Q,
               "|motor duty| <= TWSBR_DUTY_LIMIT_Q");
}

uint8_t hal_sensor_fault(void)
{
    return 0;
}

int16_t hal_yaw_rate(void)
{
    return 0;
}

void hal_led(uint8_t on)
{
    (void)on;
}

/* the board-check record: RAM that starts erased (an image fresh from the flash) */
static uint8_t fuzz_nv[TWSBR_NV_SIZE] = {0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF};

void hal_nv_read(uint8_t *p, uint8_t n)
{
    memcpy(p, fuzz_nv, n);
}

void hal_nv_write(const uint8_t *p, uint8_t n)
{
    memcpy(fuzz_nv, p, n);
}

uint8_t hal_imu_verify(void)
{
    return 1;
}

/* still and upright, with the MPU-6050's few LSB of noise (a frozen IMU would be a fault) */
static void fuzz_still(void)
{
    fuzz_noise = (uint16_t)(fuzz_noise * 25173u + 13849u);
    fuzz_sensor[0] = fuzz_sensor[1] = 0;
    fuzz_sensor[2] = (int16_t)(262 + (int16_t)(fuzz_noise >> 13) - 4);
    fuzz_sensor[3] = (int16_t)((int16_t)((fuzz_noise >> 5) & 63u) - 32);
    fuzz_sensor[4] = (int16_t)(16384 + (int16_t)((fuzz_noise >> 9) & 63u) - 32);
}

static void fuzz_poll(void)
{
    const uint8_t due = fuzz_due;
    const uint8_t waiting = fuzz_tail != fuzz_head;
    const unsigned kicks = fuzz_kicks, idles = fuzz_idles, reads = fuzz_reads, left = fuzz_rt.rx_left;
    fuzz_ticked = fuzz_read_any = 0;
    fuzz_sensed_before_read = 0;
    fuzz_still();
    twsbr_rt_poll(&fuzz_rt);
    FUZZ_CHECK(fuzz_kicks - kicks == (due ? 1u : 0u), "the watchdog is restarted once per period, when the tick ran");
    FUZZ_CHECK(fuzz_reads - reads <= 16u, "a poll reads at most TWSBR_RX_CHUNK bytes");
    FUZZ_CHECK(fuzz_since_tick <= TWSBR_RX_BUDGET, "at most TWSBR_RX_BUDGET bytes between two ticks");
    if (fuzz_idles != idles) {
        FUZZ_CHECK(!due && fuzz_reads == reads, "a poll idles only when it has nothing to do");
    }
    if (!due && waiting && left != 0u) {
        FUZZ_CHECK(fuzz_reads != reads, "a byte waiting within the budget is read");
    }
    if (due > 1u) {
        FUZZ_CHECK(!fuzz_rt.armed && (fuzz_rt.faults & TWSBR_FAULT_OVERRUN), "a missed period disarms: overrun");
    }
}

void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z)
{
    *enc_l = fuzz_sensor[0];
    *enc_r = fuzz_sensor[1];
    *gyro_y = fuzz_sensor[2];
    *acc_x = fuzz_sensor[3];
    *acc_z = fuzz_sensor[4];
    fuzz_sensed_before_read = 1;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    size_t i = 0;
    unsigned k;
    fuzz_head = fuzz_tail = 0;
    fuzz_due = 0;
    fuzz_kicks = fuzz_idles = 0;
    fuzz_reads = fuzz_since_tick = 0;
    fuzz_noise = 1;
    twsbr_rt_init(&fuzz_rt);
    while (i + 1u < size) {
        const uint8_t kind = (uint8_t)(data[i] % 3u), arg = data[i + 1u];
        i += 2u;
        if (kind == 0u) {
            fuzz_due = (uint8_t)(fuzz_due + 1u + (arg & 1u));
        } else if (kind == 1u) {
            size_t n = arg;
            if (n > size - i) {
                n = size - i;
            }
            if (fuzz_head - fuzz_tail + n > FUZZ_QUEUE) { /* the HAL's ring is full: the rest is lost */
                n = FUZZ_QUEUE - (fuzz_head - fuzz_tail);
            }
            for (k = 0; k < n; ++k) {
                fuzz_q[fuzz_head++ % FUZZ_QUEUE] = data[i + k];
            }
            i += arg < size - i ? arg : size - i;
        } else {
            for (k = 0; k <= (arg % 64u); ++k) {
                fuzz_poll();
            }
        }
    }
    for (k = 0; fuzz_tail != fuzz_head && k < 100000u; ++k) { /* periods pass until the link's bytes are all read */
        fuzz_due = (uint8_t)(k % 8u == 0u);
        fuzz_poll();
    }
    FUZZ_CHECK(fuzz_tail == fuzz_head, "every byte the link brought is read, period after period");
    return 0;
}
