/* hal_sil.c - the HAL of the in-process firmware: no hardware and no clock.  The harness
 * is the only source of time (lockstep), step durations read 0, motors are the commands. */
#include "twsbr_hal.h"

void hal_init(int argc, char **argv)
{
    (void)argc;
    (void)argv;
}

uint8_t hal_tick(void)
{
    return 0;
}

void hal_idle(void)
{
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

int16_t hal_link_read(void)
{
    return -1;
}

void hal_link_write(const uint8_t *p, uint8_t n)
{
    (void)p;
    (void)n;
}

void hal_motors(int16_t duty_l, int16_t duty_r)
{
    (void)duty_l;
    (void)duty_r;
}

void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z)
{
    *enc_l = *enc_r = *gyro_y = *acc_x = *acc_z = 0;
}
