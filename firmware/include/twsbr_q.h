/*
 * twsbr_q.h - fixed-point kernels of the generated controller.
 *
 * Q-format notation: a value v stored in Qn is the integer round(v * 2^n).
 * Every kernel states its scaling and what happens on overflow.  No kernel
 * shifts a negative value (implementation-defined for >>, undefined for << in
 * C99); rounding is explicit and symmetric (half away from zero), matching the
 * Python reference of codegen/laws.py.
 */
#ifndef TWSBR_Q_H
#define TWSBR_Q_H

#include <stdint.h>

/* Clamp an int16 input to +-lim (lim >= 0).  Saturating: never wraps. */
static inline int16_t twsbr_clamp_i16(int16_t v, int16_t lim)
{
    if (v > lim) {
        return lim;
    }
    if (v < (int16_t)-lim) {
        return (int16_t)-lim;
    }
    return v;
}

/* Q(a) -> Q(a - n) with round half away from zero, 0 < n < 31.  Exact for every
 * v > INT32_MIN (the addition is done in uint32); callers' interval bounds keep
 * |v| < 2^31 - 1. */
static inline int32_t twsbr_rshift_round_q31(int32_t v, uint8_t n)
{
    const uint32_t half = (uint32_t)1 << (n - 1u);
    if (v >= 0) {
        return (int32_t)(((uint32_t)v + half) >> n);
    }
    return -(int32_t)(((uint32_t)(-v) + half) >> n);
}

/* Saturating narrow of an int32 to +-lim (lim <= 32767): the wheel duty clamp. */
static inline int16_t twsbr_sat_i32_i16(int32_t v, int16_t lim)
{
    if (v > (int32_t)lim) {
        return lim;
    }
    if (v < -(int32_t)lim) {
        return (int16_t)-lim;
    }
    return (int16_t)v;
}

/* Signed 16 x 16 -> 32 product.  Exact: |a * b| <= 2^30 always fits. */
static inline int32_t twsbr_mul_q(int16_t a, int16_t b)
{
    return (int32_t)a * (int32_t)b;
}

/* Q15 "one": the switching functions return int32 in [-TWSBR_Q15_ONE, TWSBR_Q15_ONE]. */
#define TWSBR_Q15_ONE ((int32_t)32768)

/* sgn(s) in Q15: exactly -1, 0 or +1. */
static inline int32_t twsbr_sgn_q15(int32_t s)
{
    return (s > 0) ? TWSBR_Q15_ONE : ((s < 0) ? -TWSBR_Q15_ONE : 0);
}

/* sat(sigma) in Q15 for sigma = s/Delta in Q(n), n >= 15: saturating clamp to [-1, 1]. */
static inline int32_t twsbr_sat_q15(int32_t sigma, uint8_t n)
{
    int32_t r = (n > 15u) ? twsbr_rshift_round_q31(sigma, (uint8_t)(n - 15u)) : sigma;
    if (r > TWSBR_Q15_ONE) {
        return TWSBR_Q15_ONE;
    }
    if (r < -TWSBR_Q15_ONE) {
        return -TWSBR_Q15_ONE;
    }
    return r;
}

/* |sigma| in Q(n) -> Q(m), m <= n, saturated at cap.  Used by tanh and cont. */
static inline uint32_t twsbr_abs_to_q(int32_t sigma, uint8_t n, uint8_t m, uint32_t cap)
{
    uint32_t a = (sigma >= 0) ? (uint32_t)sigma : (uint32_t)(-sigma);
    if (n > m) {
        const uint8_t k = (uint8_t)(n - m);
        a = (a + ((uint32_t)1 << (k - 1u))) >> k;
    }
    return (a > cap) ? cap : a;
}

/* s/(|s| + Delta) = sigma/(|sigma| + 1) in Q15, sigma in Q(n), n >= 8.
 * Computed as 1 - 1/(1 + |sigma|) with |sigma| in Q8 capped at 2^24 (sigma < 65536):
 * one 32-bit division, error below 2^-15 + 2^-24. */
static inline int32_t twsbr_cont_q15(int32_t sigma, uint8_t n)
{
    const uint32_t t = twsbr_abs_to_q(sigma, n, 8u, (uint32_t)1 << 24);
    const uint32_t d = t + 256u;
    const int32_t y = TWSBR_Q15_ONE - (int32_t)((((uint32_t)1 << 23) + d / 2u) / d);
    return (sigma >= 0) ? y : -y;
}

#endif /* TWSBR_Q_H */
