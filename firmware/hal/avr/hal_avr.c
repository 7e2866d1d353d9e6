/*
 * hal_avr.c - the HAL on an ATmega328P, wired as the robot file's [board] table says
 * (twsbr_board.h, rendered from it; docs/board.md has the wiring per driver kind).
 *
 *   Timer1   CTC at T (TWSBR_T1_CS, TWSBR_T1_TOP): the period tick; TCNT1 is also the
 *            cycle counter (TWSBR_T1_CYCLES cycles per count).
 *   Timer0/2 inverting fast PWM at clk/8 on the driver's PWM pins: OCR = 255 - counts, so
 *            counts 0 is exactly off (the pin never rises) and 255 is 255/256 on; no pin is
 *            ever disconnected.  The duty's fraction of a count is dithered per PWM cycle (a
 *            first-order sigma-delta in the overflow interrupt), so over one period the
 *            average is the commanded duty: 8-bit PWM at 24 V alone would hold the robot in
 *            a limit cycle of about 1e-3 rad.  A direction change takes effect in the
 *            overflow interrupt after the one that wrote the new compare value, i.e. at the
 *            start of the PWM cycle that value drives, in the low phase of the pin: never
 *            the old magnitude in the new direction.
 *   PCINT    quadrature encoders on any port pins, decoded x1, x2 or x4 from the pin-change
 *            interrupts of channel A (x4: both channels).
 *   TWI      MPU-6050, 400 kHz: every transfer's status is checked; a burst that fails twice in a
 *            row marks the IMU down (hal_sensor_fault), keeps the last good readings and
 *            re-initialises the chip on the next call.
 *   USART0   TWSBR_BAUD with U2X, RX interrupt into a ring buffer (profiles with a link).
 *   WDT      the watchdog, 60 ms or 3 periods (TWSBR_WDTO), restarted once a period (hal_watchdog_kick): a loop that
 *            stops resets the chip.  MCUSR is saved and cleared, and the watchdog stopped, before
 *            anything else runs (.init3): old bootloaders leave WDRF set, and a watchdog reset
 *            would otherwise repeat forever.  The saved reset cause is hal_reset_cause().
 *   CAN      with -DTWSBR_LINK_KIND=1 the link is an MCP2515 on SPI instead (hal_mcp2515.c).
 *   LED      hal_led() on TWSBR_LED_PORT (standalone profiles).
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "twsbr_board.h"
#include "twsbr_hal.h"
#include "twsbr_params.h"

#if !defined(TWSBR_LINK_KIND)
#error "build the AVR firmware with -DTWSBR_LINK_KIND=0 (serial) or 1 (CAN via MCP2515)"
#endif
#if TWSBR_LINK_KIND == TWSBR_LINK_CAN && TWSBR_HAS_LINK
void hal_can_init(void); /* hal_mcp2515.c */
#endif

/* A power of two.  The main loop does not read the ring while it sends (hal_link_write waits
 * on the UART), and the standalone+telemetry image sends four 14-byte frames a period: 56
 * bytes can arrive meanwhile, plus the step's half millisecond.  With 32 a burst of three
 * commands lost the third and, its delimiter gone, the one after it. */
#define TWSBR_RX_SIZE 64u

static volatile uint8_t tick_count; /* Timer1 periods since hal_tick() last saw them */
#if TWSBR_HAS_LINK
#define EEPROM_BOOTS ((uint16_t *)0) /* the boot counter's EEPROM word */
#define EEPROM_NV ((uint8_t *)4) /* the board-check record (hal_nv_read), after the boot counter */
static uint16_t boot_salt;
#endif

/* MCUSR before anything else ran (.init3, before the C start-up clears .bss). */
static uint8_t reset_cause __attribute__((section(".noinit")));
void hal_early(void) __attribute__((naked, used, section(".init3")));
void hal_early(void)
{
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}
#if TWSBR_HAS_LINK
static volatile uint8_t isr_max_ticks; /* the longest handler: in the HIL profile every timed one, else the tick's latency */
#endif
#if TWSBR_PROFILE == TWSBR_PROFILE_HIL
#define ISR_TIMED_START() const uint8_t t0_ = (uint8_t)TCNT1L
#define ISR_TIMED_END()                                                                                                       \
    do {                                                                                                                      \
        const uint8_t dt_ = (uint8_t)((uint8_t)TCNT1L - t0_);                                                                 \
        if (dt_ > isr_max_ticks) {                                                                                            \
            isr_max_ticks = dt_;                                                                                              \
        }                                                                                                                     \
    } while (0)
#else
#define ISR_TIMED_START() (void)0
#define ISR_TIMED_END() (void)0
#endif

ISR(TIMER1_COMPA_vect)
{
    if (tick_count != 0xFFu) {
        ++tick_count;
    }
#if TWSBR_HAS_LINK
    {
        const uint8_t dt = (uint8_t)TCNT1L; /* counter restarted at the compare match: counts spent so far */
        if (dt > isr_max_ticks) {
            isr_max_ticks = dt;
        }
    }
#endif
}

/* --- the link ---------------------------------------------------------------------- */
#if TWSBR_HAS_LINK && TWSBR_LINK_KIND == TWSBR_LINK_SERIAL
static volatile uint8_t rx_buf[TWSBR_RX_SIZE];
static volatile uint8_t rx_head, rx_tail;

/* not timed: the shortest handler, and the one the main loop races at 1 Mbaud */
ISR(USART_RX_vect)
{
    const uint8_t b = UDR0;
    const uint8_t next = (uint8_t)((rx_head + 1u) & (TWSBR_RX_SIZE - 1u));
    if (next != rx_tail) { /* full: drop the byte; the frame's CRC/length check will reject it */
        rx_buf[rx_head] = b;
        rx_head = next;
    }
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
#define RX_PENDING() (rx_head != rx_tail)
#else
#define RX_PENDING() 0
#endif

/* --- motors ------------------------------------------------------------------------- */
/* What hal_motors() asked for, per wheel: counts of 256 (whole and Q8 fraction) and the
 * direction as the driver must see it (1 = backward). */
static volatile uint8_t pwm_whole[2], pwm_frac[2], pwm_neg[2];
static uint8_t pwm_acc[2]; /* sigma-delta accumulators of the fractions */
#if TWSBR_DRIVER != TWSBR_DRIVER_DUAL_PWM
static uint8_t dir_next; /* bit w: the direction of the compare value written last */
#endif

static uint8_t dither(uint8_t w)
{
    const uint8_t acc = pwm_acc[w];
    const uint8_t sum = (uint8_t)(acc + pwm_frac[w]);
    uint8_t c = pwm_whole[w];
    pwm_acc[w] = sum;
    if (sum < acc) { /* the fraction carried: one count more this cycle (whole <= 254 when frac > 0) */
        ++c;
    }
    return (uint8_t)(255u - c);
}

#define SET_BIT(port, bit, on) ((on) ? ((port) |= (uint8_t)(1u << (bit))) : ((port) &= (uint8_t) ~(1u << (bit))))

ISR(TWSBR_PWM_OVF_VECT)
{
    ISR_TIMED_START();
#if TWSBR_DRIVER == TWSBR_DRIVER_PWM_DIR
    /* the compare values written at the last overflow drive this PWM cycle: their directions now */
    SET_BIT(TWSBR_L_DIR_PORT, TWSBR_L_DIR_BIT, !(dir_next & 1u));
    SET_BIT(TWSBR_R_DIR_PORT, TWSBR_R_DIR_BIT, !(dir_next & 2u));
#elif TWSBR_DRIVER == TWSBR_DRIVER_PWM_IN1_IN2
    SET_BIT(TWSBR_L_IN1_PORT, TWSBR_L_IN1_BIT, !(dir_next & 1u));
    SET_BIT(TWSBR_L_IN2_PORT, TWSBR_L_IN2_BIT, dir_next & 1u);
    SET_BIT(TWSBR_R_IN1_PORT, TWSBR_R_IN1_BIT, !(dir_next & 2u));
    SET_BIT(TWSBR_R_IN2_PORT, TWSBR_R_IN2_BIT, dir_next & 2u);
#endif
#if TWSBR_DRIVER == TWSBR_DRIVER_DUAL_PWM
    {
        const uint8_t l = dither(0), r = dither(1);
        TWSBR_L_IN1_OCR = pwm_neg[0] ? 255u : l; /* double-buffered: both take effect at the next BOTTOM */
        TWSBR_L_IN2_OCR = pwm_neg[0] ? l : 255u;
        TWSBR_R_IN1_OCR = pwm_neg[1] ? 255u : r;
        TWSBR_R_IN2_OCR = pwm_neg[1] ? r : 255u;
    }
#else
    TWSBR_L_PWM_OCR = dither(0);
    TWSBR_R_PWM_OCR = dither(1);
    dir_next = (uint8_t)(pwm_neg[0] | (pwm_neg[1] << 1));
#endif
    ISR_TIMED_END();
}

static void motor(uint8_t w, int16_t duty, uint8_t neg)
{
    const uint16_t mag = (uint16_t)((duty < 0) ? -(int32_t)duty : duty);
    uint32_t c = ((uint32_t)mag * (uint16_t)TWSBR_PWM_M) >> TWSBR_PWM_S;
    const uint8_t sreg = SREG;
    if (c > TWSBR_PWM_COUNTS_MAX) {
        c = TWSBR_PWM_COUNTS_MAX;
    }
    cli();
    pwm_whole[w] = (uint8_t)(c >> 8);
    pwm_frac[w] = (uint8_t)c;
    pwm_neg[w] = (uint8_t)((duty < 0) ^ neg);
    SREG = sreg;
}

void hal_motors(int16_t duty_l, int16_t duty_r)
{
    motor(0, duty_l, TWSBR_L_NEG);
    motor(1, duty_r, TWSBR_R_NEG);
}

/* --- encoders ---------------------------------------------------------------------- */
static volatile int16_t enc_count[2];
static uint8_t enc_ab[2]; /* the channels at the last edge: bit 0 = A, bit 1 = B */

/* One pin change of wheel w's encoder, channels now ab.  x2: one count per A edge, forward
 * when A != B after it; x1: one per A edge with B low (A rising forward, falling backward);
 * x4: every edge, B edges forward when A == B after them.  Gray order of a forward turn
 * (A leads B): AB = 00 10 11 01. */
static void enc_edge(uint8_t w, uint8_t ab, uint8_t neg)
{
    const uint8_t changed = (uint8_t)(ab ^ enc_ab[w]);
    const uint8_t a = ab & 1u, b = (uint8_t)(ab >> 1);
    int8_t d = 0;
    enc_ab[w] = ab;
    if (changed & 1u) {
#if TWSBR_ENC_DECODING == 1
        if (!b) {
            d = a ? 1 : -1;
        }
#else
        d = (a == b) ? -1 : 1;
#endif
    }
#if TWSBR_ENC_DECODING == 4
    else if (changed & 2u) {
        d = (a == b) ? 1 : -1;
    }
#endif
    enc_count[w] = (int16_t)(enc_count[w] + (neg ? -d : d));
}

#define ENC_L_AB()                                                                                                            \
    (uint8_t)(((TWSBR_L_ENC_A_PIN >> TWSBR_L_ENC_A_BIT) & 1u) | (((TWSBR_L_ENC_B_PIN >> TWSBR_L_ENC_B_BIT) & 1u) << 1))
#define ENC_R_AB()                                                                                                            \
    (uint8_t)(((TWSBR_R_ENC_A_PIN >> TWSBR_R_ENC_A_BIT) & 1u) | (((TWSBR_R_ENC_B_PIN >> TWSBR_R_ENC_B_BIT) & 1u) << 1))

#define ENC_ISR(n, has_l, has_r)                                                                                              \
    ISR(PCINT##n##_vect)                                                                                                      \
    {                                                                                                                         \
        ISR_TIMED_START();                                                                                                    \
        if (has_l) {                                                                                                          \
            enc_edge(0, ENC_L_AB(), TWSBR_L_ENC_NEG);                                                                         \
        }                                                                                                                     \
        if (has_r) {                                                                                                          \
            enc_edge(1, ENC_R_AB(), TWSBR_R_ENC_NEG);                                                                         \
        }                                                                                                                     \
        ISR_TIMED_END();                                                                                                      \
    }
#if defined(TWSBR_PCINT0)
ENC_ISR(0, TWSBR_PCINT0_L, TWSBR_PCINT0_R)
#endif
#if defined(TWSBR_PCINT1)
ENC_ISR(1, TWSBR_PCINT1_L, TWSBR_PCINT1_R)
#endif
#if defined(TWSBR_PCINT2)
ENC_ISR(2, TWSBR_PCINT2_L, TWSBR_PCINT2_R)
#endif

/* --- TWI / MPU-6050 ------------------------------------------------------------------ */
#define TWI_WAIT_LIMIT 2000u
#define TWI_GO ((uint8_t)((1 << TWINT) | (1 << TWEN)))
/* TWSR status codes (datasheet table 22-2, 22-3) */
#define TW_START_OK 0x08u
#define TW_RESTART_OK 0x10u
#define TW_SLAW_ACK 0x18u
#define TW_DATAW_ACK 0x28u
#define TW_SLAR_ACK 0x40u
#define TW_DATAR_ACK 0x50u
#define TW_DATAR_NACK 0x58u

/* Timer1 counts since t0 (the counter restarts at TWSBR_T1_TOP). */
static uint16_t t1_since(uint16_t t0)
{
    const uint16_t now = TCNT1;
    return (now >= t0) ? (uint16_t)(now - t0) : (uint16_t)(now + TWSBR_T1_TOP + 1u - t0);
}

/* One TWI action; its status (TWSR's upper 5 bits), or 0 if the bus never answered.  The
 * status is read once TWINT is set *and* one byte time (9 SCL periods) has passed: on the
 * chip TWINT comes after that anyway; simavr 1.6 leaves TWINT set and updates TWSR one byte
 * time after the write (docs/hil.md), so reading at TWINT alone would see the last status. */
static uint8_t twi(uint8_t cr)
{
    const uint16_t t0 = TCNT1;
    uint16_t n = 0;
    TWCR = cr;
    while (!(TWCR & (1 << TWINT)) || t1_since(t0) < TWSBR_TWI_BYTE_T1) {
        if (++n > TWI_WAIT_LIMIT) {
            return 0;
        }
    }
    return (uint8_t)(TWSR & 0xF8u);
}

/* One byte out; 1 if acknowledged.  0x18 (SLA+W) and 0x28 (data) are both an ACK of a
 * byte sent: simavr 1.6 reports an acknowledged SLA+W as 0x28. */
static uint8_t twi_send(uint8_t b, uint8_t want)
{
    uint8_t st;
    TWDR = b;
    st = twi(TWI_GO);
    return st == want || (want == TW_SLAW_ACK && st == TW_DATAW_ACK);
}

static void twi_stop(void)
{
    TWCR = (uint8_t)((1 << TWINT) | (1 << TWSTO) | (1 << TWEN));
}

/* START, SLA+W and the register pointer: 1 if the IMU acknowledged all three */
static uint8_t mpu_select(uint8_t reg)
{
    const uint8_t st = twi((uint8_t)(TWI_GO | (1 << TWSTA)));
    return (st == TW_START_OK || st == TW_RESTART_OK) && twi_send((uint8_t)(TWSBR_IMU_ADDR << 1), TW_SLAW_ACK)
           && twi_send(reg, TW_DATAW_ACK);
}

static uint8_t mpu_write(uint8_t reg, uint8_t v)
{
    const uint8_t ok = mpu_select(reg) && twi_send(v, TW_DATAW_ACK);
    twi_stop();
    return ok;
}

/* n bytes from register reg on (the 14 data bytes from ACCEL_XOUT_H, the configuration) */
static uint8_t mpu_read(uint8_t reg, uint8_t *raw, uint8_t n)
{
    uint8_t ok = mpu_select(reg) && twi((uint8_t)(TWI_GO | (1 << TWSTA))) == TW_RESTART_OK
                 && twi_send((uint8_t)((TWSBR_IMU_ADDR << 1) | 1u), TW_SLAR_ACK);
    uint8_t i;
    for (i = 0; ok && i < n; ++i) {
        const uint8_t last = (uint8_t)(i + 1u == n);
        ok = twi((uint8_t)(TWI_GO | (last ? 0 : (1 << TWEA)))) == (last ? TW_DATAR_NACK : TW_DATAR_ACK);
        raw[i] = TWDR;
    }
    twi_stop();
    return ok;
}

#define MPU_CONFIG 0x1Au     /* CONFIG, GYRO_CONFIG, ACCEL_CONFIG */
#define MPU_PWR_MGMT_1 0x6Bu /* 0x40 after a reset: asleep */
#define MPU_WHO_AM_I 0x75u   /* 0x68, whatever AD0 is */
#define MPU_CLKSEL_GYRO_X 0x01u

static uint8_t imu_up;      /* configured since the last failure */
static uint8_t imu_fault;   /* the last reading failed */
static int16_t imu_last[4]; /* gyro_y, acc_x, acc_z, yaw: the last good readings */

static int16_t reading(const uint8_t *raw, uint8_t ofs, uint8_t neg)
{
    const int16_t v = (int16_t)(((uint16_t)raw[ofs] << 8) | raw[ofs + 1u]);
    if (!neg) {
        return v;
    }
    return (v == INT16_MIN) ? INT16_MAX : (int16_t)-v;
}

void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z)
{
    uint8_t raw[14];
    cli();
    *enc_l = enc_count[0];
    *enc_r = enc_count[1];
    sei();
    if (!imu_up) { /* wake on the gyro's PLL, then the low-pass and the ranges of [sensors] */
        imu_up = mpu_write(MPU_PWR_MGMT_1, MPU_CLKSEL_GYRO_X) && mpu_write(MPU_CONFIG, TWSBR_IMU_DLPF)
                 && mpu_write(MPU_CONFIG + 1u, TWSBR_IMU_GYRO_CONFIG) && mpu_write(MPU_CONFIG + 2u, TWSBR_IMU_ACCEL_CONFIG);
    }
    imu_fault = !(imu_up && (mpu_read(0x3Bu, raw, 14u) || mpu_read(0x3Bu, raw, 14u))); /* a bus glitch: once more */
    if (imu_fault) {
        imu_up = 0;
    } else {
        imu_last[0] = reading(raw, TWSBR_IMU_GYRO_OFS, TWSBR_IMU_GYRO_NEG);
        imu_last[1] = reading(raw, TWSBR_IMU_ACCX_OFS, TWSBR_IMU_ACCX_NEG);
        imu_last[2] = reading(raw, TWSBR_IMU_ACCZ_OFS, TWSBR_IMU_ACCZ_NEG);
        imu_last[3] = reading(raw, TWSBR_IMU_YAW_OFS, TWSBR_IMU_YAW_NEG);
    }
    *gyro_y = imu_last[0];
    *acc_x = imu_last[1];
    *acc_z = imu_last[2];
}

uint8_t hal_sensor_fault(void)
{
    return imu_fault;
}

uint8_t hal_imu_verify(void)
{
    uint8_t cfg[3], pwr, who;
    if (!imu_up || !mpu_read(MPU_CONFIG, cfg, 3u) || !mpu_read(MPU_PWR_MGMT_1, &pwr, 1u) || !mpu_read(MPU_WHO_AM_I, &who, 1u)) {
        return 1; /* not answering: hal_sensor_fault() says so on the next reading */
    }
    if (cfg[0] == TWSBR_IMU_DLPF && cfg[1] == TWSBR_IMU_GYRO_CONFIG && cfg[2] == TWSBR_IMU_ACCEL_CONFIG
        && pwr == MPU_CLKSEL_GYRO_X && who == 0x68u) {
        return 1;
    }
    imu_up = 0; /* it reset: configure it again */
    return 0;
}

int16_t hal_yaw_rate(void)
{
    return imu_last[3];
}

void hal_led(uint8_t on)
{
#if TWSBR_LED && TWSBR_PROFILE != TWSBR_PROFILE_HIL
    SET_BIT(TWSBR_LED_PORT, TWSBR_LED_BIT, on);
#else
    (void)on;
#endif
}

/* The watchdog's timeout: the shortest of the chip's at least 3 periods and 60 ms (the loop kicks
 * it once a period, after the tick; the watchdog's oscillator is good to about 10 %). */
#if TWSBR_T_US * 3L <= 60000L
#define TWSBR_WDTO WDTO_60MS
#elif TWSBR_T_US * 3L <= 120000L
#define TWSBR_WDTO WDTO_120MS
#elif TWSBR_T_US * 3L <= 250000L
#define TWSBR_WDTO WDTO_250MS
#elif TWSBR_T_US * 3L <= 500000L
#define TWSBR_WDTO WDTO_500MS
#elif TWSBR_T_US * 3L <= 1000000L
#define TWSBR_WDTO WDTO_1S
#elif TWSBR_T_US * 3L <= 2000000L
#define TWSBR_WDTO WDTO_2S
#else
#define TWSBR_WDTO WDTO_4S /* T <= 1.04858 s (Timer1): 3 T <= 3.2 s */
#endif

/* --- HAL ----------------------------------------------------------------------------- */
void hal_init(int argc, char **argv)
{
    (void)argc;
    (void)argv;
    cli();
    /* Timer1: CTC on OCR1A */
    TCCR1A = 0;
    TCCR1B = (uint8_t)((1 << WGM12) | TWSBR_T1_CS);
    OCR1A = TWSBR_T1_TOP;
    TIMSK1 = (uint8_t)(1 << OCIE1A);
#if TWSBR_HAS_LINK && TWSBR_LINK_KIND == TWSBR_LINK_SERIAL
    /* USART0 8N1; U2X before UBRR0 (simavr latches the rate on UBRR0L) */
    UCSR0A = (uint8_t)(1 << U2X0);
    UBRR0H = (uint8_t)(TWSBR_UBRR >> 8);
    UBRR0L = (uint8_t)TWSBR_UBRR;
    UCSR0C = (uint8_t)((1 << UCSZ01) | (1 << UCSZ00));
    UCSR0B = (uint8_t)((1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0));
#endif
    /* Motors: direction pins out (forward), PWM pins out, inverting fast PWM at clk/8, off (OCR = 255) */
#if TWSBR_DRIVER == TWSBR_DRIVER_PWM_DIR
    TWSBR_L_DIR_DDR |= (uint8_t)(1u << TWSBR_L_DIR_BIT);
    TWSBR_R_DIR_DDR |= (uint8_t)(1u << TWSBR_R_DIR_BIT);
    TWSBR_L_DIR_PORT |= (uint8_t)(1u << TWSBR_L_DIR_BIT);
    TWSBR_R_DIR_PORT |= (uint8_t)(1u << TWSBR_R_DIR_BIT);
#elif TWSBR_DRIVER == TWSBR_DRIVER_PWM_IN1_IN2
    TWSBR_L_IN1_DDR |= (uint8_t)(1u << TWSBR_L_IN1_BIT);
    TWSBR_L_IN2_DDR |= (uint8_t)(1u << TWSBR_L_IN2_BIT);
    TWSBR_R_IN1_DDR |= (uint8_t)(1u << TWSBR_R_IN1_BIT);
    TWSBR_R_IN2_DDR |= (uint8_t)(1u << TWSBR_R_IN2_BIT);
    TWSBR_L_IN1_PORT |= (uint8_t)(1u << TWSBR_L_IN1_BIT);
    TWSBR_R_IN1_PORT |= (uint8_t)(1u << TWSBR_R_IN1_BIT);
#endif
#if TWSBR_DRIVER == TWSBR_DRIVER_DUAL_PWM
    TWSBR_L_IN1_OCR = TWSBR_L_IN2_OCR = TWSBR_R_IN1_OCR = TWSBR_R_IN2_OCR = 255u;
    TWSBR_L_IN1_DDR |= (uint8_t)(1u << TWSBR_L_IN1_BIT);
    TWSBR_L_IN2_DDR |= (uint8_t)(1u << TWSBR_L_IN2_BIT);
    TWSBR_R_IN1_DDR |= (uint8_t)(1u << TWSBR_R_IN1_BIT);
    TWSBR_R_IN2_DDR |= (uint8_t)(1u << TWSBR_R_IN2_BIT);
#else
    TWSBR_L_PWM_OCR = TWSBR_R_PWM_OCR = 255u;
    TWSBR_L_PWM_DDR |= (uint8_t)(1u << TWSBR_L_PWM_BIT);
    TWSBR_R_PWM_DDR |= (uint8_t)(1u << TWSBR_R_PWM_BIT);
#endif
    /* the mode, the clock, then the outputs: no compare output is ever connected to a stopped timer */
#if TWSBR_PWM_TIMER0
    TCCR0A = (uint8_t)((1 << WGM01) | (1 << WGM00));
    TCCR0B = (uint8_t)(1 << CS01);
    TCCR0A = (uint8_t)(TWSBR_TCCR0A_COM | (1 << WGM01) | (1 << WGM00));
#endif
#if TWSBR_PWM_TIMER2
    TCCR2A = (uint8_t)((1 << WGM21) | (1 << WGM20));
    TCCR2B = (uint8_t)(1 << CS21);
    TCCR2A = (uint8_t)(TWSBR_TCCR2A_COM | (1 << WGM21) | (1 << WGM20));
#endif
    TWSBR_PWM_TIMSK = (uint8_t)(1 << TWSBR_PWM_TOIE);
    /* Encoders: pull-ups, the channels' levels now, then their pin-change interrupts */
    TWSBR_ENC_PULLUPS();
    enc_ab[0] = ENC_L_AB();
    enc_ab[1] = ENC_R_AB();
#if defined(TWSBR_PCINT0)
    PCMSK0 = (uint8_t)TWSBR_PCMSK0;
#endif
#if defined(TWSBR_PCINT1)
    PCMSK1 = (uint8_t)TWSBR_PCMSK1;
#endif
#if defined(TWSBR_PCINT2)
    PCMSK2 = (uint8_t)TWSBR_PCMSK2;
#endif
    PCICR = (uint8_t)TWSBR_PCICR;
#if TWSBR_LED && TWSBR_PROFILE != TWSBR_PROFILE_HIL /* the standalone profiles' status LED */
    TWSBR_LED_DDR |= (uint8_t)(1u << TWSBR_LED_BIT);
#endif
    /* TWI 400 kHz */
    TWSR = 0;
    TWBR = (uint8_t)TWSBR_TWBR;
#if TWSBR_HAS_LINK && TWSBR_LINK_KIND == TWSBR_LINK_CAN
    hal_can_init();
#endif
#if TWSBR_HAS_LINK
    { /* a boot counter in the EEPROM: no two boots draw the same nonces */
        boot_salt = (uint16_t)(eeprom_read_word(EEPROM_BOOTS) + 1u);
        eeprom_update_word(EEPROM_BOOTS, boot_salt);
    }
#endif
    wdt_enable(TWSBR_WDTO);
    sei();
}

#if TWSBR_PROFILE == TWSBR_PROFILE_TELEMETRY
void hal_nv_read(uint8_t *p, uint8_t n)
{
    eeprom_read_block(p, EEPROM_NV, n);
}

void hal_nv_write(const uint8_t *p, uint8_t n)
{
    eeprom_update_block(p, EEPROM_NV, n); /* bytes that do not change are not written: no wear */
}
#endif

uint8_t hal_tick(void)
{
    uint8_t t;
    cli();
    t = tick_count;
    tick_count = 0;
    sei();
    return t;
}

void hal_watchdog_kick(void)
{
    wdt_reset();
}

uint8_t hal_reset_cause(void)
{
    return (uint8_t)(reset_cause & 0x0Fu); /* PORF, EXTRF, BORF, WDRF: the TWSBR_RESET_* bits */
}

uint16_t hal_entropy(void)
{
#if TWSBR_HAS_LINK
    return (uint16_t)(TCNT1 ^ (uint16_t)(boot_salt * 40503u)); /* Knuth's multiplicative hash of the boot count */
#else
    return TCNT1;
#endif
}

void hal_idle(void)
{
    cli();
    if (!tick_count && !RX_PENDING()) {
        SMCR = (uint8_t)(1 << SE); /* idle mode (SM2..0 = 0), sleep enabled */
        sei();
        sleep_cpu(); /* woken by the tick, a received byte, a PWM cycle or an encoder edge */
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
    return (ticks >= 0xFFFFu / TWSBR_T1_CYCLES) ? 0xFFFFu : (uint16_t)(ticks * TWSBR_T1_CYCLES);
}

uint16_t hal_isr_cycles_max(void)
{
#if TWSBR_HAS_LINK
    uint8_t t;
    cli();
    t = isr_max_ticks;
    isr_max_ticks = 0;
    sei();
    return (uint16_t)(t * TWSBR_T1_CYCLES);
#else
    return 0;
#endif
}
