/*
 * qs_runtime_status.c -- status codes as text (qs_status_string; a gain refusal by the
 * condition's key, from the generated QS_GAIN_MARGIN_KEYS initializer: a static const table
 * inside the function, no mutable global, and a new condition in symbolic/conditions.py needs
 * no change here).  The conditions' labels and the formatted message are in
 * qs_gain_condition_text.c, the configuration problems in qs_onboard_config_text.c and
 * qs_master_config_text.c.  The runtime's init and step call none of these, so an image that
 * does not print diagnostics links none of the texts, and one that prints only
 * qs_status_string links only these (each text file is its own translation unit: a linker
 * drops unused sections, not unused strings inside one).
 */
#include "qs_runtime.h"
#include "qs_runtime_internal.h"

#if QS_REAL_IS_DOUBLE
#include "qs_gain_margins.h"
#else
#include "qs_gain_margins_f32.h"
#endif

static const char* qs_gain_key(int i)
{
  static const char* const keys[] = QS_GAIN_MARGIN_KEYS;
  typedef char keys_match_count[(QS_GAIN_COUNT_OF(keys) == QS_GAIN_MARGIN_COUNT) ? 1 : -1];
  (void)sizeof(keys_match_count);
  return (i >= 0 && i < QS_GAIN_COUNT_OF(keys)) ? keys[i] : NULL;
}

const char* qs_status_string(qs_status code)
{
  if (QS_ERR_IS_GAIN(code)) {
    const char* key = qs_gain_key(QS_GAIN_INDEX(code));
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
