/*
 * qs_runtime_master.c -- master runtime: (19) coupling and PSPM (docs/firmware.md "Master").
 *
 * Single-threaded by contract (haptic loop).  Same precision switch as qs_runtime_onboard.c;
 * the generated functions are called through their _direct entry points (one pointer per
 * argument, no work arrays).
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


/* The first rule of QS_MASTER_CONFIG_RULES (qs_runtime_internal.h) that c breaks, or
 * QS_CFG_OK; the texts are in qs_master_config_text.c (qs_master_config_problem). */
QS_COLD int qs_master_config_check(const qs_master_config_t* c)
{
  if (c == NULL) {
    return QS_MASTER_CFG_NULL;
  }
  if (!qs_positive3(c->B)) {
    return QS_MASTER_CFG_B;
  }
  if (!qs_positive3(c->K1)) {
    return QS_MASTER_CFG_K1;
  }
  if (!qs_positive3(c->K)) {
    return QS_MASTER_CFG_K;
  }
  if (!(qs_finite(c->E0) && c->E0 >= QS_R(0))) {
    return QS_MASTER_CFG_E0;
  }
  if (!(qs_finite(c->E_max) && c->E_max >= c->E0)) {
    return QS_MASTER_CFG_E_MAX;
  }
  if (!qs_finite_n(c->q0, 3)) {
    return QS_MASTER_CFG_Q0;
  }
  return QS_CFG_OK;
}

QS_COLD qs_status qs_master_init(qs_master_t* s, const qs_master_config_t* cfg)
{
  int i;
  if (s == NULL) {
    return QS_ERR_NULL;
  }
  memset(s, 0, sizeof *s);
  if (cfg == NULL) {
    return QS_ERR_NULL;
  }
  if (qs_master_config_check(cfg) != QS_CFG_OK) {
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
  if (tau == NULL) {
    return QS_ERR_NULL;
  }
  tau[0] = tau[1] = tau[2] = QS_R(0);
  if (s == NULL || q == NULL || qdot == NULL) {
    return QS_ERR_NULL;
  }
  if (!(qs_finite((qs_sum_n(q, 3) + qs_sum_n(qdot, 3)) + dt) && dt > QS_R(0) &&
        dt <= QS_R(QS_DT_MAX))) {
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

  (void)QS_GEN_DIRECT(qs_master)(q, qdot, s->ybar, s->cfg.B, s->cfg.K1, s->cfg.K, t);
  if (!qs_finite_n(t, 3)) {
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
  (void)QS_GEN_DIRECT(qs_dmin)(B, q_hi, q_lo, &T, Dmin);
  return qs_finite(*Dmin);
}

qs_status qs_master_on_feedback(qs_master_t* s, const qs_real y[3], qs_real t_k)
{
  qs_real Dmin = QS_R(0);
  qs_real ybar[3];
  qs_real E = QS_R(0);
  qs_real projected = QS_R(0);
  qs_real discarded = QS_R(0);
  int ahead;
  int i;
  if (s == NULL || y == NULL) {
    return QS_ERR_NULL;
  }
  if (!(qs_finite(qs_sum_n(y, 3) + t_k) && t_k >= s->t_last)) {
    return QS_ERR_INPUT;
  }
  /* A stamp ahead of the clock would, as t_last, refuse every later feedback: the interval
   * is closed now instead (t_last <= time always holds, so t_k >= t_last still does). */
  ahead = (t_k > s->time);
  if (ahead) {
    t_k = s->time;
  }
  if (!qs_eval_dmin(s->cfg.B, s->q_hi, s->q_lo, t_k - s->t_last, &Dmin)) {
    return QS_ERR_NUMERIC;
  }
  (void)QS_GEN_DIRECT(qs_pspm)(&s->E, &Dmin, s->q_last, y, s->ybar, s->cfg.K, &s->cfg.E_max,
                               ybar, &E, &projected, &discarded);
  if (!qs_finite(((qs_sum_n(ybar, 3) + E) + projected) + discarded)) {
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
  s->stamps_ahead = s->stamps_ahead + (uint32_t)ahead;
  return QS_OK;
}
