/*
 * est_eval_avr - the generated estimator on the ATmega328P, over USART0 (test tool).
 * Same records as est_eval: 8 int16 in (op, then 7 values), for each period 6 int16 out
 * (theta psi dtheta dpsi phi dphi), little-endian.
 */
#include <avr/io.h>

#include "twsbr_est.h"

static uint8_t get(void)
{
    while (!(UCSR0A & (1 << RXC0))) {
    }
    return UDR0;
}

static void put(uint8_t b)
{
    while (!(UCSR0A & (1 << UDRE0))) {
    }
    UDR0 = b;
}

static int16_t get16(void)
{
    const uint8_t lo = get();
    return (int16_t)(lo | ((uint16_t)get() << 8));
}

static void put16(int16_t v)
{
    put((uint8_t)((uint16_t)v & 0xFFu));
    put((uint8_t)((uint16_t)v >> 8));
}

int main(void)
{
    twsbr_est_t e;
    UCSR0A = (uint8_t)(1 << U2X0);
    UBRR0H = 0;
    UBRR0L = 1;
    UCSR0B = (uint8_t)((1 << RXEN0) | (1 << TXEN0));
    for (;;) {
        int16_t in[8];
        twsbr_raw_t r;
        uint8_t i;
        for (i = 0; i < 8u; ++i) {
            in[i] = get16();
        }
        r.enc_l = in[1];
        r.enc_r = in[2];
        r.gyro_y = in[3];
        r.acc_x = in[4];
        r.acc_z = in[5];
        if (in[0] == 0) {
            twsbr_est_start(&e, &r, in[6], in[7]);
        } else {
            twsbr_state_q_t x;
            twsbr_est_applied(&e, in[6], in[7]);
            twsbr_est_update(&e, &r, &x);
            put16(x.theta);
            put16(x.psi);
            put16(x.dtheta);
            put16(x.dpsi);
            put16(x.phi);
            put16(x.dphi);
        }
    }
}
