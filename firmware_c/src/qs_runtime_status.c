/*
 * qs_runtime_status.c -- status codes and gain conditions as text.  The gain
 * conditions are named from the generated QS_GAIN_MARGIN_KEYS / QS_GAIN_MARGIN_LABELS
 * initializers (static const tables inside the functions: no mutable globals), so a new
 * condition in symbolic/conditions.py needs no change here.  The configuration problems
 * are in qs_onboard_config_text.c and qs_master_config_text.c.  The runtime's init and step
 * call none of these, so an image that does not print diagnostics links none of the texts
 * (each text file is its own translation unit: a linker drops unused sections, not unused
 * strings inside one).
 */
#include "qs_runtime.h"

#if QS_REAL_IS_DOUBLE
#include "qs_gain_margins.h"
#else
#include "qs_gain_margins_f32.h"
#endif

#define QS_GAIN_COUNT_OF(table) ((int)(sizeof(table) / sizeof((table)[0])))

static const char* qs_gain_key(int i)
{
  static const char* const keys[] = QS_GAIN_MARGIN_KEYS;
  typedef char keys_match_count[(QS_GAIN_COUNT_OF(keys) == QS_GAIN_MARGIN_COUNT) ? 1 : -1];
  (void)sizeof(keys_match_count);
  return (i >= 0 && i < QS_GAIN_COUNT_OF(keys)) ? keys[i] : NULL;
}

const char* qs_gain_condition_label(int i)
{
  static const char* const labels[] = QS_GAIN_MARGIN_LABELS;
  typedef char labels_match_count[(QS_GAIN_COUNT_OF(labels) == QS_GAIN_MARGIN_COUNT) ? 1 : -1];
  (void)sizeof(labels_match_count);
  return (i >= 0 && i < QS_GAIN_COUNT_OF(labels)) ? labels[i] : NULL;
}

/* Index i of QS_ERR_GAIN(i) = -100 - i, or -1 if code is not a gain code. */
static int qs_gain_index(qs_status code)
{
  return QS_ERR_IS_GAIN(code) ? (-100 - code) : -1;
}

const char* qs_status_string(qs_status code)
{
  if (QS_ERR_IS_GAIN(code)) {
    const char* key = qs_gain_key(qs_gain_index(code));
    return key != NULL ? key : "unknown gain condition";
  }
  switch (code) {
  case QS_OK:
    return "ok";
  case QS_ERR_NULL:
    return "a required pointer was NULL";
  case QS_ERR_CONFIG:
    return "a configuration value is out of range (see qs_onboard_config_problem / "
           "qs_master_config_problem)";
  case QS_ERR_INPUT:
    return "an input is not finite or out of range (dt, R not orthonormal)";
  case QS_ERR_NUMERIC:
    return "a computed value was not finite";
  case QS_ERR_STALE:
    return "sequence number not newer than the last accepted one: ignored";
  default:
    return "unknown status";
  }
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
  const int i = qs_gain_index(code);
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

