/*
 * twsbr_hal.h - the hardware abstraction every target implements.
 *
 * Implementations: hal/avr (ATmega328P / Arduino Uno), hal/host (Linux: a pty,
 * a TCP socket or slcan for the link, a monotonic clock for the period) and
 * hal/cortexm (LM3S6965, Cortex-M3).  The runtime and the generated controller
 * never touch hardware except through these functions.
 */
#ifndef TWSBR_HAL_H
#define TWSBR_HAL_H

#include <stdint.h>

#define TWSBR_LINK_SERIAL 0u
#define TWSBR_LINK_CAN 1u

/* Build profiles (-DTWSBR_PROFILE=n; codegen/build.py PROFILES, docs/board.md):
 *   hil         the HIL firmware: lockstep, real-time and standalone modes over the link
 *   standalone  sensors -> estimator -> law -> PWM; arms itself; no link code at all
 *   telemetry   standalone+telemetry: standalone, plus telemetry out and commands in */
#define TWSBR_PROFILE_HIL 0
#define TWSBR_PROFILE_STANDALONE 1
#define TWSBR_PROFILE_TELEMETRY 2
#if !defined(TWSBR_PROFILE)
#define TWSBR_PROFILE TWSBR_PROFILE_HIL
#endif
#define TWSBR_HAS_LINK (TWSBR_PROFILE != TWSBR_PROFILE_STANDALONE)

/* Set the hardware up; a HAL that is configured on the command line (hal/host) reads
 * main's arguments, the others ignore them. */
void hal_init(int argc, char **argv);

/* The periods T (TWSBR_T_US) of the hardware timer that passed since the last call that
 * returned non-zero (saturating at 255), 0 if none: more than 1 is a period the loop missed.  A
 * HAL without a real-time clock (hal/host) never reports more than 1. */
uint8_t hal_tick(void);

/* The period ran: restart the watchdog (AVR: about 60 ms; a loop that stops resets the chip).
 * A HAL without one does nothing. */
void hal_watchdog_kick(void);

/* Why the chip last reset: TWSBR_RESET_* bits of twsbr_proto.h (the AVR's MCUSR, saved before
 * anything else runs); power-on where nothing else is known. */
uint8_t hal_reset_cause(void);

/* Bits that differ between boots and with the moment of the call (the firmware's nonces). */
uint16_t hal_entropy(void);

/* Wait for something to do: an interrupt, a received byte or the next tick. */
void hal_idle(void);

/* Free-running cycle counter and its conversion to CPU cycles (host: ns). */
uint16_t hal_cycles_now(void);
uint16_t hal_cycles_since(uint16_t start);

/* Longest interrupt handler seen since the last call, in CPU cycles (host: 0). */
uint16_t hal_isr_cycles_max(void);

/* Which link this build/run uses: TWSBR_LINK_SERIAL or TWSBR_LINK_CAN.  A target
 * whose link is fixed at build time defines TWSBR_LINK_KIND, and the other link's
 * code drops out of the image. */
#if defined(TWSBR_LINK_KIND)
#define hal_link_kind() ((uint8_t)(TWSBR_LINK_KIND))
#else
uint8_t hal_link_kind(void);
#endif

/* Serial link: next received byte or -1; blocking write of n bytes. */
int16_t hal_link_read(void);
void hal_link_write(const uint8_t *p, uint8_t n);

/* CAN link: 1 and a frame if one was received; send one frame.  A build whose link
 * is fixed to serial has no CAN controller: these fold away there. */
#if defined(TWSBR_LINK_KIND) && TWSBR_LINK_KIND == TWSBR_LINK_SERIAL
static inline uint8_t hal_can_read(uint16_t *id, uint8_t data[8], uint8_t *dlc)
{
    (void)id;
    (void)data;
    (void)dlc;
    return 0;
}

static inline void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    (void)id;
    (void)data;
    (void)dlc;
}
#else
uint8_t hal_can_read(uint16_t *id, uint8_t data[8], uint8_t *dlc);
void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc);
#endif

/* Motors: signed PWM duty per wheel in Q(TWSBR_DUTY_FRAC) PWM steps (the controller's
 * output), |duty| <= TWSBR_DUTY_LIMIT_Q; 0 is off.  A HAL whose PWM is coarser than
 * that dithers between neighbouring steps inside the period, so that the average
 * over the period is the commanded duty. */
void hal_motors(int16_t duty_l, int16_t duty_r);

/* Raw sensors for standalone running: wrapping encoder counters, MPU-6050 style
 * pitch-rate gyro and accelerometer (docs/sensors.md has the conventions). */
void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z);

/* The boards of the standalone profiles (hal/avr) also have: 1 if the last hal_sensors()
 * could not read the IMU (its readings are the last good ones); the yaw-rate gyro of that
 * reading (the axis along the body's up, for board-check); the status LED; and a read-back of
 * the IMU's configuration and WHO_AM_I: 0 if they are not what hal_sensors() wrote (the chip
 * reset: it is configured again on the next hal_sensors()), 1 otherwise (also when it did not
 * answer: hal_sensor_fault() says that). */
uint8_t hal_sensor_fault(void);
int16_t hal_yaw_rate(void);
void hal_led(uint8_t on);
uint8_t hal_imu_verify(void);

/* The standalone+telemetry image's record in non-volatile memory (hal/avr: the EEPROM after the
 * boot counter; it survives resets and, through a bootloader, flashing): n bytes at most
 * TWSBR_NV_SIZE.  An erased record reads 0xFF.  Written only on a board-check's verdict. */
#define TWSBR_NV_SIZE 8u
void hal_nv_read(uint8_t *p, uint8_t n);
void hal_nv_write(const uint8_t *p, uint8_t n);

#endif /* TWSBR_HAL_H */
