/*
 * qs_gain_condition_text.c -- the gain conditions' labels (qs_gain_condition_label, from the
 * generated QS_GAIN_MARGIN_LABELS initializer: a static const table inside the function) and
 * the formatted status message (qs_status_format).  Their own translation unit, apart from
 * qs_runtime_status.c: the labels are the long texts, and an image that prints only
 * qs_status_string does not link them.
 */
#include "qs_runtime.h"
#include "qs_runtime_internal.h"

#if QS_REAL_IS_DOUBLE
#include "qs_gain_margins.h"
#else
#include "qs_gain_margins_f32.h"
#endif

const char* qs_gain_condition_label(int i)
{
  static const char* const labels[] = QS_GAIN_MARGIN_LABELS;
  typedef char labels_match_count[(QS_GAIN_COUNT_OF(labels) == QS_GAIN_MARGIN_COUNT) ? 1 : -1];
  (void)sizeof(labels_match_count);
  return (i >= 0 && i < QS_GAIN_COUNT_OF(labels)) ? labels[i] : NULL;
}

/* Appends src to buf[0..size) at position *len (always counting the full length). */
static void qs_append(char* buf, size_t size, size_t* len, const char* src)
{
  for (; *src != '\0'; ++src) {
    if (*len + 1u < size) {
      buf[*len] = *src;
    }
    ++*len;
  }
}

size_t qs_status_format(qs_status code, char* buf, size_t size)
{
  size_t len = 0;
  const int i = QS_GAIN_INDEX(code);
  const char* label = qs_gain_condition_label(i);
  if (buf == NULL) {
    size = 0;
  }
  if (label != NULL) {
    qs_append(buf, size, &len, "gain condition ");
    qs_append(buf, size, &len, qs_status_string(code));
    qs_append(buf, size, &len, " fails: ");
    qs_append(buf, size, &len, label);
  } else {
    qs_append(buf, size, &len, qs_status_string(code));
  }
  if (size > 0u) {
    buf[(len < size) ? len : size - 1u] = '\0';
  }
  return len;
}
