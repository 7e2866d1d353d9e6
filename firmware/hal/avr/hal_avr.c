/*
 * hal_avr.c - the HAL on an ATmega328P at 16 MHz (Arduino Uno pinout).
 *
 *   Timer1   CTC at T (prescaler 8, OCR1A = F_CPU/8*T - 1): the period tick; TCNT1
 *            is also the cycle counter (resolution 8 cycles).
 *   Timer0   fast PWM, 7.8 kHz: OC0A = D6 left motor, OC0B = D5 right motor;
 *            direction pins D7 (left), D8 (right), high = forward.  The 8-bit
 *            compare value is dithered every PWM cycle (overflow interrupt, a
 *            first-order sigma-delta on the duty's Q(TWSBR_DUTY_FRAC) fraction), so
 *            over one period of 78 PWM cycles the average duty is the commanded
 *            one to 1/78 of a step: 8-bit PWM at 24 V alone would hold the robot in
 *            a limit cycle of about 1e-3 rad.
 *   INT0/1   quadrature encoders, channel A on D2 (left) / D3 (right), any edge,
 *            channel B on D4 (left) / A0 (right): x2 decoding.
 *   TWI      MPU-6050 at 0x68, 400 kHz: gyro +-250 deg/s, accelerometer +-2 g.
 *   USART0   1 Mbaud (U2X, UBRR0 = 1: 0 % error), RX interrupt into a ring buffer.
 *   CAN      with -DTWSBR_AVR_CAN the link is an MCP2515 on SPI instead (hal_mcp2515.c).
 *
 * docs/firmware.md has the wiring and the sensor axes.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

#include "twsbr_hal.h"
#include "twsbr_params.h"

#if !defined(TWSBR_LINK_KIND)
#error "build the AVR firmware with -DTWSBR_LINK_KIND=0 (serial) or 1 (CAN via MCP2515)"
#endif
#if TWSBR_LINK_KIND == TWSBR_LINK_CAN
void hal_can_init(void); /* hal_mcp2515.c */
#endif

#define TWSBR_T1_TOP ((uint16_t)(F_CPU / 8UL / 1000000UL * (uint32_t)TWSBR_T_US - 1UL))
#define TWSBR_RX_SIZE 32u /* power of two */

static volatile uint8_t tick_flag;
static volatile uint8_t isr_max_ticks;
static volatile uint8_t rx_buf[TWSBR_RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile int16_t enc_l_count, enc_r_count;
static volatile uint16_t pwm_q[2]; /* |duty| in Q(TWSBR_DUTY_FRAC) */
static uint8_t pwm_acc[2];          /* sigma-delta accumulators of the fractions */

ISR(TIMER1_COMPA_vect)
{
    uint8_t dt;
    tick_flag = 1;
    dt = (uint8_t)TCNT1; /* counter restarted at the compare match: ticks spent so far */
    if (dt > isr_max_ticks) {
        isr_max_ticks = dt;
    }
}

ISR(USART_RX_vect)
{
    const uint16_t t0 = TCNT1;
    const uint8_t b = UDR0;
    const uint8_t next = (uint8_t)((rx_head + 1u) & (TWSBR_RX_SIZE - 1u));
    uint16_t dt;
    if (next != rx_tail) { /* full: drop the byte; the frame's CRC/length check will reject it */
        rx_buf[rx_head] = b;
        rx_head = next;
    }
    dt = (uint16_t)(TCNT1 - t0);
    if (dt < 256u && (uint8_t)dt > isr_max_ticks) {
        isr_max_ticks = (uint8_t)dt;
    }
}

#define TWSBR_DUTY_ONE (1u << TWSBR_DUTY_FRAC)

static uint8_t dither(uint8_t ch)
{
    const uint16_t q = pwm_q[ch];
    uint8_t whole = (uint8_t)(q >> TWSBR_DUTY_FRAC);
    pwm_acc[ch] = (uint8_t)(pwm_acc[ch] + (q & (TWSBR_DUTY_ONE - 1u)));
    if (pwm_acc[ch] >= TWSBR_DUTY_ONE) {
        pwm_acc[ch] = (uint8_t)(pwm_acc[ch] - TWSBR_DUTY_ONE);
        if (whole < 0xFFu) {
            ++whole;
        }
    }
    return whole;
}

ISR(TIMER0_OVF_vect)
{
    const uint16_t t0 = TCNT1;
    uint16_t dt;
    OCR0A = dither(0); /* double-buffered: takes effect at the next PWM cycle */
    OCR0B = dither(1);
    dt = (uint16_t)(TCNT1 - t0);
    if (dt < 256u && (uint8_t)dt > isr_max_ticks) {
        isr_max_ticks = (uint8_t)dt;
    }
}

ISR(INT0_vect)
{
    const uint8_t a = (PIND >> PD2) & 1u, b = (PIND >> PD4) & 1u;
    enc_l_count = (int16_t)(a == b ? enc_l_count - 1 : enc_l_count + 1);
}

ISR(INT1_vect)
{
    const uint8_t a = (PIND >> PD3) & 1u, b = (PINC >> PC0) & 1u;
    enc_r_count = (int16_t)(a == b ? enc_r_count - 1 : enc_r_count + 1);
}

/* --- TWI / MPU-6050 ------------------------------------------------------ */
#define TWI_WAIT_LIMIT 2000u

static uint8_t twi_wait(void)
{
    uint16_t n = 0;
    while (!(TWCR & (1 << TWINT))) {
        if (++n > TWI_WAIT_LIMIT) {
            return 0; /* no IMU: give up instead of hanging the loop */
        }
    }
    return 1;
}

static uint8_t twi_start(uint8_t addr_rw)
{
    TWCR = (uint8_t)((1 << TWINT) | (1 << TWSTA) | (1 << TWEN));
    if (!twi_wait()) {
        return 0;
    }
    TWDR = addr_rw;
    TWCR = (uint8_t)((1 << TWINT) | (1 << TWEN));
    return twi_wait();
}

static uint8_t twi_write(uint8_t b)
{
    TWDR = b;
    TWCR = (uint8_t)((1 << TWINT) | (1 << TWEN));
    return twi_wait();
}

static uint8_t twi_read(uint8_t ack)
{
    TWCR = (uint8_t)((1 << TWINT) | (1 << TWEN) | (ack ? (1 << TWEA) : 0));
    return twi_wait() ? TWDR : 0u;
}

static void twi_stop(void)
{
    TWCR = (uint8_t)((1 << TWINT) | (1 << TWSTO) | (1 << TWEN));
}

#define MPU_ADDR 0x68u

static void mpu_write(uint8_t reg, uint8_t v)
{
    if (twi_start((uint8_t)(MPU_ADDR << 1)) && twi_write(reg)) {
        (void)twi_write(v);
    }
    twi_stop();
}

/* --- HAL ----------------------------------------------------------------- */
void hal_init(int argc, char **argv)
{
    (void)argc;
    (void)argv;
    cli();
    /* Timer1: CTC on OCR1A, prescaler 8 */
    TCCR1A = 0;
    TCCR1B = (uint8_t)((1 << WGM12) | (1 << CS11));
    OCR1A = TWSBR_T1_TOP;
    TIMSK1 = (uint8_t)(1 << OCIE1A);
    /* USART0 1 Mbaud 8N1; U2X before UBRR0 (simavr latches the rate on UBRR0L) */
    UCSR0A = (uint8_t)(1 << U2X0);
    UBRR0H = 0;
    UBRR0L = 1;
    UCSR0C = (uint8_t)((1 << UCSZ01) | (1 << UCSZ00));
    UCSR0B = (uint8_t)((1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0));
    /* Motors: Timer0 fast PWM, outputs enabled on demand; direction pins */
    DDRD |= (uint8_t)((1 << PD5) | (1 << PD6) | (1 << PD7));
    DDRB |= (uint8_t)(1 << PB0);
    TCCR0A = (uint8_t)((1 << WGM01) | (1 << WGM00));
    TCCR0B = (uint8_t)(1 << CS01);
    OCR0A = OCR0B = 0;
    TIMSK0 = (uint8_t)(1 << TOIE0);
    /* Encoders: pull-ups, INT0/INT1 on any edge */
    PORTD |= (uint8_t)((1 << PD2) | (1 << PD3) | (1 << PD4));
    PORTC |= (uint8_t)(1 << PC0);
    EICRA = (uint8_t)((1 << ISC00) | (1 << ISC10));
    EIMSK = (uint8_t)((1 << INT0) | (1 << INT1));
    /* TWI 400 kHz */
    TWSR = 0;
    TWBR = (uint8_t)((F_CPU / 400000UL - 16UL) / 2UL);
#if TWSBR_LINK_KIND == TWSBR_LINK_CAN
    hal_can_init();
#endif
    sei();
}

uint8_t hal_tick(void)
{
    uint8_t t;
    cli();
    t = tick_flag;
    tick_flag = 0;
    sei();
    return t;
}

void hal_idle(void)
{
    cli();
    if (!tick_flag && rx_head == rx_tail) {
        SMCR = (uint8_t)(1 << SE); /* idle mode (SM2..0 = 0), sleep enabled */
        sei();
        sleep_cpu(); /* woken by the tick, a received byte or an encoder edge */
        SMCR = 0;
    }
    sei();
}

uint16_t hal_cycles_now(void)
{
    return TCNT1;
}

uint16_t hal_cycles_since(uint16_t start)
{
    const uint16_t now = TCNT1;
    const uint16_t ticks = (now >= start) ? (uint16_t)(now - start) : (uint16_t)(now + TWSBR_T1_TOP + 1u - start);
    return (ticks >= 8192u) ? 0xFFFFu : (uint16_t)(ticks * 8u);
}

uint16_t hal_isr_cycles_max(void)
{
    uint8_t t;
    cli();
    t = isr_max_ticks;
    isr_max_ticks = 0;
    sei();
    return (uint16_t)(t * 8u);
}

int16_t hal_link_read(void)
{
    uint8_t b;
    if (rx_head == rx_tail) {
        return -1;
    }
    b = rx_buf[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1u) & (TWSBR_RX_SIZE - 1u));
    return b;
}

void hal_link_write(const uint8_t *p, uint8_t n)
{
    while (n--) {
        while (!(UCSR0A & (1 << UDRE0))) {
        }
        UDR0 = *p++;
    }
}

static void motor(uint8_t ch, int16_t duty)
{
    const uint16_t mag = (uint16_t)((duty < 0) ? -duty : duty);
    const uint8_t com = ch ? (uint8_t)(1 << COM0B1) : (uint8_t)(1 << COM0A1);
    volatile uint8_t *dir_port = ch ? &PORTB : &PORTD;
    const uint8_t dir_bit = ch ? (uint8_t)(1 << PB0) : (uint8_t)(1 << PD7);
    if (duty < 0) {
        *dir_port &= (uint8_t)~dir_bit;
    } else {
        *dir_port |= dir_bit;
    }
    cli();
    pwm_q[ch] = mag;
    sei();
    if (mag) { /* connect the pin only when driving: OCR0x = 0 still gives a 1/256 spike */
        TCCR0A |= com;
    } else {
        TCCR0A &= (uint8_t)~com;
    }
}

void hal_motors(int16_t duty_l, int16_t duty_r)
{
    motor(0, duty_l);
    motor(1, duty_r);
}

void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z)
{
    static uint8_t mpu_ready;
    uint8_t raw[14], i;
    cli();
    *enc_l = enc_l_count;
    *enc_r = enc_r_count;
    sei();
    if (!mpu_ready) {
        mpu_write(0x6Bu, 0x00u); /* wake */
        mpu_write(0x1Bu, 0x00u); /* gyro +-250 deg/s */
        mpu_write(0x1Cu, 0x00u); /* accel +-2 g */
        mpu_ready = 1;
    }
    for (i = 0; i < 14u; ++i) {
        raw[i] = 0;
    }
    if (twi_start((uint8_t)(MPU_ADDR << 1)) && twi_write(0x3Bu) && twi_start((uint8_t)((MPU_ADDR << 1) | 1u))) {
        for (i = 0; i < 14u; ++i) {
            raw[i] = twi_read(i < 13u);
        }
    }
    twi_stop();
    /* big-endian registers: ax ay az temp gx gy gz */
    *acc_x = (int16_t)(((uint16_t)raw[0] << 8) | raw[1]);
    *acc_z = (int16_t)(((uint16_t)raw[4] << 8) | raw[5]);
    *gyro_y = (int16_t)(((uint16_t)raw[10] << 8) | raw[11]);
}
