/* qs_float_bits.h -- float bit patterns and ulps, shared by the math tests (test_math.c and
 * expf_exhaustive.c).  Test code only. */
#ifndef QS_FLOAT_BITS_H
#define QS_FLOAT_BITS_H

#include <math.h>
#include <stdint.h>
#include <string.h>

/** The float with bit pattern u. */
static inline float u2f(uint32_t u)
{
  float x;
  memcpy(&x, &u, sizeof x);
  return x;
}

/** The bit pattern of x. */
static inline uint32_t f2u(float x)
{
  uint32_t u;
  memcpy(&u, &x, sizeof u);
  return u;
}

/** ulp of the float nearest to the positive double v (the subnormal spacing below FLT_MIN). */
static inline double ulp_at(double v)
{
  int e;
  if (v < 0x1p-126) {
    return 0x1p-149;
  }
  (void)frexp(v, &e); /* v = m 2^e, m in [0.5, 1) */
  return ldexp(1.0, e - 24);
}

#endif
