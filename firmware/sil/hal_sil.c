/* hal_sil.c - the HAL of the in-process firmware: hal_clockless.c (no hardware, no clock: the
 * harness is the only source of time), and motors and sensors that are the commands and
 * the samples of the link. */
#include "twsbr_hal.h"

void hal_motors(int16_t duty_l, int16_t duty_r)
{
    (void)duty_l;
    (void)duty_r;
}

void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z)
{
    *enc_l = *enc_r = *gyro_y = *acc_x = *acc_z = 0;
}
