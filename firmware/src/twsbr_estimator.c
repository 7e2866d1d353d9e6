/*
 * twsbr_estimator.c - encoders + gyro + accelerometer -> [theta psi dtheta dpsi phi dphi].
 *
 * Every conversion is y = round(x * M / 2^S) with int16 x and M (the product
 * always fits int32, codegen/estimator.py (twsbr.codegen.estimator) chooses M and S); the tick counters
 * are int16 and clamped, the outputs clamped to the controller's envelope.
 * Speed does not matter here (a few hundred cycles), flash does: the helpers
 * are shared functions, not inlined.
 */
#include "twsbr_estimator.h"

#include "twsbr_params.h"
#include "twsbr_q.h"

#if defined(__GNUC__)
#define TWSBR_SHARED __attribute__((noinline))
#else
#define TWSBR_SHARED
#endif

static TWSBR_SHARED int16_t twsbr_sat(int32_t v, int16_t lim)
{
    return twsbr_sat_i32_i16(v, lim);
}

static int16_t twsbr_add_sat(int16_t a, int16_t b, int16_t lim)
{
    return twsbr_sat((int32_t)a + b, lim);
}

/* clamp an int32 to +-lim (saturating: never wraps) */
static int32_t twsbr_clamp_i32(int32_t v, int32_t lim)
{
    return (v > lim) ? lim : ((v < -lim) ? -lim : v);
}

/* round(x * m / 2^s), s >= 1 */
static TWSBR_SHARED int32_t twsbr_scale(int16_t x, int16_t m, uint8_t s)
{
    return twsbr_rshift_round_q31(twsbr_mul_q(x, m), s);
}

/* wrapping difference of two int16 counters, as the int16 it is modulo 2^16 */
static int16_t twsbr_count_delta(int16_t now, int16_t before)
{
    const uint16_t d = (uint16_t)((uint16_t)now - (uint16_t)before);
    return (d >= 0x8000u) ? (int16_t)-(int16_t)(uint16_t)(0u - d) : (int16_t)d;
}

/* first-order low-pass y += (x - y) * b, b in Q15 */
static TWSBR_SHARED int16_t twsbr_lowpass(int16_t y, int32_t x, int16_t b)
{
    const int16_t e = twsbr_sat(x - y, 32767);
    return twsbr_sat((int32_t)y + twsbr_scale(e, b, 15u), 32767);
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
    const int32_t psi_acc = twsbr_scale(acc_x, TWSBR_EST_PSI_ACC_M, TWSBR_EST_PSI_ACC_S);
    const int16_t dpsi = twsbr_sat(twsbr_scale(gyro_y, TWSBR_EST_DPSI_M, TWSBR_EST_DPSI_S), TWSBR_LIM_DPSI);
    int16_t dl, dr, step, dstep;
    (void)acc_z; /* pitch from acc_x alone (sin psi ~ psi); acc_z stays in the interface for a full atan2 */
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
    step = twsbr_add_sat(dl, dr, TWSBR_EST_STEP_LIM);
    dstep = twsbr_sat((int32_t)dr - dl, TWSBR_EST_DSTEP_LIM); /* in int32: -dl does not fit int16 for dl = -2^15 */
    e->sum = twsbr_add_sat(e->sum, step, TWSBR_EST_SUM_LIM);
    e->dif = twsbr_add_sat(e->dif, dstep, TWSBR_EST_DIF_LIM);
    e->dtheta = twsbr_lowpass(e->dtheta, twsbr_scale(step, TWSBR_EST_DTHETA_M, TWSBR_EST_DTHETA_S), TWSBR_EST_RATE_B);
    e->dphi = twsbr_lowpass(e->dphi, twsbr_scale(dstep, TWSBR_EST_DPHI_M, TWSBR_EST_DPHI_S), TWSBR_EST_RATE_B);

    /* complementary filter: integrate the gyro, pull towards the accelerometer by T/filter_tau;
     * the integrator stays inside the envelope (the bounds are proven in twsbr_params.h) */
    e->psi_hi += twsbr_scale(dpsi, TWSBR_EST_PSI_STEP_M, TWSBR_EST_PSI_STEP_S);
    e->psi_hi += twsbr_scale(twsbr_sat(twsbr_rshift_round_q31(psi_acc - e->psi_hi, TWSBR_EST_PSI_EXTRA), 32767),
                             TWSBR_EST_CF_C, (uint8_t)(15u - TWSBR_EST_PSI_EXTRA));
    e->psi_hi = twsbr_clamp_i32(e->psi_hi, TWSBR_EST_PSI_HI_LIM);

    x->theta = twsbr_sat(twsbr_scale(e->sum, TWSBR_EST_THETA_M, TWSBR_EST_THETA_S), TWSBR_LIM_THETA);
    x->phi = twsbr_sat(twsbr_scale(e->dif, TWSBR_EST_PHI_M, TWSBR_EST_PHI_S), TWSBR_LIM_PHI);
    x->dtheta = twsbr_sat(e->dtheta, TWSBR_LIM_DTHETA);
    x->dphi = twsbr_sat(e->dphi, TWSBR_LIM_DPHI);
    x->dpsi = dpsi;
    x->psi = twsbr_sat(twsbr_rshift_round_q31(e->psi_hi, TWSBR_EST_PSI_EXTRA), TWSBR_LIM_PSI);
}
