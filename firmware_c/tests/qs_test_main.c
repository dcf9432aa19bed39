/* qs_test_main.c -- runner of the firmware_c unit tests (see qs_test.h). */
#include "qs_test.h"

static int g_passed;
static int g_failed;
static int g_checks_failed_in_test;
static const char* g_current;

int qs_test_check(int ok, const char* expr, const char* file, int line)
{
  if (!ok) {
    ++g_checks_failed_in_test;
    printf("  FAIL %s: %s:%d: %s\n", g_current != NULL ? g_current : "?", file, line, expr);
  }
  return ok;
}

int qs_test_near(double a, double b, double tol, const char* expr, const char* file, int line)
{
  const int ok = fabs(a - b) <= tol; /* NaN fails */
  if (!ok) {
    ++g_checks_failed_in_test;
    printf("  FAIL %s: %s:%d: %s (%.17g vs %.17g, tol %.3g)\n",
           g_current != NULL ? g_current : "?", file, line, expr, a, b, tol);
  }
  return ok;
}

void qs_test_run(const char* name, void (*fn)(void))
{
  g_current = name;
  g_checks_failed_in_test = 0;
  fn();
  if (g_checks_failed_in_test == 0) {
    ++g_passed;
  } else {
    ++g_failed;
    printf("FAILED %s (%d checks)\n", name, g_checks_failed_in_test);
  }
  g_current = NULL;
}

#define QS_TEST_CALL_SUITE(name) qs_suite_##name();

int main(void)
{
  printf("quadstep firmware_c unit tests, %s build\n", QS_REAL_IS_DOUBLE ? "double" : "float");
  QS_TEST_SUITES(QS_TEST_CALL_SUITE)
  printf("%d passed, %d failed\n", g_passed, g_failed);
  return g_failed == 0 ? 0 : 1;
}
