/* test_math.c -- qs_expf accuracy and special values, qs_sqrtf, qs_fminf / qs_fmaxf. */
#include "qs_math_f32.h"
#include "qs_test.h"
#include "qs_float_bits.h"

#include <stdint.h>

static uint64_t lcg(uint64_t* s)
{
  *s = *s * 6364136223846793005ull + 1442695040888963407ull;
  return *s >> 32;
}

/* Error of qs_expf(x) in ulps of the result against exp() in double (< 2^-29 ulp itself). */
static double expf_err_ulp(float x)
{
  const double ref = exp((double)x);
  return fabs((double)qs_expf(x) - ref) / ulp_at(ref);
}

/* 10^7 inputs: half uniform in value over the finite-result range [-103.97, 88.72], half
 * uniform in bit pattern over |x| < 104 (dense near 0, where the reduction is trivial). */
static void test_expf_accuracy_1e7(void)
{
  uint64_t seed = 12345u;
  double max_err = 0.0;
  float worst = 0.0f;
  long i;
  for (i = 0; i < 10000000L; ++i) {
    float x;
    double e;
    if (i & 1) {
      const double u = (double)lcg(&seed) / 4294967296.0;
      x = (float)(-103.97 + u * (88.72 + 103.97));
    } else {
      const uint32_t b = (uint32_t)lcg(&seed);
      x = u2f(b % 0x42d00000u) ; /* |x| < 104 */
      if (b & 1u) {
        x = -x;
      }
    }
    if (exp((double)x) >= 0x1.fffffep127 * (1.0 + 0x1p-25)) {
      QS_CHECK(f2u(qs_expf(x)) == 0x7f800000u); /* overflows to +inf */
      continue;
    }
    e = expf_err_ulp(x);
    if (e > max_err) {
      max_err = e;
      worst = x;
    }
  }
  printf("  qs_expf: max error %.4f ulp over 1e7 samples (at x = %a)\n", max_err, (double)worst);
  QS_CHECK(max_err <= 1.0);
}

static void test_expf_special_values(void)
{
  const float inf = u2f(0x7f800000u);
  const float qnan = u2f(0x7fc00001u);
  const float nnan = u2f(0xffc12345u);
  QS_CHECK(f2u(qs_expf(qnan)) == 0x7fc00001u); /* NaN returned unchanged */
  QS_CHECK(f2u(qs_expf(nnan)) == 0xffc12345u);
  QS_CHECK(f2u(qs_expf(inf)) == 0x7f800000u);
  QS_CHECK(f2u(qs_expf(-inf)) == 0x00000000u); /* +0 */
  QS_CHECK(qs_expf(0.0f) == 1.0f);
  QS_CHECK(qs_expf(-0.0f) == 1.0f);
  QS_CHECK(qs_expf(0x1p-30f) == 1.0f);
  QS_CHECK(qs_expf(-0x1p-30f) == 1.0f);
  QS_CHECK(qs_expf(1.0f) == 0x1.5bf0a8p+1f); /* e rounded to float */
  QS_CHECK(qs_expf(u2f(0x00000001u)) == 1.0f); /* subnormal input */
  /* Overflow threshold: 0x42b17217 is the largest float with a finite e^x. */
  QS_CHECK(f2u(qs_expf(u2f(0x42b17217u))) < 0x7f800000u);
  QS_CHECK(expf_err_ulp(u2f(0x42b17217u)) <= 1.0);
  QS_CHECK(f2u(qs_expf(u2f(0x42b17218u))) == 0x7f800000u);
  QS_CHECK(f2u(qs_expf(100.0f)) == 0x7f800000u);
  QS_CHECK(f2u(qs_expf(u2f(0x7f7fffffu))) == 0x7f800000u);
  /* Underflow: gradual, down to the smallest subnormal 2^-149 at 0xc2cff1b4. */
  QS_CHECK(qs_expf(u2f(0xc2cff1b4u)) == 0x1p-149f);
  QS_CHECK(f2u(qs_expf(u2f(0xc2cff1b5u))) == 0x00000000u);
  QS_CHECK(f2u(qs_expf(-200.0f)) == 0x00000000u);
  QS_CHECK(f2u(qs_expf(u2f(0xff7fffffu))) == 0x00000000u);
  {
    /* Around FLT_MIN (n = -126 / -127 boundary) and deep in the subnormals. */
    static const float xs[] = {-87.0f, -87.33654f, -87.3365479f, -87.5f, -88.0f, -90.0f,
                               -95.5f, -100.0f, -102.0f, -103.0f, -103.9f, -103.97f};
    size_t i;
    for (i = 0; i < sizeof xs / sizeof xs[0]; ++i) {
      QS_CHECK(expf_err_ulp(xs[i]) <= 1.0);
      QS_CHECK(qs_expf(xs[i]) > 0.0f);
    }
  }
  /* Powers: e^(n ln2) ~ 2^n. */
  QS_CHECK_NEAR(qs_expf(0.69314718f), 2.0, 2.5e-7);
  QS_CHECK_NEAR(qs_expf(-0.69314718f), 0.5, 1e-7);
}

static void test_sqrtf_correctly_rounded(void)
{
  uint64_t seed = 777u;
  long i;
  long bad = 0;
  for (i = 0; i < 1000000L; ++i) {
    const float x = u2f((uint32_t)lcg(&seed) & 0x7fffffffu);
    if ((f2u(x) & 0x7f800000u) == 0x7f800000u) {
      continue; /* inf / NaN */
    }
    /* sqrt in double then rounded to float is correctly rounded (53 >= 2*24 + 2). */
    if (f2u(qs_sqrtf(x)) != f2u((float)sqrt((double)x))) {
      ++bad;
    }
  }
  QS_CHECK(bad == 0);
  QS_CHECK(qs_sqrtf(4.0f) == 2.0f);
  QS_CHECK(qs_sqrtf(2.0f) == 0x1.6a09e6p+0f);
  QS_CHECK(f2u(qs_sqrtf(-0.0f)) == 0x80000000u);
  QS_CHECK(f2u(qs_sqrtf(0.0f)) == 0x00000000u);
  QS_CHECK(f2u(qs_sqrtf(u2f(0x7f800000u))) == 0x7f800000u);
  QS_CHECK(qs_sqrtf(-1.0f) != qs_sqrtf(-1.0f)); /* NaN */
  QS_CHECK(qs_sqrtf(0x1p-148f) == 0x1p-74f);     /* subnormal input */
}

static void test_fmin_fmax(void)
{
  const float qnan = u2f(0x7fc00000u);
  QS_CHECK(qs_fminf(1.0f, 2.0f) == 1.0f);
  QS_CHECK(qs_fminf(2.0f, 1.0f) == 1.0f);
  QS_CHECK(qs_fmaxf(1.0f, 2.0f) == 2.0f);
  QS_CHECK(qs_fmaxf(2.0f, 1.0f) == 2.0f);
  QS_CHECK(qs_fminf(-3.0f, 3.0f) == -3.0f);
  QS_CHECK(qs_fmaxf(-3.0f, 3.0f) == 3.0f);
  /* NaN ignored (C99). */
  QS_CHECK(qs_fminf(qnan, 5.0f) == 5.0f);
  QS_CHECK(qs_fminf(5.0f, qnan) == 5.0f);
  QS_CHECK(qs_fmaxf(qnan, -5.0f) == -5.0f);
  QS_CHECK(qs_fmaxf(-5.0f, qnan) == -5.0f);
  QS_CHECK(qs_fminf(qnan, qnan) != qs_fminf(qnan, qnan));
  QS_CHECK(qs_fmaxf(qnan, qnan) != qs_fmaxf(qnan, qnan));
  /* Signed zeros: deterministic. */
  QS_CHECK(f2u(qs_fminf(-0.0f, 0.0f)) == 0x80000000u);
  QS_CHECK(f2u(qs_fminf(0.0f, -0.0f)) == 0x80000000u);
  QS_CHECK(f2u(qs_fmaxf(-0.0f, 0.0f)) == 0x00000000u);
  QS_CHECK(f2u(qs_fmaxf(0.0f, -0.0f)) == 0x00000000u);
  /* Infinities. */
  QS_CHECK(qs_fminf(u2f(0xff800000u), 0.0f) == u2f(0xff800000u));
  QS_CHECK(qs_fmaxf(u2f(0x7f800000u), 0.0f) == u2f(0x7f800000u));
}

static void test_macros_route_to_portable_math(void)
{
  QS_CHECK(QS_EXPF(1.0f) == qs_expf(1.0f));
  QS_CHECK(QS_SQRTF(2.0f) == qs_sqrtf(2.0f));
  QS_CHECK(QS_FMINF(1.0f, 2.0f) == 1.0f);
  QS_CHECK(QS_FMAXF(1.0f, 2.0f) == 2.0f);
}

void qs_suite_math(void)
{
  QS_RUN(test_expf_special_values);
  QS_RUN(test_expf_accuracy_1e7);
  QS_RUN(test_sqrtf_correctly_rounded);
  QS_RUN(test_fmin_fmax);
  QS_RUN(test_macros_route_to_portable_math);
}
