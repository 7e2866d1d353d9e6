/*
 * fuzz_estimator.c - libFuzzer target: the generated estimator (twsbr_est.c) on arbitrary raw
 * readings and duties (UBSan aborts on any overflow or bad shift).
 *
 * Input: 4 bytes, the calibration's gyro and accelerometer means (int16 little-endian), then
 * records of 15 bytes: enc_l, enc_r, gyro_y, acc_x, acc_z, duty_l, duty_r (int16 LE, the
 * duties clamped to the law's limit) and a hold byte h: the record is held for 1 + h*h/64
 * periods (up to 1017); at most FUZZ_MAX_PERIODS periods per input.
 *
 * Asserts after every period (docs/sensors.md, twsbr_est.h):
 *  - every output is within its envelope, |x_i| <= TWSBR_LIM_*, and the tick sums within
 *    their clamps;
 *  - Kalman: every filter state within the bound the generator proved for it
 *    (TWSBR_EST_Z_MAX); complementary: the pitch integrator within its clamp;
 *  - the steering estimate comes from the wheels' difference and the duties' difference
 *    alone: while both wheels have moved alike and the duties been equal since the start,
 *    phi and dphi stay 0 (also when both step by 2^15 at once: equal is equal).
 */
#include <string.h>

#include "fuzz.h"
#include "twsbr_est.h"
#include "twsbr_params.h"

#define FUZZ_HEAD 4u
#define FUZZ_RECORD 15u
#define FUZZ_MAX_PERIODS 8192L

static int32_t fuzz_abs(int32_t v)
{
    return v < 0 ? -v : v;
}

static int16_t fuzz_duty(int16_t d)
{
    return d > TWSBR_DUTY_LIMIT_Q ? TWSBR_DUTY_LIMIT_Q : (d < -TWSBR_DUTY_LIMIT_Q ? (int16_t)-TWSBR_DUTY_LIMIT_Q : d);
}

static void fuzz_check_limits(const twsbr_est_t *e, const twsbr_state_q_t *x)
{
    FUZZ_CHECK(fuzz_abs(x->theta) <= TWSBR_LIM_THETA, "|theta| <= TWSBR_LIM_THETA");
    FUZZ_CHECK(fuzz_abs(x->psi) <= TWSBR_LIM_PSI, "|psi| <= TWSBR_LIM_PSI");
    FUZZ_CHECK(fuzz_abs(x->dtheta) <= TWSBR_LIM_DTHETA, "|dtheta| <= TWSBR_LIM_DTHETA");
    FUZZ_CHECK(fuzz_abs(x->dpsi) <= TWSBR_LIM_DPSI, "|dpsi| <= TWSBR_LIM_DPSI");
    FUZZ_CHECK(fuzz_abs(x->phi) <= TWSBR_LIM_PHI, "|phi| <= TWSBR_LIM_PHI");
    FUZZ_CHECK(fuzz_abs(x->dphi) <= TWSBR_LIM_DPHI, "|dphi| <= TWSBR_LIM_DPHI");
    FUZZ_CHECK(fuzz_abs(e->sum) <= TWSBR_EST_SUM_LIM, "|ticks_l + ticks_r| <= TWSBR_EST_SUM_LIM");
    FUZZ_CHECK(fuzz_abs(e->dif) <= TWSBR_EST_DIF_LIM, "|ticks_r - ticks_l| <= TWSBR_EST_DIF_LIM");
#if TWSBR_EST_KALMAN
    {
        static const int32_t z_max[TWSBR_EST_STATES] = TWSBR_EST_Z_MAX;
        size_t i;
        for (i = 0; i < TWSBR_EST_STATES; ++i) {
            FUZZ_CHECK(e->z[i] <= z_max[i] && e->z[i] >= -z_max[i], "a filter state within its proven bound");
        }
    }
#else
    FUZZ_CHECK(e->psi_hi <= TWSBR_EST_PSI_HI_LIM && e->psi_hi >= -TWSBR_EST_PSI_HI_LIM,
               "|pitch integrator| <= TWSBR_EST_PSI_HI_LIM");
#endif
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    twsbr_est_t e;
    twsbr_state_q_t x;
    int16_t prev_l, prev_r;
    int alike = 1; /* the wheels have moved alike and the duties been equal since the start */
    long periods = 0;
    size_t i;
    if (size < FUZZ_HEAD + FUZZ_RECORD) {
        return 0;
    }
    {
        const twsbr_raw_t first = {(int16_t)fuzz_rd16(&data[FUZZ_HEAD]), (int16_t)fuzz_rd16(&data[FUZZ_HEAD + 2u]), 0, 0, 0};
        twsbr_est_start(&e, &first, (int16_t)fuzz_rd16(&data[0]), (int16_t)fuzz_rd16(&data[2]));
        prev_l = first.enc_l;
        prev_r = first.enc_r;
    }
    memset(&x, 0, sizeof x);
    for (i = FUZZ_HEAD; i + FUZZ_RECORD <= size && periods < FUZZ_MAX_PERIODS; i += FUZZ_RECORD) {
        const twsbr_raw_t r = {(int16_t)fuzz_rd16(&data[i]), (int16_t)fuzz_rd16(&data[i + 2u]), (int16_t)fuzz_rd16(&data[i + 4u]),
                               (int16_t)fuzz_rd16(&data[i + 6u]), (int16_t)fuzz_rd16(&data[i + 8u])};
        const int16_t duty_l = fuzz_duty((int16_t)fuzz_rd16(&data[i + 10u]));
        const int16_t duty_r = fuzz_duty((int16_t)fuzz_rd16(&data[i + 12u]));
        const long hold = 1L + (long)data[i + 14u] * data[i + 14u] / 64;
        long k;
        for (k = 0; k < hold && periods < FUZZ_MAX_PERIODS; ++k, ++periods) {
            const uint16_t dl = (uint16_t)((uint16_t)r.enc_l - (uint16_t)prev_l);
            const uint16_t dr = (uint16_t)((uint16_t)r.enc_r - (uint16_t)prev_r);
            alike = alike && dl == dr && duty_l == duty_r; /* equal increments: their difference is 0, even at 2^15 */
            twsbr_est_applied(&e, duty_l, duty_r);
            twsbr_est_update(&e, &r, &x);
            fuzz_check_limits(&e, &x);
            if (alike) {
                FUZZ_CHECK(x.phi == 0 && x.dphi == 0, "alike wheels and equal duties keep phi and dphi at 0");
            }
            prev_l = r.enc_l;
            prev_r = r.enc_r;
        }
    }
    return 0;
}
