/* twsbr_calib.h - the boot calibration: gyro bias and pitch, averaged while the robot is still. */
#ifndef TWSBR_CALIB_H
#define TWSBR_CALIB_H

#include <stdint.h>

#include "twsbr_est.h"

/* The two averaged readings, by index: the gyro's pitch rate and the accelerometer's acc_x. */
#define TWSBR_CAL_GYRO 0
#define TWSBR_CAL_ACC 1

typedef struct {
    int32_t sum[2];      /* gyro_y, acc_x over the readings since the last (re)start */
    int16_t lo[2], hi[2]; /* their range */
    int16_t enc[2];      /* the counters at the start: any tick is motion */
    uint16_t n;          /* readings averaged so far */
    int16_t mean[2];     /* the result, once n = 2^TWSBR_CAL_LOG2: gyro_mean, acc_mean */
    uint8_t done;
} twsbr_cal_t;

void twsbr_cal_init(twsbr_cal_t *c);

/* One reading.  Returns 1 on the reading that completes the calibration (and on every one
 * after); a reading that moved restarts it from that reading. */
uint8_t twsbr_cal_feed(twsbr_cal_t *c, const twsbr_raw_t *r);

#endif /* TWSBR_CALIB_H */
