/*
 * expf_exhaustive.c -- qs_expf against a double reference on every float input.
 *
 * `make expf-exhaustive` (not part of host-test: about a minute).  Usage:
 *   expf_exhaustive [first_bits last_bits]   (hex bit patterns; default: all 2^32)
 * Prints the maximum error in ulps of the float result (measured in double: the double
 * reference exp() is accurate to < 1 double ulp, i.e. 2^-29 float ulp), how many results
 * are not the correctly rounded float, and fails (exit 1) if the error exceeds 1 ulp or a
 * special value is wrong.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qs_math_f32.h"
#include "qs_float_bits.h"

int main(int argc, char** argv)
{
  uint64_t first = 0;
  uint64_t last = 0xffffffffu;
  uint64_t b;
  double max_err = 0.0;
  uint32_t worst = 0;
  uint64_t not_cr = 0;
  uint64_t bad_special = 0;
  if (argc == 3) {
    first = strtoull(argv[1], NULL, 16);
    last = strtoull(argv[2], NULL, 16);
  }
  for (b = first; b <= last; ++b) {
    const float x = u2f((uint32_t)b);
    const float y = qs_expf(x);
    const double ref = exp((double)x);
    const float cr = (float)ref; /* correctly rounded except on a near-tie (double rounding) */
    if (isnan(x)) {
      if (f2u(y) != (uint32_t)b) {
        ++bad_special;
      }
      continue;
    }
    if (isinf(ref) || ref > 0x1.fffffep127 * (1.0 + 0x1p-25)) {
      if (!(isinf(y) && y > 0.0f)) {
        ++bad_special;
      }
      continue;
    }
    if (isinf(y) || isnan(y) || y < 0.0f) {
      ++bad_special;
      continue;
    }
    if (f2u(y) != f2u(cr)) {
      ++not_cr;
    }
    {
      const double err = fabs((double)y - ref) / ulp_at(ref);
      if (err > max_err) {
        max_err = err;
        worst = (uint32_t)b;
      }
    }
  }
  printf("qs_expf over [0x%08llx, 0x%08llx]: max error %.4f ulp at x = %a (0x%08x), "
         "%llu results not correctly rounded, %llu wrong special values\n",
         (unsigned long long)first, (unsigned long long)last, max_err, (double)u2f(worst),
         (unsigned)worst, (unsigned long long)not_cr, (unsigned long long)bad_special);
  return (max_err <= 1.0 && bad_special == 0) ? 0 : 1;
}
