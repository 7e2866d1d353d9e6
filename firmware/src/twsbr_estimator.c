/*
 * twsbr_estimator.c - encoders + gyro + accelerometer -> [theta psi dtheta dpsi phi dphi].
 *
 * Every conversion is y = round(x * M / 2^S) with x clamped to the XMAX for
 * which the code generator proved |x| * M < 2^31 (codegen/estimator.py), so no
 * step can overflow; outputs are clamped to the controller's envelope.
 */
#include "twsbr_estimator.h"

#include "twsbr_params.h"
#include "twsbr_q.h"

static int32_t twsbr_clamp_i32(int32_t v, int32_t lim)
{
    return (v > lim) ? lim : ((v < -lim) ? -lim : v);
}

/* round(clamp(x, xmax) * m / 2^s): |x| m < 2^31 by construction */
static int32_t twsbr_scale(int32_t x, int32_t xmax, int32_t m, uint8_t s)
{
    const int32_t p = twsbr_clamp_i32(x, xmax) * m;
    return (s == 0u) ? p : twsbr_rshift_round_q31(p, s);
}

/* wrapping difference of two int16 counters, exact in int32 */
static int32_t twsbr_count_delta(int16_t now, int16_t before)
{
    const uint16_t d = (uint16_t)((uint16_t)now - (uint16_t)before);
    return (d >= 0x8000u) ? (int32_t)d - 65536L : (int32_t)d;
}

/* first-order low-pass y += (x - y) * b, b in Q15; |x - y| < 2^16 keeps the product below 2^31 */
static int32_t twsbr_lowpass(int32_t y, int32_t x, int32_t b)
{
    return y + twsbr_rshift_round_q31(twsbr_clamp_i32(x - y, 65535L) * b, 15u);
}

void twsbr_est_init(twsbr_est_t *e)
{
    e->prev_l = e->prev_r = 0;
    e->sum = e->dif = 0;
    e->dtheta = e->dphi = 0;
    e->psi_hi = 0;
    e->started = 0;
}

void twsbr_est_update(twsbr_est_t *e, int16_t enc_l, int16_t enc_r, int16_t gyro_y, int16_t acc_x, int16_t acc_z,
                      twsbr_state_q_t *x)
{
    const int32_t psi_acc = twsbr_scale(acc_x, TWSBR_EST_PSI_ACC_XMAX, TWSBR_EST_PSI_ACC_M, TWSBR_EST_PSI_ACC_S);
    const int32_t dpsi = twsbr_scale(gyro_y, TWSBR_EST_DPSI_XMAX, TWSBR_EST_DPSI_M, TWSBR_EST_DPSI_S);
    int32_t dl, dr, step, dstep;
    (void)acc_z; /* pitch from acc_x alone (sin psi ~ psi); acc_z kept in the interface for a full atan2 */
    if (!e->started) {
        e->prev_l = enc_l;
        e->prev_r = enc_r;
        e->psi_hi = psi_acc;
        e->started = 1;
    }
    dl = twsbr_count_delta(enc_l, e->prev_l);
    dr = twsbr_count_delta(enc_r, e->prev_r);
    e->prev_l = enc_l;
    e->prev_r = enc_r;
    step = twsbr_clamp_i32(dl + dr, TWSBR_EST_STEP_LIM);
    dstep = twsbr_clamp_i32(dr - dl, TWSBR_EST_DSTEP_LIM);
    e->sum = twsbr_clamp_i32(e->sum + step, TWSBR_EST_SUM_LIM);
    e->dif = twsbr_clamp_i32(e->dif + dstep, TWSBR_EST_DIF_LIM);

    e->dtheta = twsbr_lowpass(e->dtheta, twsbr_scale(step, TWSBR_EST_DTHETA_XMAX, TWSBR_EST_DTHETA_M, TWSBR_EST_DTHETA_S),
                              TWSBR_EST_RATE_B);
    e->dphi = twsbr_lowpass(e->dphi, twsbr_scale(dstep, TWSBR_EST_DPHI_XMAX, TWSBR_EST_DPHI_M, TWSBR_EST_DPHI_S),
                            TWSBR_EST_RATE_B);

    /* complementary filter: integrate the gyro, pull towards the accelerometer */
    e->psi_hi = twsbr_clamp_i32(
        e->psi_hi + twsbr_scale(dpsi, TWSBR_EST_PSI_STEP_XMAX, TWSBR_EST_PSI_STEP_M, TWSBR_EST_PSI_STEP_S), 0x3FFFFFFFL);
    e->psi_hi += twsbr_rshift_round_q31(
        twsbr_rshift_round_q31(twsbr_clamp_i32(psi_acc - e->psi_hi, TWSBR_EST_CF_DIFF_LIM), TWSBR_EST_PSI_EXTRA) *
            TWSBR_EST_CF_C,
        (uint8_t)(15u - TWSBR_EST_PSI_EXTRA));

    x->theta = twsbr_sat_i32_i16(twsbr_scale(e->sum, TWSBR_EST_THETA_XMAX, TWSBR_EST_THETA_M, TWSBR_EST_THETA_S),
                                 TWSBR_LIM_THETA);
    x->phi = twsbr_sat_i32_i16(twsbr_scale(e->dif, TWSBR_EST_PHI_XMAX, TWSBR_EST_PHI_M, TWSBR_EST_PHI_S), TWSBR_LIM_PHI);
    x->dtheta = twsbr_sat_i32_i16(e->dtheta, TWSBR_LIM_DTHETA);
    x->dphi = twsbr_sat_i32_i16(e->dphi, TWSBR_LIM_DPHI);
    x->dpsi = twsbr_sat_i32_i16(dpsi, TWSBR_LIM_DPSI);
    x->psi = twsbr_sat_i32_i16(twsbr_rshift_round_q31(e->psi_hi, TWSBR_EST_PSI_EXTRA), TWSBR_LIM_PSI);
}
