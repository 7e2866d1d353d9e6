/*
 * ctrl_eval_avr - the generated controller on the ATmega328P, over USART0 (test tool).
 * Same records as ctrl_eval: 9 int16 in, 4 int16 out (duty_l duty_r sigma flags).
 */
#include <avr/io.h>

#include "twsbr_ctrl.h"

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
    UCSR0A = (uint8_t)(1 << U2X0);
    UBRR0H = 0;
    UBRR0L = 1;
    UCSR0B = (uint8_t)((1 << RXEN0) | (1 << TXEN0));
    for (;;) {
        twsbr_state_q_t x;
        twsbr_ref_q_t r;
        twsbr_out_t o;
        x.theta = get16();
        x.psi = get16();
        x.dtheta = get16();
        x.dpsi = get16();
        x.phi = get16();
        x.dphi = get16();
        r.phi_r = get16();
        r.dphi_r = get16();
        r.ddphi_r = get16();
        twsbr_ctrl_step_q(&x, &r, &o);
        put16(o.duty_l);
        put16(o.duty_r);
        put16(o.sigma);
        put16((int16_t)o.flags);
    }
}
