/*
 * qs_master_config_text.c -- qs_master_config_problem: the text of the first master
 * configuration rule (QS_MASTER_CONFIG_RULES, qs_runtime_internal.h) that a configuration
 * breaks.  Its own translation unit so that an image that never prints it links none of the
 * texts (qs_master_init uses the rule number only).
 */
#include "qs_runtime.h"
#include "qs_runtime_internal.h"

#define QS_CFG_TEXT(name, text) text,

const char* qs_master_config_problem(const qs_master_config_t* cfg)
{
  static const char* const texts[] = {NULL, QS_MASTER_CONFIG_RULES(QS_CFG_TEXT)};
  typedef char texts_match_rules[(sizeof texts / sizeof texts[0] == QS_MASTER_CFG_END_) ? 1 : -1];
  (void)sizeof(texts_match_rules);
  return texts[qs_master_config_check(cfg)];
}
