/*
 * hal_board_avr - the AVR HAL (firmware/hal/avr/hal_avr.c) driven over its own link,
 * for the virtual board's tests.  Requests on USART0 (1 Mbaud, as hal_init sets it):
 *
 *   'S'                        -> 'S' enc_l enc_r gyro_y acc_x acc_z fault   (hal_sensors,
 *                                                                       hal_sensor_fault: u8)
 *   'M' duty_l duty_r          -> 'M'                                  (hal_motors)
 *   'W' addr value             -> 'W'   (write an I/O register, data address < 0x100:
 *                                         for tests that misuse a timer)
 *
 * int16 little-endian.  Requests instead of the period tick, so that a test decides
 * when the firmware samples (after the encoder edges of a period, for instance).  The pins,
 * the IMU mapping and the decoding are those of the twsbr_board.h it is built with.
 */
#include "twsbr_hal.h"

static uint8_t get(void)
{
    int16_t c;
    while ((c = hal_link_read()) < 0) {
        if (hal_tick()) { /* unused here, but a pending tick keeps hal_idle awake */
            hal_watchdog_kick();
        }
        hal_idle();
    }
    return (uint8_t)c;
}

static int16_t get16(void)
{
    const uint8_t lo = get();
    return (int16_t)(lo | ((uint16_t)get() << 8));
}

static void put16(uint8_t *p, int16_t v)
{
    p[0] = (uint8_t)((uint16_t)v & 0xFFu);
    p[1] = (uint8_t)((uint16_t)v >> 8);
}

int main(void)
{
    hal_init(0, 0);
    for (;;) {
        const uint8_t c = get();
        if (c == 'S') {
            int16_t enc_l, enc_r, gyro_y, acc_x, acc_z;
            uint8_t rec[12];
            hal_sensors(&enc_l, &enc_r, &gyro_y, &acc_x, &acc_z);
            rec[0] = 'S';
            put16(rec + 1, enc_l);
            put16(rec + 3, enc_r);
            put16(rec + 5, gyro_y);
            put16(rec + 7, acc_x);
            put16(rec + 9, acc_z);
            rec[11] = hal_sensor_fault();
            hal_link_write(rec, sizeof rec);
        } else if (c == 'M') {
            const int16_t duty_l = get16();
            const int16_t duty_r = get16();
            hal_motors(duty_l, duty_r);
            hal_link_write(&c, 1);
        } else if (c == 'W') {
            const uint8_t addr = get();
            *(volatile uint8_t *)(uintptr_t)addr = get();
            hal_link_write(&c, 1);
        }
    }
}
