/*
 * twsbr_calib.c - the boot calibration (plant/estimators.py Calibration is its reference).
 *
 * 2^TWSBR_CAL_LOG2 readings of a robot held still are summed (int32: at most 2^12 int16
 * readings, so no overflow) and their rounded means are the gyro's bias and the
 * accelerometer's pitch the estimator starts from.  Stillness: the encoders do not move
 * and the gyro and accelerometer stay within TWSBR_CAL_GYRO_RANGE / TWSBR_CAL_ACC_RANGE
 * (max - min); otherwise the calibration restarts from the reading that moved.
 */
#include "twsbr_calib.h"

#include "twsbr_params.h"
#include "twsbr_q.h"

static void restart(twsbr_cal_t *c, const twsbr_raw_t *r)
{
    c->gyro_sum = c->gyro_lo = c->gyro_hi = r->gyro_y;
    c->acc_sum = c->acc_lo = c->acc_hi = r->acc_x;
    c->enc_l = r->enc_l;
    c->enc_r = r->enc_r;
    c->n = 1;
}

void twsbr_cal_init(twsbr_cal_t *c)
{
    c->n = 0;
    c->done = 0;
    c->gyro_mean = c->acc_mean = 0;
}

static int16_t min16(int16_t a, int16_t b)
{
    return (a < b) ? a : b;
}

static int16_t max16(int16_t a, int16_t b)
{
    return (a > b) ? a : b;
}

uint8_t twsbr_cal_feed(twsbr_cal_t *c, const twsbr_raw_t *r)
{
    if (c->done) {
        return 1u;
    }
    if (c->n == 0u) {
        restart(c, r);
    } else {
        const int16_t glo = min16(c->gyro_lo, r->gyro_y), ghi = max16(c->gyro_hi, r->gyro_y);
        const int16_t alo = min16(c->acc_lo, r->acc_x), ahi = max16(c->acc_hi, r->acc_x);
        /* ranges in int32: the difference of two int16 need not fit one */
        if (r->enc_l != c->enc_l || r->enc_r != c->enc_r || (int32_t)ghi - glo > TWSBR_CAL_GYRO_RANGE
            || (int32_t)ahi - alo > TWSBR_CAL_ACC_RANGE) {
            restart(c, r);
        } else {
            c->gyro_lo = glo;
            c->gyro_hi = ghi;
            c->acc_lo = alo;
            c->acc_hi = ahi;
            c->gyro_sum += r->gyro_y;
            c->acc_sum += r->acc_x;
            ++c->n;
        }
    }
    if (c->n == ((uint16_t)1u << TWSBR_CAL_LOG2)) {
#if TWSBR_CAL_LOG2 > 0
        c->gyro_mean = (int16_t)twsbr_rshift_round_q31(c->gyro_sum, TWSBR_CAL_LOG2);
        c->acc_mean = (int16_t)twsbr_rshift_round_q31(c->acc_sum, TWSBR_CAL_LOG2);
#else
        c->gyro_mean = (int16_t)c->gyro_sum;
        c->acc_mean = (int16_t)c->acc_sum;
#endif
        c->done = 1u;
    }
    return c->done;
}
