/*
 * fuzz_rt.h - what the runtime's harnesses (fuzz_runtime.c, fuzz_telemetry.c) share: the one
 * runtime instance, the outbox its messages go to (twsbr_link_send), the raw readings the
 * HAL returns (hal_sensors), and |v| without overflow.  The rest of the HAL is
 * firmware/sil/hal_clockless.c and each harness's motors.  Included once per harness.
 */
#ifndef FUZZ_RT_H
#define FUZZ_RT_H

#include "fuzz.h"
#include "twsbr_runtime.h"

#define FUZZ_OUTBOX 16u

static twsbr_rt_t fuzz_rt;
static twsbr_msg_t fuzz_out[FUZZ_OUTBOX]; /* what the runtime sent during the event */
static uint8_t fuzz_n_out;
static int16_t fuzz_sensor[5]; /* enc_l, enc_r, gyro_y, acc_x, acc_z of the tick */

static int32_t fuzz_abs(int32_t v)
{
    return v < 0 ? -v : v;
}

void twsbr_link_send(twsbr_rt_t *rt, const twsbr_msg_t *m)
{
    FUZZ_CHECK(rt == &fuzz_rt, "messages are sent for the runtime instance that makes them");
    FUZZ_CHECK(fuzz_n_out < FUZZ_OUTBOX, "a bounded number of messages per event");
    fuzz_out[fuzz_n_out++] = *m;
}

void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z)
{
    *enc_l = fuzz_sensor[0];
    *enc_r = fuzz_sensor[1];
    *gyro_y = fuzz_sensor[2];
    *acc_x = fuzz_sensor[3];
    *acc_z = fuzz_sensor[4];
}

#endif /* FUZZ_RT_H */
