/*
 * pil_events.c -- layout of the recorded input stream (see pil_events.h).
 */
#include "pil_events.h"

#include "qs_controller_f32.h"
#include "qs_dmin_f32.h"
#include "qs_filter_step_f32.h"
#include "qs_gain_margins_f32.h"
#include "qs_haptic_f32.h"
#include "qs_master_f32.h"
#include "qs_pspm_f32.h"
#include "qs_vp_f32.h"

#define PIL_GEN_ENTRY(NAME)                                                          \
  {                                                                                  \
    #NAME, NAME, NAME##_n_in, NAME##_n_out, NAME##_sparsity_in, NAME##_sparsity_out, \
        NAME##_work                                                                  \
  }

const pil_gen_t pil_gen[PIL_GEN_COUNT] = {
    PIL_GEN_ENTRY(qs_controller_f32), PIL_GEN_ENTRY(qs_vp_f32),
    PIL_GEN_ENTRY(qs_filter_step_f32), PIL_GEN_ENTRY(qs_haptic_f32),
    PIL_GEN_ENTRY(qs_master_f32),     PIL_GEN_ENTRY(qs_dmin_f32),
    PIL_GEN_ENTRY(qs_pspm_f32),       PIL_GEN_ENTRY(qs_gain_margins_f32),
};

int pil_gen_numel(int g, int out, int i) {
  const casadi_int* sp = out ? pil_gen[g].sparsity_out(i) : pil_gen[g].sparsity_in(i);
  return sp ? (int)(sp[0] * sp[1]) : 0;
}

int pil_gen_in_words(int g) {
  int n = 0;
  for (int i = 0; i < (int)pil_gen[g].n_in(); i++) n += pil_gen_numel(g, 0, i);
  return n;
}

int pil_gen_out_words(int g) {
  int n = 0;
  for (int i = 0; i < (int)pil_gen[g].n_out(); i++) n += pil_gen_numel(g, 1, i);
  return n;
}

casadi_int pil_gen_iw[PIL_GEN_MAX_IW];
float pil_gen_w[PIL_GEN_MAX_W];

const char* pil_gen_check_capacity(void) {
  for (int g = 0; g < PIL_GEN_COUNT; g++) {
    casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;
    pil_gen[g].work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    if (sz_arg > PIL_GEN_MAX_ARGS || sz_res > PIL_GEN_MAX_ARGS || sz_iw > PIL_GEN_MAX_IW ||
        sz_w > PIL_GEN_MAX_W || pil_gen[g].n_in() > PIL_GEN_MAX_ARGS ||
        pil_gen[g].n_out() > PIL_GEN_MAX_ARGS || pil_gen_in_words(g) > PIL_GEN_MAX_WORDS ||
        pil_gen_out_words(g) > PIL_GEN_MAX_WORDS)
      return pil_gen[g].name;
  }
  return 0;
}

int pil_gen_call(int g, const float* in, float* out) {
  const float* arg[PIL_GEN_MAX_ARGS];
  float* res[PIL_GEN_MAX_ARGS];
  int k = 0;
  for (int i = 0; i < (int)pil_gen[g].n_in(); i++) {
    arg[i] = in + k;
    k += pil_gen_numel(g, 0, i);
  }
  k = 0;
  for (int i = 0; i < (int)pil_gen[g].n_out(); i++) {
    res[i] = out + k;
    k += pil_gen_numel(g, 1, i);
  }
  return pil_gen[g].fn(arg, res, pil_gen_iw, pil_gen_w, 0);
}

/* ---- configurations ---------------------------------------------------------------- */

typedef struct {
  uint32_t* w;
  const uint32_t* r;
  int n;
} pil_cursor;

static void put_r(pil_cursor* c, qs_real v) { c->w[c->n++] = pil_u((float)v); }
static void put_i(pil_cursor* c, int v) { c->w[c->n++] = (uint32_t)v; }
static qs_real get_r(pil_cursor* c) { return (qs_real)pil_f(c->r[c->n++]); }
static int get_i(pil_cursor* c) { return (int)c->r[c->n++]; }

/* One field list drives both directions. */
#define PIL_ONBOARD_FIELDS(R, I)                                                        \
  R(cfg->m) R(cfg->g) R(cfg->b) R(cfg->k) R(cfg->gamma) R(cfg->alpha) R(cfg->eps)       \
  R(cfg->eta) R(cfg->bp) R(cfg->epsbar)                                                 \
  for (int j = 0; j < QS_MAX_OBSTACLES; j++) {                                          \
    R(cfg->obstacles[j].position[0]) R(cfg->obstacles[j].position[1])                   \
    R(cfg->obstacles[j].position[2]) R(cfg->obstacles[j].r_in)                          \
    R(cfg->obstacles[j].r_out) R(cfg->obstacles[j].gain)                                \
  }                                                                                     \
  R(cfg->thrust_min) R(cfg->thrust_max) R(cfg->rate_max[0]) R(cfg->rate_max[1])         \
  R(cfg->rate_max[2]) R(cfg->command_timeout) R(cfg->command_ramp)                       \
  R(cfg->command_norm_max) I(cfg->heading_mode)                                         \
  R(cfg->heading_gain) R(cfg->heading_ref_cos) R(cfg->heading_ref_sin)                  \
  R(cfg->orthonormality_tol) R(cfg->vp_step_fraction) I(cfg->vp_max_substeps)

#define PIL_MASTER_FIELDS(R, I)                                                       \
  for (int j = 0; j < 3; j++) { R(cfg->B[j]) }                                        \
  for (int j = 0; j < 3; j++) { R(cfg->K1[j]) }                                       \
  for (int j = 0; j < 3; j++) { R(cfg->K[j]) }                                        \
  R(cfg->E0) R(cfg->E_max)                                                            \
  for (int j = 0; j < 3; j++) { R(cfg->q0[j]) }

#define PUT_R(x) put_r(&c, (x));
#define PUT_I(x) put_i(&c, (x));
#define GET_R(x) (x) = get_r(&c);
#define GET_I(x) (x) = get_i(&c);

void pil_onboard_cfg_to_words(const qs_onboard_config_t* cfg, uint32_t w[PIL_ONBOARD_CFG_WORDS]) {
  pil_cursor c = {w, 0, 0};
  PIL_ONBOARD_FIELDS(PUT_R, PUT_I)
}

void pil_onboard_cfg_from_words(const uint32_t w[PIL_ONBOARD_CFG_WORDS], qs_onboard_config_t* cfg) {
  pil_cursor c = {0, w, 0};
  PIL_ONBOARD_FIELDS(GET_R, GET_I)
}

void pil_master_cfg_to_words(const qs_master_config_t* cfg, uint32_t w[PIL_MASTER_CFG_WORDS]) {
  pil_cursor c = {w, 0, 0};
  PIL_MASTER_FIELDS(PUT_R, PUT_I)
}

void pil_master_cfg_from_words(const uint32_t w[PIL_MASTER_CFG_WORDS], qs_master_config_t* cfg) {
  pil_cursor c = {0, w, 0};
  PIL_MASTER_FIELDS(GET_R, GET_I)
}

/* ---- events ------------------------------------------------------------------------- */

int pil_event_words(uint32_t kind) {
  switch (kind) {
    case PIL_EV_INIT_ONBOARD: return PIL_INIT_ONBOARD_WORDS;
    case PIL_EV_INIT_MASTER: return PIL_MASTER_CFG_WORDS;
    case PIL_EV_ONBOARD_STEP: return PIL_ONBOARD_STEP_WORDS;
    case PIL_EV_ON_COMMAND: return PIL_ON_COMMAND_WORDS;
    case PIL_EV_SET_YAW_RATE: return 1;
    case PIL_EV_MASTER_STEP: return PIL_MASTER_STEP_WORDS;
    case PIL_EV_MASTER_FEEDBACK: return PIL_MASTER_FEEDBACK_WORDS;
    default:
      if (kind >= PIL_EV_CALL && kind < PIL_EV_CALL + PIL_GEN_COUNT)
        return pil_gen_in_words((int)(kind - PIL_EV_CALL));
      return -1;
  }
}

const char* pil_event_name(uint32_t kind) {
  switch (kind) {
    case PIL_EV_INIT_ONBOARD: return "onboard_init";
    case PIL_EV_INIT_MASTER: return "master_init";
    case PIL_EV_ONBOARD_STEP: return "onboard_step";
    case PIL_EV_ON_COMMAND: return "on_command";
    case PIL_EV_SET_YAW_RATE: return "set_yaw_rate";
    case PIL_EV_MASTER_STEP: return "master_step";
    case PIL_EV_MASTER_FEEDBACK: return "master_on_feedback";
    default:
      if (kind >= PIL_EV_CALL && kind < PIL_EV_CALL + PIL_GEN_COUNT)
        return pil_gen[kind - PIL_EV_CALL].name;
      return "?";
  }
}

/* ---- categories --------------------------------------------------------------------- */

const char* const pil_cat_names[PIL_CAT_COUNT] = {
    "near_r_in",       "pspm_projected", "lambda_floor",  "fault",
    "command_limited", "vp_limited",     "vp_substepped", "vp_provisional"};

int pil_is_near_rin(const qs_onboard_config_t* cfg, const qs_onboard_output_t* out) {
  for (int j = 0; j < QS_MAX_OBSTACLES; j++) {
    const qs_obstacle_t* o = &cfg->obstacles[j];
    if (!(o->gain > 0)) continue;
    qs_real d2 = 0;
    for (int i = 0; i < 3; i++) {
      qs_real e = out->p[i] - o->position[i];
      d2 += e * e;
    }
    /* ||p - p_o|| - r_in < 0.05 r_in  <=>  ||p - p_o||^2 < (1.05 r_in)^2 (no sqrt needed) */
    qs_real lim = (qs_real)1.05f * o->r_in;
    if (d2 < lim * lim) return 1;
  }
  return 0;
}

void pil_count_onboard_step(const qs_onboard_config_t* cfg, const qs_onboard_t* s,
                            const qs_onboard_output_t* out, uint32_t counts[PIL_CAT_COUNT]) {
  if (pil_is_near_rin(cfg, out)) counts[PIL_CAT_NEAR_RIN]++;
  if (out->flags & QS_FLAG_LAMBDA_FLOOR) counts[PIL_CAT_LAMBDA_FLOOR]++;
  if (out->flags & QS_FLAG_FAULT) counts[PIL_CAT_FAULT]++;
  if (out->flags & QS_FLAG_COMMAND_LIMITED) counts[PIL_CAT_COMMAND_LIMITED]++;
  if ((out->flags & QS_FLAG_VP_STEP_LIMITED) && !(out->flags & QS_FLAG_VP_SUBSTEPPED))
    counts[PIL_CAT_VP_LIMITED]++;
  if (out->flags & QS_FLAG_VP_SUBSTEPPED) counts[PIL_CAT_VP_SUBSTEPPED]++;
  if (s->vp_pending) counts[PIL_CAT_VP_PROVISIONAL]++;
}
