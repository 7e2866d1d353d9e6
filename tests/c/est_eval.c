/*
 * est_eval - run the generated estimator over a sequence of records (test tool).
 *
 * stdin:  records of 8 int16 (native byte order), op then 7 values:
 *           op 0: start   enc_l enc_r gyro_y acc_x acc_z gyro_mean acc_mean
 *           op 1: period  enc_l enc_r gyro_y acc_x acc_z duty_l duty_r
 *                 (the duties the motors got over the last period, then this period's readings)
 * stdout: for each period, 6 int16: theta psi dtheta dpsi phi dphi
 */
#include <stdio.h>

#include "twsbr_est.h"

int main(void)
{
    twsbr_est_t e;
    int16_t in[8];
    int started = 0;
    while (fread(in, sizeof in, 1, stdin) == 1) {
        const twsbr_raw_t r = {in[1], in[2], in[3], in[4], in[5]};
        if (in[0] == 0) {
            twsbr_est_start(&e, &r, in[6], in[7]);
            started = 1;
        } else if (started) {
            twsbr_state_q_t x;
            int16_t out[6];
            twsbr_est_applied(&e, in[6], in[7]);
            twsbr_est_update(&e, &r, &x);
            out[0] = x.theta;
            out[1] = x.psi;
            out[2] = x.dtheta;
            out[3] = x.dpsi;
            out[4] = x.phi;
            out[5] = x.dphi;
            if (fwrite(out, sizeof out, 1, stdout) != 1) {
                return 1;
            }
        } else {
            return 2; /* a period before any start */
        }
    }
    return 0;
}
