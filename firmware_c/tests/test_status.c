/* test_status.c -- qs_status_string, qs_gain_condition_label, qs_status_format. */
#include "qs_test.h"

#if QS_REAL_IS_DOUBLE
#include "qs_gain_margins.h"
#else
#include "qs_gain_margins_f32.h"
#endif

static void test_status_strings_never_null(void)
{
  static const qs_status codes[] = {QS_OK, QS_ERR_NULL, QS_ERR_CONFIG, QS_ERR_INPUT,
                                    QS_ERR_NUMERIC, QS_ERR_STALE, -6, 1, -99, -100, -114,
                                    -115, -100000};
  size_t i;
  for (i = 0; i < sizeof codes / sizeof codes[0]; ++i) {
    const char* s = qs_status_string(codes[i]);
    QS_CHECK(s != NULL && s[0] != '\0');
  }
  QS_CHECK(strcmp(qs_status_string(QS_OK), "ok") == 0);
  QS_CHECK(strcmp(qs_status_string(-6), "unknown status") == 0);
  QS_CHECK(strcmp(qs_status_string(QS_ERR_GAIN(QS_GAIN_MARGIN_COUNT)), "unknown gain condition") == 0);
}

static void test_gain_codes_name_the_condition(void)
{
  static const char* const keys[] = QS_GAIN_MARGIN_KEYS;
  static const char* const labels[] = QS_GAIN_MARGIN_LABELS;
  int i;
  for (i = 0; i < QS_GAIN_MARGIN_COUNT; ++i) {
    QS_CHECK(QS_ERR_IS_GAIN(QS_ERR_GAIN(i)));
    QS_CHECK(strcmp(qs_status_string(QS_ERR_GAIN(i)), keys[i]) == 0);
    QS_CHECK(strcmp(qs_gain_condition_label(i), labels[i]) == 0);
  }
  QS_CHECK(qs_gain_condition_label(-1) == NULL);
  QS_CHECK(qs_gain_condition_label(QS_GAIN_MARGIN_COUNT) == NULL);
  QS_CHECK(strstr(qs_status_string(QS_ERR_GAIN(QS_GAIN_MARGIN_Q_MINOR1)), "Q_MINOR1") != NULL);
}

static void test_status_format(void)
{
  char buf[160];
  char small[8];
  const char* expect =
      "gain condition QS_GAIN_MARGIN_Q_MINOR1 fails: Q > 0 (V1_dot < 0): b - eps*m > 0";
  size_t n = qs_status_format(QS_ERR_GAIN(QS_GAIN_MARGIN_Q_MINOR1), buf, sizeof buf);
  QS_CHECK(strcmp(buf, expect) == 0);
  QS_CHECK(n == strlen(expect));
  n = qs_status_format(QS_ERR_GAIN(QS_GAIN_MARGIN_Q_MINOR1), small, sizeof small);
  QS_CHECK(n == strlen(expect));
  QS_CHECK(strcmp(small, "gain co") == 0); /* truncated, NUL-terminated */
  n = qs_status_format(QS_ERR_CONFIG, buf, sizeof buf);
  QS_CHECK(strcmp(buf, qs_status_string(QS_ERR_CONFIG)) == 0 && n == strlen(buf));
  QS_CHECK(qs_status_format(QS_OK, NULL, 0) == 2);
  n = qs_status_format(QS_ERR_GAIN(QS_GAIN_MARGIN_COUNT + 3), buf, sizeof buf);
  QS_CHECK(strcmp(buf, "unknown gain condition") == 0);
  (void)n;
}

void qs_suite_status(void)
{
  QS_RUN(test_status_strings_never_null);
  QS_RUN(test_gain_codes_name_the_condition);
  QS_RUN(test_status_format);
}
