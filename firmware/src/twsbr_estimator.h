/* twsbr_estimator.h - raw sensors -> controller state, in fixed point (docs/sensors.md). */
#ifndef TWSBR_ESTIMATOR_H
#define TWSBR_ESTIMATOR_H

#include <stdint.h>

#include "twsbr_ctrl.h"

typedef struct {
    int16_t prev_l, prev_r; /* last encoder counters */
    int16_t sum, dif;       /* accumulated ticks_l + ticks_r, ticks_r - ticks_l (clamped) */
    int16_t dtheta, dphi;   /* low-passed rates, Q of the state */
    int32_t psi_hi;         /* pitch integrator, Q(TWSBR_EST_PSI_HI_FRAC) */
    uint8_t started;
} twsbr_est_t;

void twsbr_est_init(twsbr_est_t *e);

/* One period: update from raw readings, write the state estimate.  The first
 * call only latches the counters and the accelerometer's pitch. */
void twsbr_est_update(twsbr_est_t *e, int16_t enc_l, int16_t enc_r, int16_t gyro_y, int16_t acc_x, int16_t acc_z,
                      twsbr_state_q_t *x);

#endif /* TWSBR_ESTIMATOR_H */
