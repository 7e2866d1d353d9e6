/*
 * twsbr_q.h - fixed-point kernels of the generated controller.
 *
 * Q-format notation: a value v stored in Qn is the integer round(v * 2^n).
 * Every kernel states its scaling and what happens on overflow.  No kernel
 * shifts a negative value (implementation-defined for >>, undefined for << in
 * C99); rounding is explicit and symmetric (half away from zero), matching the
 * Python reference of plant/laws.py.
 */
#ifndef TWSBR_Q_H
#define TWSBR_Q_H

#include <stdint.h>

/* The kernels are tiny and on the hot path: force inlining (-Os would call them).  A build
 * for size (the standalone profiles, -DTWSBR_SIZE_FIRST) makes each one function, defined weak
 * in every unit that includes this header, of which the linker keeps one: the results are the
 * same, bit for bit; only where the code goes changes. */
#if defined(__GNUC__) && defined(TWSBR_SIZE_FIRST)
#define TWSBR_INLINE __attribute__((weak, noinline)) /* one copy for the whole image: the linker keeps one */
#elif defined(__GNUC__)
#define TWSBR_INLINE static inline __attribute__((always_inline))
#else
#define TWSBR_INLINE static inline
#endif

/* Clamp an int16 input to +-lim (lim >= 0).  Saturating: never wraps. */
TWSBR_INLINE int16_t twsbr_clamp_i16(int16_t v, int16_t lim)
{
    if (v > lim) {
        return lim;
    }
    if (v < (int16_t)-lim) {
        return (int16_t)-lim;
    }
    return v;
}

/* Q(a) -> Q(a - n) rounding to nearest, ties towards +infinity, 0 < n < 31:
 * floor((v + 2^(n-1)) / 2^n) computed on v + 2^31 >= 0 as an unsigned value, so
 * no signed shift is involved (implementation-defined in C99) and no branch
 * either.  Exact for v <= 2^31 - 1 - 2^(n-1); the callers' interval bounds
 * guarantee it. */
TWSBR_INLINE int32_t twsbr_rshift_round_q31(int32_t v, uint8_t n)
{
    const uint32_t bias = (uint32_t)1 << 31; /* a multiple of 2^n */
    const uint32_t u = ((uint32_t)v + bias + ((uint32_t)1 << (n - 1u))) >> n;
    return (int32_t)(u - (bias >> n));
}

/* Saturating narrow of an int32 to +-lim (lim <= 32767): the wheel duty clamp. */
TWSBR_INLINE int16_t twsbr_sat_i32_i16(int32_t v, int16_t lim)
{
    if (v > (int32_t)lim) {
        return lim;
    }
    if (v < -(int32_t)lim) {
        return (int16_t)-lim;
    }
    return (int16_t)v;
}

/* Signed 16 x 16 -> 32 multiply-accumulate: acc + a * b.  The product is exact
 * (|a * b| <= 2^30); the caller's interval bound keeps the sum inside int32.
 * On AVR with a hardware multiplier it is the MUL/MULS/MULSU sequence of
 * Atmel's AVR201 (19 cycles) instead of a call to libgcc's __mulhisi3; the
 * result is bit-identical to the C expression used on every other target. */
TWSBR_INLINE int32_t twsbr_mac_q(int32_t acc, int16_t a, int16_t b)
{
#if defined(__AVR_HAVE_MUL__)
    __asm__("muls %B[a], %B[b]\n\t" /* ah * bh, signed, at bytes 2..3 */
            "add %C[acc], r0\n\t"
            "adc %D[acc], r1\n\t"
            "mul %A[a], %A[b]\n\t" /* al * bl, unsigned, at bytes 0..1 */
            "add %A[acc], r0\n\t"
            "adc %B[acc], r1\n\t"
            "adc %C[acc], %[z]\n\t"
            "adc %D[acc], %[z]\n\t"
            "mulsu %B[a], %A[b]\n\t" /* ah * bl at bytes 1..2, sign into byte 3 */
            "sbc %D[acc], %[z]\n\t"
            "add %B[acc], r0\n\t"
            "adc %C[acc], r1\n\t"
            "adc %D[acc], %[z]\n\t"
            "mulsu %B[b], %A[a]\n\t" /* bh * al likewise */
            "sbc %D[acc], %[z]\n\t"
            "add %B[acc], r0\n\t"
            "adc %C[acc], r1\n\t"
            "adc %D[acc], %[z]\n\t"
            "clr r1"
            : [acc] "+r"(acc)
            : [a] "a"(a), [b] "a"(b), [z] "r"((uint8_t)0));
    return acc;
#else
    return acc + (int32_t)a * (int32_t)b;
#endif
}

/* Signed 16 x 16 -> 32 product a * b, exact (AVR201's muls16x16_32 on AVR). */
TWSBR_INLINE int32_t twsbr_mul_q(int16_t a, int16_t b)
{
#if defined(__AVR_HAVE_MUL__)
    int32_t p;
    __asm__("muls %B[a], %B[b]\n\t"
            "movw %C[p], r0\n\t"
            "mul %A[a], %A[b]\n\t"
            "movw %A[p], r0\n\t"
            "mulsu %B[a], %A[b]\n\t"
            "sbc %D[p], %[z]\n\t"
            "add %B[p], r0\n\t"
            "adc %C[p], r1\n\t"
            "adc %D[p], %[z]\n\t"
            "mulsu %B[b], %A[a]\n\t"
            "sbc %D[p], %[z]\n\t"
            "add %B[p], r0\n\t"
            "adc %C[p], r1\n\t"
            "adc %D[p], %[z]\n\t"
            "clr r1"
            : [p] "=&r"(p)
            : [a] "a"(a), [b] "a"(b), [z] "r"((uint8_t)0));
    return p;
#else
    return (int32_t)a * (int32_t)b;
#endif
}

/* Saturate an int16 to +-lim (lim <= 32767), raising `bit` in *flags when it clamps:
 * the wheel output when the generator proved the mix fits int16 (16-bit compares). */
TWSBR_INLINE int16_t twsbr_sat_flag_i16(int16_t d, int16_t lim, uint8_t *flags, uint8_t bit)
{
    if (d > lim) {
        *flags |= bit;
        return lim;
    }
    if (d < -lim) {
        *flags |= bit;
        return (int16_t)-lim;
    }
    return d;
}

/* Saturate an int32 to +-lim (lim <= 32767), raising `bit` in *flags when it clamps:
 * the wheel output. */
TWSBR_INLINE int16_t twsbr_sat_flag_q(int32_t d, int16_t lim, uint8_t *flags, uint8_t bit)
{
    if (d > lim) {
        *flags |= bit;
        return lim;
    }
    if (d < -lim) {
        *flags |= bit;
        return (int16_t)-lim;
    }
    return (int16_t)d;
}

/* The switching functions return int16 in [-one, one], one = 2^f <= 2^14: the value in Qf. */

/* sgn(s) in Qf: exactly -one, 0 or +one. */
TWSBR_INLINE int16_t twsbr_sgn_q(int32_t s, int16_t one)
{
    return (s > 0) ? one : ((s < 0) ? (int16_t)-one : 0);
}

/* sat(sigma) in Qf for sigma = s/Delta in Q(f + n): rounding shift by n, then a
 * saturating clamp to [-one, one]. */
TWSBR_INLINE int16_t twsbr_sat_q(int32_t sigma, uint8_t n, int16_t one)
{
    const int32_t r = (n > 0u) ? twsbr_rshift_round_q31(sigma, n) : sigma;
    if (r > one) {
        return one;
    }
    if (r < -one) {
        return (int16_t)-one;
    }
    return (int16_t)r;
}

#define TWSBR_Q15_ONE ((int32_t)32768)

/* |sigma| in Q(n) -> Q(m), m <= n, saturated at cap.  Used by tanh and cont. */
TWSBR_INLINE uint32_t twsbr_abs_to_q(int32_t sigma, uint8_t n, uint8_t m, uint32_t cap)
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
TWSBR_INLINE int32_t twsbr_cont_q15(int32_t sigma, uint8_t n)
{
    const uint32_t t = twsbr_abs_to_q(sigma, n, 8u, (uint32_t)1 << 24);
    const uint32_t d = t + 256u;
    const int32_t y = TWSBR_Q15_ONE - (int32_t)((((uint32_t)1 << 23) + d / 2u) / d);
    return (sigma >= 0) ? y : -y;
}

#endif /* TWSBR_Q_H */
