/*
 * fuzz_estimator.c - libFuzzer target: the fixed-point state estimator on arbitrary raw
 * readings (UBSan aborts on any overflow or bad shift).
 *
 * Input: records of 11 bytes: enc_l, enc_r, gyro_y, acc_x, acc_z (int16 little-endian)
 * and a hold byte h: the reading is held for 1 + h*h/64 periods (long runs of one reading:
 * up to 1017 periods, 20 time constants of the pitch filter); at most FUZZ_MAX_PERIODS
 * periods per input.
 *
 * Asserts after every period (docs/sensors.md, twsbr_estimator.h, twsbr_params.h):
 *  - every output is within its envelope, |x_i| <= TWSBR_LIM_*, and the accumulators
 *    within their clamps (tick sums, the pitch integrator);
 *  - theta and phi come from the wheels' motion alone: the first period (counters only
 *    latched) gives 0 and 0, still encoders keep both, equal motion of the two wheels
 *    keeps phi, opposite motion keeps theta (a counter step of exactly 2^15 is ambiguous
 *    and excluded).
 */
#include <string.h>

#include "fuzz.h"
#include "twsbr_estimator.h"
#include "twsbr_params.h"

#define FUZZ_RECORD 11u
#define FUZZ_MAX_PERIODS 8192L

static int32_t fuzz_abs(int32_t v)
{
    return v < 0 ? -v : v;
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
    FUZZ_CHECK(e->psi_hi <= TWSBR_EST_PSI_HI_LIM && e->psi_hi >= -TWSBR_EST_PSI_HI_LIM,
               "|pitch integrator| <= TWSBR_EST_PSI_HI_LIM");
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    twsbr_est_t e;
    twsbr_state_q_t x;
    int16_t prev_l = 0, prev_r = 0, theta = 0, phi = 0;
    long periods = 0;
    size_t i;
    twsbr_est_init(&e);
    memset(&x, 0, sizeof x);
    for (i = 0; i + FUZZ_RECORD <= size && periods < FUZZ_MAX_PERIODS; i += FUZZ_RECORD) {
        const int16_t enc_l = (int16_t)fuzz_rd16(&data[i]), enc_r = (int16_t)fuzz_rd16(&data[i + 2u]);
        const int16_t gyro_y = (int16_t)fuzz_rd16(&data[i + 4u]), acc_x = (int16_t)fuzz_rd16(&data[i + 6u]);
        const int16_t acc_z = (int16_t)fuzz_rd16(&data[i + 8u]);
        const long hold = 1L + (long)data[i + 10u] * data[i + 10u] / 64;
        long k;
        for (k = 0; k < hold && periods < FUZZ_MAX_PERIODS; ++k, ++periods) {
            /* the wheels' motion this period, modulo 2^16 (0 in the first: nothing to compare with) */
            const uint16_t dl = periods ? (uint16_t)((uint16_t)enc_l - (uint16_t)prev_l) : 0u;
            const uint16_t dr = periods ? (uint16_t)((uint16_t)enc_r - (uint16_t)prev_r) : 0u;
            twsbr_est_update(&e, enc_l, enc_r, gyro_y, acc_x, acc_z, &x);
            fuzz_check_limits(&e, &x);
            if (dl == 0u && dr == 0u) {
                FUZZ_CHECK(x.theta == theta && x.phi == phi, "still encoders keep theta and phi");
            }
            if (dl == dr) {
                FUZZ_CHECK(x.phi == phi, "equal motion of both wheels keeps phi");
            }
            if ((uint16_t)(dl + dr) == 0u && dl != 0x8000u) {
                FUZZ_CHECK(x.theta == theta, "opposite motion of the wheels keeps theta");
            }
            prev_l = enc_l;
            prev_r = enc_r;
            theta = x.theta;
            phi = x.phi;
        }
    }
    return 0;
}
