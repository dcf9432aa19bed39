/*
 * qs_test.h -- a tiny test framework for the firmware_c unit tests.
 *
 * A test is a void function; QS_CHECK* record failures (file:line and the expression) and
 * never abort, so one run reports every failure.  qs_test_main.c runs the suites listed in
 * QS_TEST_SUITES and prints "N passed, M failed" (counted in test functions) as its final
 * line; the exit status is 0 only if M == 0.
 */
#ifndef QS_TEST_H
#define QS_TEST_H

#include "qs_runtime.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

/* Every suite: X(name) -> void qs_suite_<name>(void), defined in tests/test_<name>.c. */
#define QS_TEST_SUITES(X) X(math) X(status) X(onboard) X(master)

#define QS_TEST_DECLARE_SUITE(name) void qs_suite_##name(void);
QS_TEST_SUITES(QS_TEST_DECLARE_SUITE)

void qs_test_run(const char* name, void (*fn)(void));
int qs_test_check(int ok, const char* expr, const char* file, int line);
int qs_test_near(double a, double b, double tol, const char* expr, const char* file, int line);

#define QS_RUN(fn) qs_test_run(#fn, fn)
#define QS_CHECK(cond) qs_test_check((cond) ? 1 : 0, #cond, __FILE__, __LINE__)
/* |a - b| <= tol, in double (explicit conversions: the float build uses -Wdouble-promotion). */
#define QS_CHECK_NEAR(a, b, tol) \
  qs_test_near((double)(a), (double)(b), (double)(tol), #a " ~ " #b, __FILE__, __LINE__)

/* Literals in the runtime's precision. */
#define QS_R(x) ((qs_real)(x))

#endif /* QS_TEST_H */
