/*
 * qs_math_f32.c -- portable, bit-reproducible float math (see qs_math_f32.h).
 *
 * Only IEEE single-precision +, -, *, float<->int conversion and integer bit operations
 * (type punning through memcpy, which is well defined in C99) are used, each of which is
 * exactly specified by IEEE 754 in round-to-nearest mode; with -ffp-contract=off and
 * FLT_EVAL_METHOD == 0 the compiler may not fuse or widen them, so the results do not
 * depend on the target.
 */
#include "qs_math_f32.h"

#include <stdint.h>
#include <string.h>

static uint32_t qs_f2u(float x)
{
  uint32_t u;
  memcpy(&u, &x, sizeof u);
  return u;
}

static float qs_u2f(uint32_t u)
{
  float x;
  memcpy(&x, &u, sizeof x);
  return x;
}

/* 2^n as a float for -126 <= n <= 127 (a normal number: exponent field n + 127). */
static float qs_pow2i(int n)
{
  return qs_u2f((uint32_t)(n + 127) << 23);
}

#define QS_F32_SIGN 0x80000000u
#define QS_F32_ABS 0x7fffffffu
#define QS_F32_INF 0x7f800000u

/* ---- exp ------------------------------------------------------------------------------
 *
 * x = n ln2 + r with n = nearest integer of x log2(e), |r| <~ ln2/2 = 0.3466.
 *
 * Cody-Waite: ln2 = LN2_HI + LN2_LO with LN2_HI = 0x3f317200 (15 significant bits, so
 * n * LN2_HI is exact for |n| < 2^9, and |n| <= 150 here); hi = x - n*LN2_HI is then exact
 * too (both operands are multiples of ulp(x) or of 2^-24 and the difference is below 1 in
 * magnitude, so it fits in 24 bits).  lo = n*LN2_LO (|lo| < 2.2e-4, rounding error
 * < 1.3e-11).  r = hi - lo (rounded) is used only inside the polynomial; the leading term
 * is kept as hi - lo without an intermediate rounding:
 *
 *   e^r - 1 = r + r^2 Q(r),   e^r ~= 1 + (hi + (r^2 Q(r) - lo)).
 *
 * Q is a degree-4 polynomial fitted (weighted least squares iterated towards minimax) to
 * (e^r - 1 - r)/r^2 on [-0.3466, 0.3466] for the relative error of e^r: 3.1e-9 = 0.05 ulp
 * in double arithmetic; the coefficients below are those values rounded to float.  Horner
 * evaluation, plain multiplies and adds.
 *
 * Scaling by 2^n: the exponent field of 2^n is built directly; n = 128 (x just below the
 * overflow threshold) multiplies by 2 first; n < -126 (subnormal results) multiplies by
 * 2^(n+64) (exact: the product stays normal) and then by 2^-64, so the result is rounded
 * only once into the subnormal range (gradual underflow).
 */
#define QS_LOG2E_F 0x1.715476p+0f  /* log2(e) rounded to float */
#define QS_LN2_HI_F 0x1.62e400p-1f /* 0x3f317200: 0.693145751953125 */
#define QS_LN2_LO_F 0x1.7f7d1cp-20f /* 0x35bfbe8e: ln2 - LN2_HI rounded to float */
#define QS_EXP_C2 0x1.fffffcp-2f
#define QS_EXP_C3 0x1.555492p-3f
#define QS_EXP_C4 0x1.5558f2p-5f
#define QS_EXP_C5 0x1.1239e0p-7f
#define QS_EXP_C6 0x1.6a243ap-10f
/* Largest float whose e^x rounds below FLT_MAX: 0x42b17217 = 88.72283172607421875. */
#define QS_EXP_OVERFLOW_F 0x1.62e42ep+6f
/* Smallest float whose e^x rounds to a non-zero (2^-149): 0xc2cff1b4 = -103.97207641601562.
 * Below it e^x < 2^-150 rounds to +0 (2^-150 itself, at -150 ln2, is not a float). */
#define QS_EXP_UNDERFLOW_F (-0x1.9fe368p+6f)

float qs_expf(float x)
{
  const uint32_t ux = qs_f2u(x);
  const uint32_t ax = ux & QS_F32_ABS;
  float fn;
  float nf;
  float hi;
  float lo;
  float r;
  float q;
  float y;
  int n;

  if (ax >= QS_F32_INF) {
    if (ax > QS_F32_INF) {
      return x; /* NaN: returned unchanged (same bits on every target) */
    }
    return (ux & QS_F32_SIGN) ? 0.0f : x; /* e^-inf = +0, e^+inf = +inf */
  }
  if (x > QS_EXP_OVERFLOW_F) {
    return qs_u2f(QS_F32_INF);
  }
  if (x < QS_EXP_UNDERFLOW_F) {
    return 0.0f;
  }

  /* Here -103.98 < x < 88.73, so |fn| < 150.1 and the conversion cannot overflow.  The
   * conversion truncates (C99), hence the +-0.5: round half away from zero.  A tie or a
   * rounding of fn + 0.5 only moves |r| a hair beyond ln2/2, which the fit covers. */
  fn = x * QS_LOG2E_F;
  n = (int)(fn + ((fn < 0.0f) ? -0.5f : 0.5f));
  nf = (float)n;
  hi = x - nf * QS_LN2_HI_F; /* exact */
  lo = nf * QS_LN2_LO_F;
  r = hi - lo;

  q = QS_EXP_C6;
  q = q * r + QS_EXP_C5;
  q = q * r + QS_EXP_C4;
  q = q * r + QS_EXP_C3;
  q = q * r + QS_EXP_C2;
  y = 1.0f + (hi + ((r * r) * q - lo)); /* e^r in [0.707, 1.415] */

  if (n > 127) { /* n == 128 */
    return (y * 2.0f) * qs_pow2i(127);
  }
  if (n < -126) { /* n in [-150, -127]: subnormal or tiny result */
    return (y * qs_pow2i(n + 64)) * qs_pow2i(-64);
  }
  return y * qs_pow2i(n);
}

/* ---- sqrt ------------------------------------------------------------------------------
 *
 * IEEE 754 requires squareRoot to be correctly rounded, like +, -, *, /.  With
 * -fno-math-errno GCC expands __builtin_sqrtf to the hardware instruction: vsqrt.f32 on the
 * Cortex-M4F (FPv4-SP implements the IEEE operation exactly) and sqrtss on x86-64 (SSE is
 * IEEE-exact too); neither calls libm or sets errno.  In round-to-nearest mode without
 * flush-to-zero (the reset state of both FPUs) both produce the unique correctly rounded
 * result, hence the same bits for every non-NaN result.  Without -fno-math-errno GCC still
 * computes the instruction but adds a call to libm's sqrtf for x < 0 (to set errno), which
 * the arm target's symbol check would reject.  Other compilers fall back to sqrtf, which
 * C99 Annex F (IEC 60559) also requires to be correctly rounded.
 */
#if defined(__GNUC__)
float qs_sqrtf(float x)
{
  return __builtin_sqrtf(x);
}
#else
#include <math.h>
float qs_sqrtf(float x)
{
  return sqrtf(x);
}
#endif

/* ---- fmin / fmax ------------------------------------------------------------------------
 * Comparisons and selections only: no arithmetic, so the returned bits are always those of
 * one of the arguments. */
static int qs_isnan_bits(float x)
{
  return (qs_f2u(x) & QS_F32_ABS) > QS_F32_INF;
}

float qs_fminf(float x, float y)
{
  if (qs_isnan_bits(x)) {
    return y;
  }
  if (qs_isnan_bits(y)) {
    return x;
  }
  if (x < y) {
    return x;
  }
  if (y < x) {
    return y;
  }
  /* Equal: identical, or +0 and -0.  Prefer the negative zero. */
  return (qs_f2u(x) & QS_F32_SIGN) ? x : y;
}

float qs_fmaxf(float x, float y)
{
  if (qs_isnan_bits(x)) {
    return y;
  }
  if (qs_isnan_bits(y)) {
    return x;
  }
  if (x > y) {
    return x;
  }
  if (y > x) {
    return y;
  }
  /* Equal: identical, or +0 and -0.  Prefer the positive zero. */
  return (qs_f2u(x) & QS_F32_SIGN) ? y : x;
}
