/*
 * est_hold - the firmware's estimator with one set of raw readings held for many periods
 * (test tool, built with ASan + UBSan: any overflow aborts).
 * argv: periods enc_l enc_r gyro_y acc_x acc_z.  The estimator starts as from a calibration
 * on the same readings; stdout: "psi <min> <max> <last>" of the estimate over the second
 * half of the periods.
 */
#include <stdio.h>
#include <stdlib.h>

#include "twsbr_est.h"

int main(int argc, char **argv)
{
    twsbr_est_t e;
    twsbr_state_q_t x;
    long n, k;
    int16_t r[5];
    int i, lo = 32767, hi = -32768;
    if (argc != 7) {
        fprintf(stderr, "usage: est_hold periods enc_l enc_r gyro_y acc_x acc_z\n");
        return 2;
    }
    n = atol(argv[1]);
    for (i = 0; i < 5; ++i) {
        r[i] = (int16_t)atoi(argv[2 + i]);
    }
    {
        const twsbr_raw_t raw = {r[0], r[1], r[2], r[3], r[4]};
        twsbr_est_start(&e, &raw, r[2], r[3]);
    }
    for (k = 0; k < n; ++k) {
        const twsbr_raw_t raw = {r[0], r[1], r[2], r[3], r[4]};
        twsbr_est_applied(&e, 0, 0);
        twsbr_est_update(&e, &raw, &x);
        if (k >= n / 2) {
            lo = x.psi < lo ? x.psi : lo;
            hi = x.psi > hi ? x.psi : hi;
        }
    }
    printf("psi %d %d %d\n", lo, hi, x.psi);
    return 0;
}
