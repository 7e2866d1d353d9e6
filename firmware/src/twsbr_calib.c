/*
 * twsbr_calib.c - the boot calibration (plant/estimators.py Calibration is its reference).
 *
 * 2^TWSBR_CAL_LOG2 readings of a robot held still are summed (int32: at most 2^12 int16
 * readings, so no overflow) and their rounded means are the gyro's bias and the
 * accelerometer's pitch the estimator starts from.  Stillness: the encoders do not move
 * and the gyro and accelerometer stay within TWSBR_CAL_GYRO_RANGE / TWSBR_CAL_ACC_RANGE
 * (max - min); otherwise the calibration restarts from the reading that moved.  The two
 * readings go through one loop (index TWSBR_CAL_GYRO, TWSBR_CAL_ACC): the code is the
 * same for both, and the standalone image is counted in bytes.
 */
#include "twsbr_calib.h"

#include "twsbr_params.h"
#include "twsbr_q.h"

void twsbr_cal_init(twsbr_cal_t *c)
{
    c->n = 0;
    c->done = 0;
    c->mean[0] = c->mean[1] = 0;
}

uint8_t twsbr_cal_feed(twsbr_cal_t *c, const twsbr_raw_t *r)
{
    const int16_t v[2] = {r->gyro_y, r->acc_x};
    int16_t lo[2], hi[2];
    uint8_t i, moved;
    if (c->done) {
        return 1u;
    }
    moved = (uint8_t)(c->n == 0u || r->enc_l != c->enc[0] || r->enc_r != c->enc[1]);
    for (i = 0; i < 2u; ++i) {
        lo[i] = (v[i] < c->lo[i]) ? v[i] : c->lo[i];
        hi[i] = (v[i] > c->hi[i]) ? v[i] : c->hi[i];
        /* ranges in int32: the difference of two int16 need not fit one */
        if ((int32_t)hi[i] - lo[i] > (i == TWSBR_CAL_GYRO ? TWSBR_CAL_GYRO_RANGE : TWSBR_CAL_ACC_RANGE)) {
            moved = 1;
        }
    }
    for (i = 0; i < 2u; ++i) {
        if (moved) { /* restart from this reading */
            c->sum[i] = c->lo[i] = c->hi[i] = v[i];
        } else {
            c->lo[i] = lo[i];
            c->hi[i] = hi[i];
            c->sum[i] += v[i];
        }
    }
    if (moved) {
        c->enc[0] = r->enc_l;
        c->enc[1] = r->enc_r;
        c->n = 1;
    } else {
        ++c->n;
    }
    if (c->n == ((uint16_t)1u << TWSBR_CAL_LOG2)) {
        for (i = 0; i < 2u; ++i) {
#if TWSBR_CAL_LOG2 > 0
            c->mean[i] = (int16_t)twsbr_rshift_round_q31(c->sum[i], TWSBR_CAL_LOG2);
#else
            c->mean[i] = (int16_t)c->sum[i];
#endif
        }
        c->done = 1u;
    }
    return c->done;
}
