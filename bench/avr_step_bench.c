/*
 * avr_step_bench.c - cycles of one full controller step (balance + steering) on
 * the ATmega328P, fixed point and float, read from Timer1 at clk/1 around the
 * call.  Run in simavr (cycle-accurate) by `make bench`; prints one line per
 * variant: "<variant> min <c> max <c> n <count>" with the timer-read overhead
 * already subtracted, then stops the core (cli; sleep).  Then the estimator: one
 * period of twsbr_est_update() from raw readings, and the estimator and the fixed-point
 * law together (what a standalone robot runs every period), as "estimator" and
 * "estimator+law" lines.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

#include "twsbr_ctrl.h"
#include "twsbr_est.h"
#include "twsbr_params.h"

#define N_STATES 8

/* states across the envelope (SI units); converted per variant below */
static const float states[N_STATES][9] = {
    {0.0f, 0.1f, 0.3f, 0.3f, 0.0f, 0.0f, 0.0f, 1.0f, 0.0f},
    {0.5f, -0.02f, -1.0f, 0.5f, 0.3f, 0.9f, 0.2f, 0.95f, -0.2f},
    {-3.0f, 0.001f, 0.05f, -0.01f, -0.5f, 0.1f, -0.4f, 0.3f, 0.8f},
    {10.0f, 0.4f, 5.0f, 3.0f, 2.0f, -1.0f, 1.9f, -0.9f, 0.1f},
    {-20.0f, -0.6f, -20.0f, -6.0f, -6.0f, 4.0f, -5.0f, 3.0f, -2.0f},
    {0.01f, 0.0005f, 0.002f, 0.001f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f},
    {1.0f, 0.05f, 2.0f, -0.5f, 1.0f, 0.5f, 1.0f, 0.5f, -1.0f},
    {-0.2f, -0.05f, -0.5f, 0.2f, -0.1f, -0.3f, 0.0f, -0.3f, 0.3f},
};

static const uint8_t qfmt[9] = {TWSBR_Q_THETA, TWSBR_Q_PSI,   TWSBR_Q_DTHETA, TWSBR_Q_DPSI,   TWSBR_Q_PHI,
                                TWSBR_Q_DPHI,  TWSBR_Q_PHI_R, TWSBR_Q_DPHI_R, TWSBR_Q_DDPHI_R};

static void put(char c)
{
    while (!(UCSR0A & (1 << UDRE0))) {
    }
    UDR0 = (uint8_t)c;
}

static void put_str(const char *s)
{
    while (*s) {
        put(*s++);
    }
}

static void put_u16(uint16_t v)
{
    char b[6];
    uint8_t n = 0;
    do {
        b[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (n) {
        put(b[--n]);
    }
}

static int16_t to_q(float v, uint8_t f)
{
    return (int16_t)(v * (float)(1L << f));
}

static void report(const char *name, uint16_t lo, uint16_t hi)
{
    put_str(name);
    put_str(" min ");
    put_u16(lo);
    put_str(" max ");
    put_u16(hi);
    put_str(" n ");
    put_u16(N_STATES);
    put('\n');
}

int main(void)
{
    volatile uint16_t t0, t1;
    uint16_t overhead, lo = 0xFFFFu, hi = 0, dt;
    uint8_t i;
    twsbr_out_t out;
    UCSR0A = (uint8_t)(1 << U2X0);
    UBRR0H = 0;
    UBRR0L = 1;
    UCSR0B = (uint8_t)(1 << TXEN0);
    TCCR1A = 0;
    TCCR1B = (uint8_t)(1 << CS10); /* clk/1: 1 count = 1 cycle, wraps after 4.1 ms */
    t0 = TCNT1;
    t1 = TCNT1;
    overhead = (uint16_t)(t1 - t0);
    for (i = 0; i < N_STATES; ++i) {
        const float *s = states[i];
        const twsbr_state_q_t x = {to_q(s[0], qfmt[0]), to_q(s[1], qfmt[1]), to_q(s[2], qfmt[2]),
                                   to_q(s[3], qfmt[3]), to_q(s[4], qfmt[4]), to_q(s[5], qfmt[5])};
        const twsbr_ref_q_t r = {to_q(s[6], qfmt[6]), to_q(s[7], qfmt[7]), to_q(s[8], qfmt[8])};
        t0 = TCNT1;
        twsbr_ctrl_step_q(&x, &r, &out);
        t1 = TCNT1;
        dt = (uint16_t)(t1 - t0 - overhead);
        lo = dt < lo ? dt : lo;
        hi = dt > hi ? dt : hi;
    }
    report("fixed", lo, hi);
    lo = 0xFFFFu;
    hi = 0;
    for (i = 0; i < N_STATES; ++i) {
        const float *s = states[i];
        const twsbr_state_f_t x = {s[0], s[1], s[2], s[3], s[4], s[5]};
        const twsbr_ref_f_t r = {s[6], s[7], s[8]};
        t0 = TCNT1;
        twsbr_ctrl_step_f(&x, &r, &out);
        t1 = TCNT1;
        dt = (uint16_t)(t1 - t0 - overhead);
        lo = dt < lo ? dt : lo;
        hi = dt > hi ? dt : hi;
    }
    report("float", lo, hi);
    {
        /* readings of a robot rocking around upright: encoders moving, gyro and accelerometer varying */
        static const twsbr_raw_t raw0 = {100, 104, 12, 800, 16300};
        twsbr_est_t e;
        twsbr_state_q_t x;
        twsbr_raw_t raw = raw0;
        const twsbr_ref_q_t r = {0, 0, 0};
        uint16_t lo2 = 0xFFFFu, hi2 = 0;
        lo = 0xFFFFu;
        hi = 0;
        twsbr_est_start(&e, &raw, 10, 820);
        for (i = 0; i < 8u; ++i) { /* the runner stops after 10 ms of emulated silence */
            raw.enc_l = (int16_t)(raw.enc_l + (int16_t)(i & 7u) - 3);
            raw.enc_r = (int16_t)(raw.enc_r + (int16_t)(i & 3u) - 1);
            raw.gyro_y = (int16_t)(raw.gyro_y + (int16_t)((i * 37u) & 63u) - 31);
            raw.acc_x = (int16_t)(raw.acc_x + (int16_t)((i * 91u) & 255u) - 127);
            t0 = TCNT1;
            twsbr_est_update(&e, &raw, &x);
            t1 = TCNT1;
            dt = (uint16_t)(t1 - t0 - overhead);
            lo = dt < lo ? dt : lo;
            hi = dt > hi ? dt : hi;
            t0 = TCNT1;
            twsbr_est_update(&e, &raw, &x);
            twsbr_ctrl_step_q(&x, &r, &out);
            twsbr_est_applied(&e, out.duty_l, out.duty_r);
            t1 = TCNT1;
            dt = (uint16_t)(t1 - t0 - overhead);
            lo2 = dt < lo2 ? dt : lo2;
            hi2 = dt > hi2 ? dt : hi2;
        }
        report("estimator", lo, hi);
        report("estimator+law", lo2, hi2);
    }
    cli();
    sleep_enable();
    sleep_cpu();
    return 0;
}
