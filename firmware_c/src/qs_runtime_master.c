/*
 * qs_runtime_master.c -- master runtime: (19) coupling and PSPM (docs/firmware.md "Master").
 *
 * Single-threaded by contract (haptic loop).  Same precision switch as qs_runtime_onboard.c;
 * the generated functions here need only small work arrays (no w[]), kept on the stack
 * (QS_NZ of qs_runtime.h: a size of 0 still declares one element).
 */
#include "qs_runtime.h"
#include "qs_runtime_internal.h"

#include <string.h>

#if QS_REAL_IS_DOUBLE
#include "qs_dmin.h"
#include "qs_master.h"
#include "qs_pspm.h"
#else
#include "qs_dmin_f32.h"
#include "qs_master_f32.h"
#include "qs_pspm_f32.h"
#endif


#define QS_GEN_WORK(PREFIX)                                   \
  const qs_real* arg[QS_NZ(QS_GENM(PREFIX, SZ_ARG))];         \
  qs_real* res[QS_NZ(QS_GENM(PREFIX, SZ_RES))];               \
  casadi_int iw[QS_NZ(QS_GENM(PREFIX, SZ_IW))];               \
  qs_real w[QS_NZ(QS_GENM(PREFIX, SZ_W))];                    \
  qs_clear_ptrs(arg, res, QS_NZ(QS_GENM(PREFIX, SZ_ARG)), QS_NZ(QS_GENM(PREFIX, SZ_RES)))

static void qs_clear_ptrs(const qs_real** arg, qs_real** res, int n_arg, int n_res)
{
  int i;
  for (i = 0; i < n_arg; ++i) {
    arg[i] = NULL;
  }
  for (i = 0; i < n_res; ++i) {
    res[i] = NULL;
  }
}


static int qs_finite3(const qs_real v[3])
{
  return qs_finite(v[0]) && qs_finite(v[1]) && qs_finite(v[2]);
}


static int qs_positive3(const qs_real v[3])
{
  return qs_finite3(v) && v[0] > QS_R(0) && v[1] > QS_R(0) && v[2] > QS_R(0);
}

const char* qs_master_config_problem(const qs_master_config_t* c)
{
  if (c == NULL) {
    return "cfg is NULL";
  }
  if (!qs_positive3(c->B)) {
    return "B[i]: finite and > 0";
  }
  if (!qs_positive3(c->K1)) {
    return "K1[i]: finite and > 0";
  }
  if (!qs_positive3(c->K)) {
    return "K[i]: finite and > 0";
  }
  if (!(qs_finite(c->E0) && c->E0 >= QS_R(0))) {
    return "E0: finite and >= 0";
  }
  if (!(qs_finite(c->E_max) && c->E_max >= c->E0)) {
    return "E_max: finite and >= E0";
  }
  if (!qs_finite3(c->q0)) {
    return "q0: finite";
  }
  return NULL;
}

qs_status qs_master_init(qs_master_t* s, const qs_master_config_t* cfg)
{
  int i;
  if (s == NULL) {
    return QS_ERR_NULL;
  }
  memset(s, 0, sizeof *s);
  if (cfg == NULL) {
    return QS_ERR_NULL;
  }
  if (qs_master_config_problem(cfg) != NULL) {
    return QS_ERR_CONFIG;
  }
  s->cfg = *cfg;
  s->E = cfg->E0;
  for (i = 0; i < 3; ++i) {
    s->ybar[i] = cfg->q0[i];
    s->q_last[i] = cfg->q0[i];
    s->q_hi[i] = cfg->q0[i];
    s->q_lo[i] = cfg->q0[i];
  }
  return QS_OK;
}

qs_status qs_master_step(qs_master_t* s, const qs_real q[3], const qs_real qdot[3], qs_real dt,
                         qs_real tau[3])
{
  qs_real t[3];
  int i;
  QS_GEN_WORK(QS_MASTER);
  if (tau == NULL) {
    return QS_ERR_NULL;
  }
  tau[0] = tau[1] = tau[2] = QS_R(0);
  if (s == NULL || q == NULL || qdot == NULL) {
    return QS_ERR_NULL;
  }
  if (!(qs_finite3(q) && qs_finite3(qdot) && qs_finite(dt) && dt > QS_R(0))) {
    return QS_ERR_INPUT;
  }
  for (i = 0; i < 3; ++i) {
    if (q[i] > s->q_hi[i]) {
      s->q_hi[i] = q[i];
    }
    if (q[i] < s->q_lo[i]) {
      s->q_lo[i] = q[i];
    }
    s->q_last[i] = q[i];
  }
  qs_clock_advance(&s->time, &s->time_lo, dt);

  arg[QS_GENM(QS_MASTER, ARG_Q)] = q;
  arg[QS_GENM(QS_MASTER, ARG_QDOT)] = qdot;
  arg[QS_GENM(QS_MASTER, ARG_YBAR)] = s->ybar;
  arg[QS_GENM(QS_MASTER, ARG_B)] = s->cfg.B;
  arg[QS_GENM(QS_MASTER, ARG_K1)] = s->cfg.K1;
  arg[QS_GENM(QS_MASTER, ARG_K)] = s->cfg.K;
  res[QS_GENM(QS_MASTER, RES_TAU)] = t;
  if (QS_GEN(qs_master)(arg, res, iw, w, 0) != 0 || !qs_finite3(t)) {
    return QS_ERR_NUMERIC;
  }
  tau[0] = t[0];
  tau[1] = t[1];
  tau[2] = t[2];
  return QS_OK;
}

static int qs_eval_dmin(const qs_real B[3], const qs_real q_hi[3], const qs_real q_lo[3],
                        qs_real T, qs_real* Dmin)
{
  QS_GEN_WORK(QS_DMIN);
  arg[QS_GENM(QS_DMIN, ARG_B)] = B;
  arg[QS_GENM(QS_DMIN, ARG_Q_HI)] = q_hi;
  arg[QS_GENM(QS_DMIN, ARG_Q_LO)] = q_lo;
  arg[QS_GENM(QS_DMIN, ARG_T)] = &T;
  res[QS_GENM(QS_DMIN, RES_DMIN)] = Dmin;
  return QS_GEN(qs_dmin)(arg, res, iw, w, 0) == 0 && qs_finite(*Dmin);
}

qs_status qs_master_on_feedback(qs_master_t* s, const qs_real y[3], qs_real t_k)
{
  qs_real Dmin = QS_R(0);
  qs_real ybar[3];
  qs_real E = QS_R(0);
  qs_real projected = QS_R(0);
  qs_real discarded = QS_R(0);
  int i;
  QS_GEN_WORK(QS_PSPM);
  if (s == NULL || y == NULL) {
    return QS_ERR_NULL;
  }
  if (!(qs_finite3(y) && qs_finite(t_k) && t_k >= s->t_last)) {
    return QS_ERR_INPUT;
  }
  if (!qs_eval_dmin(s->cfg.B, s->q_hi, s->q_lo, t_k - s->t_last, &Dmin)) {
    return QS_ERR_NUMERIC;
  }
  arg[QS_GENM(QS_PSPM, ARG_E_PREV)] = &s->E;
  arg[QS_GENM(QS_PSPM, ARG_DMIN_PREV)] = &Dmin;
  arg[QS_GENM(QS_PSPM, ARG_Q_TK)] = s->q_last;
  arg[QS_GENM(QS_PSPM, ARG_Y_K)] = y;
  arg[QS_GENM(QS_PSPM, ARG_YBAR_PREV)] = s->ybar;
  arg[QS_GENM(QS_PSPM, ARG_K)] = s->cfg.K;
  arg[QS_GENM(QS_PSPM, ARG_E_MAX)] = &s->cfg.E_max;
  res[QS_GENM(QS_PSPM, RES_YBAR)] = ybar;
  res[QS_GENM(QS_PSPM, RES_E)] = &E;
  res[QS_GENM(QS_PSPM, RES_PROJECTED)] = &projected;
  res[QS_GENM(QS_PSPM, RES_DISCARDED)] = &discarded;
  if (QS_GEN(qs_pspm)(arg, res, iw, w, 0) != 0 || !qs_finite3(ybar) || !qs_finite(E) ||
      !qs_finite(projected) || !qs_finite(discarded)) {
    return QS_ERR_NUMERIC;
  }
  for (i = 0; i < 3; ++i) {
    s->ybar[i] = ybar[i];
    s->q_hi[i] = s->q_last[i];
    s->q_lo[i] = s->q_last[i];
  }
  s->E = E;
  s->Dmin_last = Dmin;
  s->discarded = s->discarded + discarded;
  s->feedbacks = s->feedbacks + 1u;
  if (projected > QS_R(0.5)) {
    s->projections = s->projections + 1u;
    s->flags = QS_FLAG_PSPM_PROJECTED;
  } else {
    s->flags = 0u;
  }
  s->t_last = t_k;
  return QS_OK;
}
