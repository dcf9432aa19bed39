/*
 * qs_runtime_onboard.c -- onboard (slave) runtime: docs/firmware.md "Init" and "Onboard step".
 *
 * One source for both precisions: QS_GEN_DIRECT(qs_controller) is qs_controller_f32_direct
 * in the float build and qs_controller_direct with -DQS_REAL_DOUBLE=1, the generated
 * function's entry point with one pointer per argument (no work arrays; no VLA, no malloc,
 * no mutable globals, no recursion).  Stack budget: <= 512 B per public function on the
 * Cortex-M4F (qs_runtime.h); the step keeps one VP evaluation (11)-(14) at a time (in
 * s->work, with its obstacle sums) and writes its results to *out once no input can alias it
 * any more.
 *
 * Arithmetic order matters for step-by-step comparison with tests/firmware_reference.py;
 * every formula below is written in the order it is evaluated (C evaluates a + b + c as
 * (a + b) + c, and -ffp-contract=off forbids fused multiply-adds).
 */
#include "qs_runtime.h"
#include "qs_runtime_internal.h"

#include <string.h>

#if QS_REAL_IS_DOUBLE
#include <math.h>

#include "qs_controller.h"
#include "qs_filter_apply.h"
#include "qs_filter_transition.h"
#include "qs_gain_margins.h"
#include "qs_haptic.h"
#include "qs_vp_derivatives.h"
#include "qs_vp_free.h"
#include "qs_vp_obstacle_active.h"
#include "qs_vp_obstacle_rate.h"
#include "qs_vp_obstacle_support.h"
#include "qs_vp_velocity.h"
#define QS_SQRT(x) sqrt(x)
#else
#include "qs_controller_f32.h"
#include "qs_filter_apply_f32.h"
#include "qs_filter_transition_f32.h"
#include "qs_gain_margins_f32.h"
#include "qs_haptic_f32.h"
#include "qs_math_f32.h"
#include "qs_vp_derivatives_f32.h"
#include "qs_vp_free_f32.h"
#include "qs_vp_obstacle_active_f32.h"
#include "qs_vp_obstacle_rate_f32.h"
#include "qs_vp_obstacle_support_f32.h"
#include "qs_vp_velocity_f32.h"
#define QS_SQRT(x) qs_sqrtf(x)
#endif

#ifndef QS_BARRIER
#if defined(__GNUC__)
#define QS_BARRIER() __sync_synchronize()
#elif defined(QS_SINGLE_CORE_ISR_WRITER)
#define QS_BARRIER() ((void)0) /* volatile ordering suffices for an ISR writer on one core */
#else
#error "define QS_BARRIER() (a full memory barrier) or QS_SINGLE_CORE_ISR_WRITER"
#endif
#endif


/* ---- compile-time checks against the generated interface ----------------------------- */
#define QS_STATIC_ASSERT(name, cond) typedef char qs_static_assert_##name[(cond) ? 1 : -1]
QS_STATIC_ASSERT(vp_obstacle_column, QS_GENM(QS_VP_OBSTACLE_SUPPORT, ARG_OBSTACLE_NUMEL) == 6);
QS_STATIC_ASSERT(vp_rate_radial,
                 QS_GENM(QS_VP_OBSTACLE_SUPPORT, RES_RATE_RADIAL_NUMEL) == QS_RATE_RADIAL_NUMEL &&
                     QS_GENM(QS_VP_OBSTACLE_RATE, ARG_RATE_RADIAL_NUMEL) == QS_RATE_RADIAL_NUMEL);
QS_STATIC_ASSERT(vp_hess_packed,
                 QS_GENM(QS_VP_OBSTACLE_SUPPORT, ARG_HESS_SUM_NUMEL) == QS_HESS_PACKED_NUMEL &&
                     QS_GENM(QS_VP_OBSTACLE_SUPPORT, RES_HESS_SUM_NUMEL) ==
                         QS_HESS_PACKED_NUMEL &&
                     QS_GENM(QS_VP_DERIVATIVES, ARG_HESS_NUMEL) == QS_HESS_PACKED_NUMEL);
QS_STATIC_ASSERT(controller_gains, QS_GENM(QS_CONTROLLER, ARG_GAINS_NUMEL) == 7);
QS_STATIC_ASSERT(margins_gains, QS_GENM(QS_GAIN_MARGINS, ARG_GAINS_NUMEL) == 7);
QS_STATIC_ASSERT(margins_count,
                 QS_GENM(QS_GAIN_MARGINS, RES_MARGINS_NUMEL) == QS_GAIN_MARGIN_COUNT);
QS_STATIC_ASSERT(vp_substeps, QS_VP_MAX_SUBSTEPS >= 1);

/* The generated functions are called through their _direct entry points (one pointer per
 * argument, every argument given: no pointer arrays, no NULL convention), whose prototypes
 * fix the arity at compile time; qs_gain_margins' output length is checked above. */

/* ---- small helpers ------------------------------------------------------------------- */

/* |x|.  GCC's builtin is one instruction (vabs.f32, andpd) and no libm call; the portable
 * form costs a compare and a conditional negate.  Both are exact. */
static qs_real qs_abs(qs_real x)
{
#if defined(__GNUC__) && QS_REAL_IS_DOUBLE
  return __builtin_fabs(x);
#elif defined(__GNUC__)
  return __builtin_fabsf(x);
#else
  return (x < QS_R(0)) ? -x : x;
#endif
}

static qs_real qs_dot3(const qs_real a[3], const qs_real b[3])
{
  return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2];
}

static qs_real qs_norm3(const qs_real v[3])
{
  return QS_SQRT(qs_dot3(v, v));
}

/* R (column-major) orthonormal within tol: the upper triangle of R^T R - I (the dot
 * products of columns i <= j, less 1 on the diagonal; R^T R is symmetric), as a vector of
 * 6, has length <= tol, and det R = c0 . (c1 x c2) > 0.  Branch-free up to one test: it
 * runs on every step. */
static int qs_orthonormal(const qs_real R[9], qs_real tol)
{
  const qs_real* c0 = &R[0];
  const qs_real* c1 = &R[3];
  const qs_real* c2 = &R[6];
  const qs_real d0 = qs_dot3(c0, c0) - QS_R(1);
  const qs_real d1 = qs_dot3(c1, c1) - QS_R(1);
  const qs_real d2 = qs_dot3(c2, c2) - QS_R(1);
  const qs_real o01 = qs_dot3(c0, c1);
  const qs_real o02 = qs_dot3(c0, c2);
  const qs_real o12 = qs_dot3(c1, c2);
  const qs_real sq = ((d0 * d0 + d1 * d1) + d2 * d2) + ((o01 * o01 + o02 * o02) + o12 * o12);
  qs_real cross[3];
  cross[0] = R[4] * R[8] - R[5] * R[7];
  cross[1] = R[5] * R[6] - R[3] * R[8];
  cross[2] = R[3] * R[7] - R[4] * R[6];
  return sq <= tol * tol && qs_dot3(c0, cross) > QS_R(0);
}

static void qs_pack_gains(const qs_onboard_config_t* c, qs_real g[7])
{
  g[0] = c->m;
  g[1] = c->g;
  g[2] = c->b;
  g[3] = c->k;
  g[4] = c->gamma;
  g[5] = c->alpha;
  g[6] = c->eps;
}

/* Column j of the generated 6 x QS_MAX_OBSTACLES matrix: p_o (3), r_in, r_out, gain.
 * Returns S = max over used slots (gain > 0) of ||p_o||_1 + r_in (0 if none): the
 * obstacles' part of the step's VP rounding bound (item 5). */
static qs_real qs_pack_obstacles(const qs_onboard_config_t* c,
                                 qs_real o[6 * QS_MAX_OBSTACLES])
{
  qs_real scale = QS_R(0);
  int j;
  for (j = 0; j < QS_MAX_OBSTACLES; ++j) {
    const qs_obstacle_t* ob = &c->obstacles[j];
    const qs_real sj = (qs_abs(ob->position[0]) + qs_abs(ob->position[1])) +
                       (qs_abs(ob->position[2]) + ob->r_in);
    o[6 * j + 0] = ob->position[0];
    o[6 * j + 1] = ob->position[1];
    o[6 * j + 2] = ob->position[2];
    o[6 * j + 3] = ob->r_in;
    o[6 * j + 4] = ob->r_out;
    o[6 * j + 5] = ob->gain;
    if (ob->gain > QS_R(0) && sj > scale) {
      scale = sj;
    }
  }
  return scale;
}

/* ---- wrappers of the generated functions (scratch in s->work) ----------------------------- */

/* qbar_ddot = k' (q - qbar) - 2 b' qbar_dot with k' = b'^2, per component as
 * kp * (q_i - qbar_i) - (2 * bp) * qbar_dot_i, kp = bp * bp. */
static void qs_filter_accel(qs_real bp, const qs_real q[3], const qs_real qbar[3],
                            const qs_real qbar_dot[3], qs_real qdd[3])
{
  const qs_real kp = bp * bp;
  const qs_real two_bp = QS_R(2) * bp;
  int i;
  for (i = 0; i < 3; ++i) {
    qdd[i] = kp * (q[i] - qbar[i]) - two_bp * qbar_dot[i];
  }
}

/* (11), (13), (14) at (p, qbar, qbar_dot) under the command q, with qbar_ddot of (12)
 * (qs_filter_accel), eta and s->obstacle_table (packed by init), into *o: what the
 * generated qs_vp computes, over the obstacles whose potential is non-zero at p only.
 * qs_vp chains every column of the table through qs_vp_obstacle and qs_vp_obstacle_rate
 * (sums from zero, column by column; an inactive column adds exact zeros), so an inactive
 * obstacle costs as much as an active one there.  Here the generated support test
 * qs_vp_obstacle_active (the complement of the potential's own "inactive" condition, the
 * same arithmetic as the distance inside qs_vp_obstacle) selects the columns, its gap
 * d - r_in > 0 excludes the potential's "inside" region d <= r_in (docs/firmware.md item 2),
 * and a column in the support gets qs_vp_obstacle_support: qs_vp_obstacle's formula branch
 * without its region selects, the same operations on the same values there (up to the
 * sign of an exact zero).  The same chain runs over those columns in column order (the
 * first call's sums are zero), and the Hessian-rate term (dH/dt) pdot of (14) of each is
 * formed from the coefficients left in sum->rate_radial once pdot is known
 * (qs_vp_obstacle_rate; the matrix dH/dt itself, which qs_vp also reports, is not needed).
 * With no active obstacle the generated qs_vp_free (grad phi, H, dH/dt = 0) gives the
 * derivatives.  The support test also gives the clearance ||p - p_o|| - r_in of every used
 * slot, whose minimum is o->clearance.  Returns 0 on a non-finite output, and where p is at
 * or inside an active obstacle's r_in (phi_o is +inf there, as qs_vp reports; *o is then
 * not complete). */
static int qs_eval_vp(qs_onboard_t* s, const qs_real p[3], const qs_real qbar[3],
                      const qs_real qbar_dot[3], const qs_real q[3], qs_vp_eval_t* o)
{
  qs_vp_sums_t* sum = &s->work.vp_sums;
  const qs_vp_term_sums_t* terms = &s->zero_terms; /* the sums so far (from zero, as qs_vp) */
  qs_real clearance = QS_R(0);
  int has_obstacle = 0;
  int n_active = 0;
  qs_real qbar_ddot[3];
  int j;
  int i;

  qs_filter_accel(s->cfg.bp, q, qbar, qbar_dot, qbar_ddot);
  if (!qs_finite_n(qbar_ddot, 3)) {
    return 0;
  }
  for (j = 0; j < QS_MAX_OBSTACLES; ++j) {
    const qs_real* column = &s->obstacle_table[6 * j];
    qs_vp_term_sums_t* next = &sum->terms[n_active & 1];
    qs_real active = QS_R(0);
    qs_real gap = QS_R(0);
    if (!(column[5] > QS_R(0))) {
      continue; /* gain <= 0: an unused slot, inactive by the table's definition */
    }
    (void)QS_GEN_DIRECT(qs_vp_obstacle_active)(p, column, &active, &gap);
    if (!has_obstacle || gap < clearance) {
      clearance = gap;
    }
    has_obstacle = 1;
    if (!(active != QS_R(0))) {
      continue;
    }
    if (!(gap > QS_R(0))) {
      return 0; /* d <= r_in (exactly where d - r_in <= 0): phi_o = +inf, not finite */
    }
    (void)QS_GEN_DIRECT(qs_vp_obstacle_support)(
        p, column, &terms->phi, terms->grad_phi, terms->hess, &next->phi, next->grad_phi,
        next->hess, &sum->rate_radial[QS_RATE_RADIAL_NUMEL * n_active]);
    terms = next;
    ++n_active;
  }

  if (n_active == 0) { /* no active obstacle: phi, grad phi, H, dH/dt are 0 */
    (void)QS_GEN_DIRECT(qs_vp_free)(qbar, qbar_dot, qbar_ddot, &s->cfg.eta, o->pdot, o->pddot,
                                    o->pdddot);
    o->grad_phi[0] = o->grad_phi[1] = o->grad_phi[2] = QS_R(0);
    o->phi = QS_R(0);
  } else {
    /* the sum so far, from zero (s->zero_terms is all zero: no constant in flash) */
    const qs_real* hess_dot_pdot = s->zero_terms.grad_phi;
    (void)QS_GEN_DIRECT(qs_vp_velocity)(qbar, &s->cfg.eta, terms->grad_phi, o->pdot);
    for (j = 0; j < n_active; ++j) {
      qs_real* next = &sum->hess_dot_pdot[3 * (j & 1)];
      (void)QS_GEN_DIRECT(qs_vp_obstacle_rate)(
          hess_dot_pdot, &sum->rate_radial[QS_RATE_RADIAL_NUMEL * j], o->pdot, next);
      hess_dot_pdot = next;
    }
    (void)QS_GEN_DIRECT(qs_vp_derivatives)(qbar, qbar_dot, qbar_ddot, &s->cfg.eta,
                                           terms->grad_phi, terms->hess, hess_dot_pdot,
                                           o->pddot, o->pdddot);
    for (i = 0; i < 3; ++i) {
      o->grad_phi[i] = terms->grad_phi[i];
    }
    o->phi = terms->phi;
  }
  o->clearance = clearance;
  o->has_obstacle = has_obstacle;
  return qs_finite(((qs_sum_n(o->pdot, 3) + qs_sum_n(o->pddot, 3)) +
                    (qs_sum_n(o->pdddot, 3) + qs_sum_n(o->grad_phi, 3))) +
                   o->phi);
}

typedef struct {
  qs_real lamdot;
  qs_real w[3];
  qs_real v_e[3];
} qs_ctrl_eval_t;

/* qs_controller with x_d = p_ref and its derivatives from vp, gains s->gain_vector (packed
 * by init). */
static int qs_eval_controller(qs_onboard_t* s, const qs_real x[3], const qs_real xdot[3],
                              const qs_real R[9], const qs_real p_ref[3],
                              const qs_vp_eval_t* vp, qs_real w3, qs_ctrl_eval_t* o)
{
  (void)QS_GEN_DIRECT(qs_controller)(x, xdot, R, &s->lam, p_ref, vp->pdot, vp->pddot,
                                     vp->pdddot, &w3, s->gain_vector, &o->lamdot, o->w,
                                     o->v_e);
  return qs_finite((o->lamdot + qs_sum_n(o->w, 3)) + qs_sum_n(o->v_e, 3));
}

static int qs_eval_haptic(qs_onboard_t* s, const qs_real xdot[3], const qs_real grad_phi[3],
                          qs_real y[3])
{
  (void)QS_GEN_DIRECT(qs_haptic)(xdot, grad_phi, &s->cfg.eta, y);
  return qs_finite_n(y, 3);
}

/* Exact filter step (12) over h with q held: (qbar, qbar_dot) updated in place.  The
 * transition exp(A h) (qs_filter_transition, the step's only transcendental) is kept in
 * s->filter_transition and recomputed only when h differs from the last one; applying it
 * (qs_filter_apply) is what the whole qs_filter_step computes. */
QS_COLD static int qs_filter_prepare(qs_onboard_t* s, qs_real h)
{
  s->filter_valid = 0; /* until the new transition is known to be finite */
  (void)QS_GEN_DIRECT(qs_filter_transition)(&s->cfg.bp, &h, s->filter_transition);
  if (!qs_finite_n(s->filter_transition, 4)) {
    return 0;
  }
  s->filter_h = h;
  s->filter_valid = 1;
  return 1;
}

static int qs_eval_filter(qs_onboard_t* s, qs_real qbar[3], qs_real qbar_dot[3],
                          const qs_real q[3], qs_real h)
{
  qs_real in[6]; /* qbar, qbar_dot before the step (the outputs overwrite them) */
  if (!(s->filter_valid && h == s->filter_h) && !qs_filter_prepare(s, h)) {
    return 0;
  }
  memcpy(in, qbar, 3 * sizeof in[0]);
  memcpy(in + 3, qbar_dot, 3 * sizeof in[0]);
  (void)QS_GEN_DIRECT(qs_filter_apply)(in, in + 3, q, s->filter_transition, qbar, qbar_dot);
  return qs_finite(qs_sum_n(qbar, 3) + qs_sum_n(qbar_dot, 3));
}

/* Index of the first gain margin of cfg that is not > 0 (NaN included), or -1 if all hold.
 * Runs before anything of *s is written (a refusal leaves *s zeroed at no cost). */
QS_COLD static int qs_first_failed_margin(const qs_onboard_config_t* c)
{
  qs_real gains[7];
  qs_real margins[QS_GAIN_MARGIN_COUNT];
  int i;
  qs_pack_gains(c, gains);
  (void)QS_GEN_DIRECT(qs_gain_margins)(gains, &c->eta, &c->bp, &c->epsbar, margins);
  for (i = 0; i < QS_GAIN_MARGIN_COUNT; ++i) {
    if (!(margins[i] > QS_R(0))) {
      return i;
    }
  }
  return -1;
}

/* ---- configuration ------------------------------------------------------------------- */

/* The range checks of one qs_real each, lo < x <= hi (lo <= x where lo_closed): the first
 * rules of QS_ONBOARD_CONFIG_RULES after the obstacles, in their order.  A table and one
 * loop, for flash (each check written out took some 28 B).  hi = QS_REAL_MAX: finite. */
typedef struct {
  unsigned short offset; /* offsetof(qs_onboard_config_t, the field) */
  unsigned char rule;    /* QS_ONBOARD_CFG_* */
  unsigned char lo_closed;
  qs_real lo;
  qs_real hi;
} qs_range_rule_t;

#define QS_RANGE(field, rule, lo_closed, lo, hi) \
  {offsetof(qs_onboard_config_t, field), rule, lo_closed, QS_R(lo), hi}
static const qs_range_rule_t qs_onboard_ranges[] = {
    QS_RANGE(thrust_min, QS_ONBOARD_CFG_THRUST_MIN, 0, 0, QS_REAL_MAX),
    QS_RANGE(command_timeout, QS_ONBOARD_CFG_COMMAND_TIMEOUT, 1, 0, QS_REAL_MAX),
    QS_RANGE(command_ramp, QS_ONBOARD_CFG_COMMAND_RAMP, 0, 0, QS_REAL_MAX),
    QS_RANGE(command_norm_max, QS_ONBOARD_CFG_COMMAND_NORM_MAX, 1,
             QS_R(QS_COMMAND_NORM_MIN_MM) / QS_R(1000), QS_R(QS_COMMAND_MAX)),
    QS_RANGE(heading_gain, QS_ONBOARD_CFG_HEADING_GAIN, 1, 0, QS_REAL_MAX),
    QS_RANGE(orthonormality_tol, QS_ONBOARD_CFG_ORTHONORMALITY_TOL, 0, 0, QS_R(0.1)),
    /* < 1: the largest qs_real below 1 is 1 - epsilon/2 */
    QS_RANGE(vp_step_fraction, QS_ONBOARD_CFG_VP_STEP_FRACTION, 0, 0,
             QS_R(1) - QS_R(QS_REAL_EPSILON) / QS_R(2)),
};
#undef QS_RANGE

/* The first rule of QS_ONBOARD_CONFIG_RULES (qs_runtime_internal.h) that c breaks, or
 * QS_CFG_OK; the texts are in qs_onboard_config_text.c (qs_onboard_config_problem), so an
 * image that only initialises and steps carries none of them. */
QS_COLD int qs_onboard_config_check(const qs_onboard_config_t* c)
{
  size_t k;
  int j;
  qs_real hn;
  if (c == NULL) {
    return QS_ONBOARD_CFG_NULL;
  }
  if (!qs_finite((((c->m + c->g) + (c->b + c->k)) + ((c->gamma + c->alpha) + c->eps)) +
                 ((c->eta + c->bp) + c->epsbar))) {
    return QS_ONBOARD_CFG_MODEL_FINITE;
  }
  for (j = 0; j < QS_MAX_OBSTACLES; ++j) {
    const qs_obstacle_t* ob = &c->obstacles[j];
    if (!qs_finite(qs_sum_n(ob->position, 3) + ((ob->r_in + ob->r_out) + ob->gain))) {
      return QS_ONBOARD_CFG_OBSTACLE_FINITE;
    }
    if (!(ob->gain >= QS_R(0))) {
      return QS_ONBOARD_CFG_OBSTACLE_GAIN;
    }
    if (ob->gain > QS_R(0)) {
      if (!(ob->r_in > QS_R(0))) {
        return QS_ONBOARD_CFG_OBSTACLE_R_IN;
      }
      if (!(ob->r_out > ob->r_in)) {
        return QS_ONBOARD_CFG_OBSTACLE_R_OUT;
      }
    }
  }
  for (k = 0; k < sizeof qs_onboard_ranges / sizeof qs_onboard_ranges[0]; ++k) {
    const qs_range_rule_t* r = &qs_onboard_ranges[k];
    const qs_real x = *(const qs_real*)((const char*)c + r->offset);
    if (!((r->lo_closed ? x >= r->lo : x > r->lo) && x <= r->hi)) { /* false for NaN */
      return r->rule;
    }
  }
  if (!(c->thrust_max > c->thrust_min && c->thrust_max > c->m * c->g &&
        c->thrust_max <= QS_REAL_MAX)) {
    return QS_ONBOARD_CFG_THRUST_MAX;
  }
  if (!qs_positive3(c->rate_max)) {
    return QS_ONBOARD_CFG_RATE_MAX;
  }
  if (c->heading_mode != QS_HEADING_HOLD && c->heading_mode != QS_HEADING_EXTERNAL) {
    return QS_ONBOARD_CFG_HEADING_MODE;
  }
  hn = (c->heading_ref_cos * c->heading_ref_cos + c->heading_ref_sin * c->heading_ref_sin) -
       QS_R(1);
  if (!(qs_abs(hn) <= QS_R(1e-3))) {
    return QS_ONBOARD_CFG_HEADING_REF;
  }
  if (!(c->vp_max_substeps >= 1 && c->vp_max_substeps <= QS_VP_MAX_SUBSTEPS)) {
    return QS_ONBOARD_CFG_VP_MAX_SUBSTEPS;
  }
  return QS_CFG_OK;
}

static qs_real qs_clamp_thrust(const qs_onboard_config_t* c, qs_real lam, uint32_t* flags)
{
  if (lam < c->thrust_min) {
    *flags |= QS_FLAG_LAMBDA_FLOOR;
    return c->thrust_min;
  }
  if (lam > c->thrust_max) {
    *flags |= QS_FLAG_THRUST_SATURATED;
    return c->thrust_max;
  }
  return lam;
}

/* ---- clock ---------------------------------------------------------------------------- */


/* ---- init ------------------------------------------------------------------------------ */

/* Init after the range and gain checks and with valid initial measurements: s->cfg set,
 * everything else of *s zero.  QS_OK, or QS_ERR_NUMERIC (then the caller zeroes *s again:
 * s->work was used). */
QS_COLD static qs_status qs_onboard_start(qs_onboard_t* s, const qs_real x0[3],
                                          const qs_real xdot0[3], const qs_real R0[9])
{
  const qs_onboard_config_t* c = &s->cfg;
  qs_vp_eval_t* vp = &s->work.vp;
  qs_real lam0;
  qs_real inv_m; /* 1/kg */
  qs_real mg;
  qs_real scale; /* m, S of step item 5's rounding bound */
  uint32_t flags = 0;
  int k;
  int i;

  /* The configuration as the generated functions take it, packed once (cfg is fixed). */
  scale = qs_pack_obstacles(c, s->obstacle_table);
  qs_pack_gains(c, s->gain_vector);
  /* Step item 5's rounding bound B = F eps (2 D + 3 S), S = max over used slots of
   * ||p_o||_1 + r_in: a move limited to vp_step_fraction D leaves (1 - f) D, which covers B
   * exactly where D ((1 - f) - 2 F eps) > 3 F eps S; elsewhere moves are checked (always,
   * if (1 - f) <= 2 F eps). */
  s->vp_check_slope = (QS_R(1) - QS_R(2) * QS_VP_ROUNDING_UNIT) -
                      c->vp_step_fraction; /* the constant folded: a threshold, not a bound */
  s->vp_check_offset = (QS_R(3) * QS_VP_ROUNDING_UNIT) * scale;
  /* A consistent start: e(0) = 0 (p = x0), e_dot(0) = 0 and v_e(0) = 0 (docs/firmware.md
   * "Init").  lambda(0) = m g (e3 . R0 e3), clamped, and the filter state (qbar, qbar_dot) such
   * that pdot(0) = xdot0 by (11) and m pddot(0) = m g e3 - lambda(0) R0 e3 by (13): then
   * v(0) = -m pddot(0) + m g e3 + b e_dot(0) + k e(0) = lambda(0) R0 e3, v_e(0) = 0, and
   * pddot(0) is the least acceleration with it (gravity's part across R0 e3).  The VP
   * evaluation gives grad phi(x0) and H(x0) pdot: with qbar = qbar_dot = 0 it is pdot = -grad
   * phi; with qbar = qbar0 = (xdot0 + grad phi) / eta it is pdot = xdot0, pddot = -H xdot0. */
  mg = c->m * c->g;
  lam0 = qs_clamp_thrust(c, mg * R0[8], &flags); /* e3 . R0 e3 = R0[8] (column-major) */
  /* Three evaluations at p = x0 under q = 0, on s->qbar and s->qbar_dot (zero from init's
   * memset): at rest (grad phi), with qbar(0) (H xdot0), and the start state itself, which
   * the first step evaluates, so it must be evaluable.  A loop with one call site, not three
   * calls written out: less flash (the onboard flight image's 8 KiB goal). */
  inv_m = QS_R(1) / c->m;
  for (k = 0;; ++k) {
    if (!qs_eval_vp(s, x0, s->qbar, s->qbar_dot, s->zero_terms.grad_phi, vp)) {
      return QS_ERR_NUMERIC; /* e.g. x0 at or inside an active r_in */
    }
    if (k == 2) {
      break;
    }
    for (i = 0; i < 3; ++i) {
      if (k == 0) {
        s->qbar[i] = (xdot0[i] + vp->grad_phi[i]) / c->eta; /* pdot(0) = xdot0 */
      } else { /* eta qbar_dot(0) = pddot(0) + H xdot0, where vp->pddot = -H xdot0 */
        /* (m g e3 - lambda(0) R0 e3) / m: exactly 0 when level and unclamped, any m */
        const qs_real pddot0 = (((i == 2) ? mg : QS_R(0)) - lam0 * R0[6 + i]) * inv_m;
        s->qbar_dot[i] = (pddot0 - vp->pddot[i]) / c->eta;
      }
    }
  }

  s->time = QS_R(0);
  s->time_lo = QS_R(0);
  s->lam = lam0;
  for (i = 0; i < 3; ++i) {
    s->p[i] = x0[i];
  }
  s->flags = flags;
  return QS_OK;
}

QS_COLD qs_status qs_onboard_init(qs_onboard_t* s, const qs_onboard_config_t* cfg,
                                  const qs_real x0[3], const qs_real xdot0[3],
                                  const qs_real R0[9])
{
  int failed;
  qs_status st;
  if (s == NULL) {
    return QS_ERR_NULL;
  }
  memset(s, 0, sizeof *s);
  if (cfg == NULL || x0 == NULL || xdot0 == NULL || R0 == NULL) {
    return QS_ERR_NULL;
  }
  if (qs_onboard_config_check(cfg) != QS_CFG_OK) {
    return QS_ERR_CONFIG;
  }
  failed = qs_first_failed_margin(cfg);
  if (failed >= 0) {
    return QS_ERR_GAIN(failed);
  }
  if (!(qs_finite_n(x0, 3) && qs_finite_n(xdot0, 3) && qs_finite_n(R0, 9) &&
        qs_orthonormal(R0, cfg->orthonormality_tol))) {
    return QS_ERR_INPUT;
  }
  s->cfg = *cfg;
  st = qs_onboard_start(s, x0, xdot0, R0);
  if (st != QS_OK) {
    memset(s, 0, sizeof *s); /* cfg and the scratch were written: zeroed again */
  }
  return st;
}

/* ---- command mailbox --------------------------------------------------------------------- */

qs_status qs_onboard_on_command(qs_onboard_t* s, const qs_real q[3], uint64_t seq, qs_real t)
{
  qs_command_mailbox_t* mb;
  qs_real norm2;
  qs_real bound;
  qs_real scale = QS_R(1);
  uint32_t q_flags = 0u;
  if (s == NULL || q == NULL) {
    return QS_ERR_NULL;
  }
  if (!(s->cfg.m > QS_R(0))) { /* zeroed (init refused or not run); cfg is constant after */
    return QS_ERR_CONFIG;
  }
  mb = &s->mailbox;
  norm2 = qs_dot3(q, q);
  /* false for a NaN or an infinity in q or t (and for a q whose square overflows) */
  if (!(qs_finite(t) && qs_finite(norm2))) {
    mb->ignored = mb->ignored + 1u;
    return QS_ERR_INPUT;
  }
  if (mb->has_command && seq <= mb->seq) {
    mb->ignored = mb->ignored + 1u;
    return QS_ERR_STALE;
  }
  /* Prop. 1 (17) holds for ||q(k)|| <= q_max: a longer q keeps its direction at that norm (a
   * scale of 1 is exact).  It also keeps a finite but absurd q (a buggy master) from driving
   * the VP where the float derivatives overflow near an obstacle, which would fault every
   * later step (docs/firmware.md item 5).  cfg is constant after init: no lock. */
  bound = s->cfg.command_norm_max;
  if (norm2 > bound * bound) {
    scale = bound / QS_SQRT(norm2);
    q_flags = QS_FLAG_COMMAND_LIMITED;
  }
  mb->generation = mb->generation + 1u; /* odd: write in progress */
  QS_BARRIER();
  mb->q[0] = q[0] * scale;
  mb->q[1] = q[1] * scale;
  mb->q[2] = q[2] * scale;
  mb->t = t;
  mb->seq = seq;
  mb->has_command = (int)(1u | q_flags);
  QS_BARRIER();
  mb->generation = mb->generation + 1u; /* even: consistent */
  mb->accepted = mb->accepted + 1u;
  return QS_OK;
}

/* Reader side of the sequence lock; 1 and the command on a consistent read, 0 if the writer
 * kept the mailbox busy for QS_MAILBOX_READ_ATTEMPTS attempts. */
static int qs_read_mailbox(const qs_command_mailbox_t* mb, qs_real q[3], qs_real* t,
                           uint64_t* seq, uint32_t* has)
{
  int attempt;
  for (attempt = 0; attempt < QS_MAILBOX_READ_ATTEMPTS; ++attempt) {
    const uint32_t g1 = mb->generation;
    qs_real qq[3];
    qs_real tt;
    uint64_t ss;
    uint32_t hh;
    QS_BARRIER();
    if (g1 & 1u) {
      continue;
    }
    qq[0] = mb->q[0];
    qq[1] = mb->q[1];
    qq[2] = mb->q[2];
    tt = mb->t;
    ss = mb->seq;
    hh = (uint32_t)mb->has_command;
    QS_BARRIER();
    if (mb->generation == g1) {
      q[0] = qq[0];
      q[1] = qq[1];
      q[2] = qq[2];
      *t = tt;
      *seq = ss;
      *has = hh;
      return 1;
    }
  }
  return 0;
}

qs_status qs_onboard_set_yaw_rate(qs_onboard_t* s, qs_real w3)
{
  if (s == NULL) {
    return QS_ERR_NULL;
  }
  if (!qs_finite(w3)) {
    return QS_ERR_INPUT;
  }
  s->w3_external = w3;
  return QS_OK;
}

QS_COLD qs_status qs_onboard_set_period(qs_onboard_t* s, qs_real dt)
{
  if (s == NULL) {
    return QS_ERR_NULL;
  }
  if (!(s->cfg.m > QS_R(0))) { /* zeroed (init failed or not run) */
    return QS_ERR_CONFIG;
  }
  if (!(dt > QS_R(0) && dt <= QS_R(QS_DT_MAX))) { /* false for NaN */
    return QS_ERR_INPUT;
  }
  return qs_filter_prepare(s, dt) ? QS_OK : QS_ERR_NUMERIC;
}

/* ---- step -------------------------------------------------------------------------------- */

QS_COLD static void qs_safe_output(const qs_onboard_t* s, uint32_t flags,
                                   qs_onboard_output_t* out)
{
  memset(out, 0, sizeof *out);
  if (s != NULL) {
    uint32_t ignored = 0;
    int i;
    /* the VP position, or a pending provisional move's start (item 5) */
    const qs_real* p = s->vp_pending ? s->vp_move_start : s->p;
    out->lam = qs_clamp_thrust(&s->cfg, s->cfg.m * s->cfg.g, &ignored);
    for (i = 0; i < 3; ++i) {
      out->p[i] = p[i];
    }
  }
  out->flags = flags;
}

/* Item 8 (the clock is advanced by the caller, qs_onboard_step). */
QS_COLD static qs_status qs_fault(qs_onboard_t* s, uint32_t flag, qs_status code,
                                  qs_onboard_output_t* out)
{
  qs_safe_output(s, flag, out);
  s->flags = flag;
  s->faults = s->faults + 1u;
  return code;
}

/* Delta(h) = pdot h + pddot h^2/2 + pdddot h^3/6, evaluated per component as
 * (pdot_i * h + (pddot_i * h2) / 2) + (pdddot_i * h3) / 6 with h2 = h * h, h3 = h2 * h. */
static void qs_taylor_delta(const qs_vp_eval_t* vp, qs_real h, qs_real d[3])
{
  const qs_real h2 = h * h;
  const qs_real h3 = h2 * h;
  int i;
  for (i = 0; i < 3; ++i) {
    d[i] = (vp->pdot[i] * h + (vp->pddot[i] * h2) / QS_R(2)) + (vp->pdddot[i] * h3) / QS_R(6);
  }
}

/* Whether p keeps a clearance ||p - p_o|| - r_in >= floor_m to every used slot (gain > 0),
 * the clearance from the generated support test: the arithmetic of qs_eval_vp's clearance,
 * so that the next step's check of the move (item 2) agrees.  Flattened: the support test is
 * inlined here too, so that its one other call, in qs_eval_vp, still is (an out-of-line
 * support test costs every step some 35 instructions per used slot). */
QS_FLATTEN static int qs_keeps_clearance(const qs_onboard_t* s, const qs_real p[3],
                                         qs_real floor_m)
{
  int j;
  for (j = 0; j < QS_MAX_OBSTACLES; ++j) {
    const qs_real* column = &s->obstacle_table[6 * j];
    qs_real active;
    qs_real gap;
    if (column[5] > QS_R(0)) {
      (void)QS_GEN_DIRECT(qs_vp_obstacle_active)(p, column, &active, &gap);
      if (gap < floor_m) {
        return 0;
      }
    }
  }
  return 1;
}

/* Item 5 with an obstacle, for a (sub-)step from p with displacement delta of length nd,
 * clearance D at p and allowed = vp_step_fraction D: delta is limited to length allowed
 * (QS_FLAG_VP_STEP_LIMITED in *flags); returns 0, and the caller moves p by it, outside the
 * rounding band.  Within rounding of r_in (vp_check_slope D <= vp_check_offset, nd finite),
 * with B = QS_VP_ROUNDING_FACTOR epsilon (2 D + 3 S): delta is limited to D - 2B too, where
 * that is positive, and p += delta here; where it is not (D <= 2B: the cut would leave less
 * than the rounding), only if the move leaves a clearance >= min(D, B) (qs_keeps_clearance),
 * else p holds.  So the VP never closes in on r_in below B, and moves away always pass.  Returns 1,
 * with QS_FLAG_VP_STEP_LIMITED (whether or not delta was cut).  A move taken there is
 * provisional (s->work.provisional = 1, from s->work.move_start, and s->work.move_floor =
 * min(D, B)): its end is not evaluated here but by the next step's item 2, which returns the
 * VP to the move's start unless that evaluation is finite and leaves a clearance >=
 * min(D, B) (QS_FLAG_VP_MOVE_REFUSED): one VP evaluation per step, where checking the end
 * here took a second one.  A non-finite nd takes the ordinary path, whose finiteness test
 * faults (item 8). */
static int qs_vp_move(qs_onboard_t* s, qs_real D, qs_real allowed, qs_real nd, qs_real delta[3],
                      qs_real p[3], uint32_t* flags)
{
  const int near = !(s->vp_check_slope * D > s->vp_check_offset) && qs_finite(nd);
  /* B = 2 F eps D + 3 F eps S, the second term precomputed by init */
  const qs_real bound = (QS_R(2) * QS_VP_ROUNDING_UNIT) * D + s->vp_check_offset;
  const qs_real cap = D - QS_R(2) * bound;
  qs_real limit = allowed;
  int i;
  if (near && cap > QS_R(0) && cap < limit) {
    limit = cap;
  }
  if (nd > limit) {
    const qs_real scale = limit / nd;
    for (i = 0; i < 3; ++i) {
      delta[i] = delta[i] * scale;
    }
    *flags |= QS_FLAG_VP_STEP_LIMITED;
  }
  if (!near) {
    return 0;
  }
  *flags |= QS_FLAG_VP_STEP_LIMITED;
  for (i = 0; i < 3; ++i) {
    s->work.move_start[i] = p[i];
    p[i] = p[i] + delta[i];
  }
  s->work.move_floor = (D < bound) ? D : bound;
  if (cap > QS_R(0) || qs_keeps_clearance(s, p, s->work.move_floor)) {
    s->work.provisional = 1;
  } else { /* p holds */
    for (i = 0; i < 3; ++i) {
      p[i] = s->work.move_start[i];
    }
  }
  return 1;
}

/* Largest VP displacement a sub-step may make: a fraction of the clearance D to the nearest
 * active r_in, never negative (D can round to <= 0 right at r_in; a negative bound would
 * reverse the step towards the obstacle). */
static qs_real qs_allowed_step(const qs_onboard_config_t* c, qs_real D)
{
  const qs_real allowed = c->vp_step_fraction * D;
  return (allowed > QS_R(0)) ? allowed : QS_R(0);
}

/* Item 1: the command from the mailbox (or the reader's copy when it is busy) with the
 * link-timeout ramp; returns the item's flags. */
static uint32_t qs_command(qs_onboard_t* s, qs_real q_used[3])
{
  const qs_onboard_config_t* c = &s->cfg;
  uint32_t flags = s->cmd_limited; /* of the command in use (kept while the mailbox is busy) */
  qs_real q_cmd[3];
  qs_real t_cmd;
  uint64_t seq;
  uint32_t has;
  int i;
  if (qs_read_mailbox(&s->mailbox, q_cmd, &t_cmd, &seq, &has)) {
    if (has && !(s->cmd_valid && seq == s->cmd_seq)) { /* a command not read before */
      s->cmd_q[0] = q_cmd[0];
      s->cmd_q[1] = q_cmd[1];
      s->cmd_q[2] = q_cmd[2];
      s->cmd_seq = seq;
      s->cmd_valid = 1;
      flags = has & QS_FLAG_COMMAND_LIMITED; /* flags was cmd_limited alone */
      s->cmd_limited = flags;
      s->cmd_t = t_cmd;
      /* A stamp ahead of the clock would not age (the link timeout could not fire): such a
       * command is aged from this step instead, and counted. */
      if (t_cmd > s->time) {
        s->cmd_t = s->time;
        s->stamps_ahead = s->stamps_ahead + 1u;
      }
    }
  } else {
    flags |= QS_FLAG_MAILBOX_BUSY;
  }
  if (!s->cmd_valid) {
    flags |= QS_FLAG_NO_COMMAND;
    q_used[0] = q_used[1] = q_used[2] = QS_R(0);
  } else {
    /* The age on the compensated clock: (time - t_cmd) is exact while t_cmd >= time / 2. */
    const qs_real age = (s->time - s->cmd_t) + s->time_lo;
    if (age > c->command_timeout) {
      qs_real f = QS_R(1) - (age - c->command_timeout) / c->command_ramp;
      if (f < QS_R(0)) {
        f = QS_R(0);
      }
      for (i = 0; i < 3; ++i) {
        q_used[i] = f * s->cmd_q[i];
      }
      flags |= QS_FLAG_LINK_TIMEOUT;
    } else {
      for (i = 0; i < 3; ++i) {
        q_used[i] = s->cmd_q[i];
      }
    }
  }
  return flags;
}

/* Item 3's heading law: w3. */
static qs_real qs_heading_w3(const qs_onboard_t* s, const qs_real R[9])
{
  const qs_onboard_config_t* c = &s->cfg;
  if (c->heading_mode == QS_HEADING_EXTERNAL) {
    return s->w3_external;
  } else {
    const qs_real r00 = R[0];
    const qs_real r10 = R[1];
    const qs_real nrm = QS_SQRT(r00 * r00 + r10 * r10);
    qs_real sin_err = QS_R(0);
    if (!(nrm < QS_R(1e-6))) {
      sin_err = (r10 * c->heading_ref_cos - r00 * c->heading_ref_sin) / nrm;
    }
    return -c->heading_gain * sin_err;
  }
}

/* Items 0-8 of docs/firmware.md for valid pointers, except the clock (qs_onboard_step). */
static qs_status qs_step(qs_onboard_t* s, const qs_real x[3], const qs_real xdot[3],
                         const qs_real R[9], qs_real dt, qs_onboard_output_t* out)
{
  const qs_onboard_config_t* c;
  uint32_t flags;
  qs_real q_used[3];
  qs_vp_eval_t* vp;  /* s->work.vp: (11)-(14) at the current (sub-)step start, one at a time
                        (a refusing step copies in the one kept at the move's start, item 2) */
  qs_real* p_new;    /* s->work.p, .qbar, .qbar_dot: the state being advanced (item 5) */
  qs_real* qbar_new;
  qs_real* qbar_dot_new;
  qs_real lamdot;
  qs_real lam_new;
  int have_obstacle;
  qs_real allowed = QS_R(0);
  qs_real d_full[3];        /* the VP displacement of a full step (with an obstacle) */
  qs_real norm_full = QS_R(0);
  int n;
  int k;
  int i;

  c = &s->cfg;
  vp = &s->work.vp;
  p_new = s->work.p;
  qbar_new = s->work.qbar;
  qbar_dot_new = s->work.qbar_dot;

  /* 0. Validate. */
  /* R by columns: short sums that the compiler unrolls. */
  if (!(qs_finite(((dt + qs_sum_n(x, 3)) + qs_sum_n(xdot, 3)) +
                  ((qs_sum_n(&R[0], 3) + qs_sum_n(&R[3], 3)) + qs_sum_n(&R[6], 3))) &&
        dt > QS_R(0) && dt <= QS_R(QS_DT_MAX))) {
    return qs_fault(s, QS_FLAG_FAULT_INPUT, QS_ERR_INPUT, out);
  }
  if (!qs_orthonormal(R, c->orthonormality_tol)) {
    return qs_fault(s, QS_FLAG_FAULT_ATTITUDE, QS_ERR_INPUT, out);
  }

  /* 1. Command. */
  flags = qs_command(s, q_used);

  /* 2. Reference at t_n: at p; where p is a provisional move (item 5) that fails its check
   * here, at the move's start, with the evaluation the moving step made there, and the VP
   * holds for this step. */
  s->work.vp_holds = 0;
  s->work.provisional = 0;
  {
    const qs_real* p_ref = s->p;
    if (!qs_eval_vp(s, s->p, s->qbar, s->qbar_dot, q_used, vp) ||
        (s->vp_pending && vp->clearance < s->vp_pending_floor)) {
      if (!s->vp_pending) {
        goto numeric_fault;
      }
      p_ref = s->vp_move_start;
      *vp = s->vp_move_start_eval;
      s->work.vp_holds = 1;
      flags |= QS_FLAG_VP_MOVE_REFUSED | QS_FLAG_VP_STEP_LIMITED;
    }
    /* The state advanced by item 5, on copies in s->work (committed only without fault);
     * p_new is x_d until then. */
    for (i = 0; i < 3; ++i) {
      p_new[i] = p_ref[i];
      qbar_new[i] = s->qbar[i];
      qbar_dot_new[i] = s->qbar_dot[i];
    }
  }

  /* 3. Controller and 4. haptic feedback. */
  {
    qs_ctrl_eval_t ctl;
    qs_real y[3];
    int law = 0;
    if (!qs_eval_controller(s, x, xdot, R, p_new, vp, qs_heading_w3(s, R), &ctl)) {
      goto numeric_fault;
    }
    for (i = 0; i < 3; ++i) {
      const qs_real lim = c->rate_max[i];
      if (!(qs_abs(ctl.w[i]) <= lim)) {
        ctl.w[i] = (ctl.w[i] > QS_R(0)) ? lim : -lim;
        flags |= QS_FLAG_RATE_SATURATED;
        law |= i < 2;
      }
    }
    if (law) { /* w3 does not enter (7)-(9): (7) holds with it clamped */
      flags |= QS_FLAG_LAW_INVALID;
    }
    if (!qs_eval_haptic(s, xdot, vp->grad_phi, y)) {
      goto numeric_fault;
    }
    /* Item 7's outputs (values at t_n), written now that x, xdot and R (which may alias
     * *out) are no longer read; a later fault overwrites all of *out with the safe command. */
    lamdot = ctl.lamdot;
    out->lam = s->lam;
    for (i = 0; i < 3; ++i) {
      out->w[i] = ctl.w[i];
      out->y[i] = y[i];
      out->v_e[i] = ctl.v_e[i];
      out->p[i] = p_new[i];
      out->pdot[i] = vp->pdot[i];
    }
    out->phi = vp->phi;
  }

  /* 5. VP and filter over dt. */
  {
    n = 1;
    /* the clearance at p_new, from item 2; a VP that holds is not split */
    have_obstacle = vp->has_obstacle && !s->work.vp_holds;
    if (have_obstacle) {
      allowed = qs_allowed_step(c, vp->clearance);
      qs_taylor_delta(vp, dt, d_full);
      norm_full = qs_norm3(d_full);
      while (n < c->vp_max_substeps && !(norm_full / (qs_real)n <= allowed)) {
        ++n;
      }
      if (n > 1) {
        flags |= QS_FLAG_VP_SUBSTEPPED;
      }
    }
  }
  {
    const qs_real h = dt / (qs_real)n;
    for (k = 0; k < n; ++k) {
      if (!s->work.vp_holds) {
        qs_real delta[3];
        if (k > 0) { /* the VP at this sub-step's start (k = 0: the evaluation of item 2) */
          if (!qs_eval_vp(s, p_new, qbar_new, qbar_dot_new, q_used, vp)) {
            goto numeric_fault;
          }
          allowed = qs_allowed_step(c, vp->clearance);
        }
        if (have_obstacle && n == 1) { /* h = dt: the displacement and norm of the test */
          for (i = 0; i < 3; ++i) {
            delta[i] = d_full[i];
          }
        } else {
          qs_taylor_delta(vp, h, delta);
        }
        if (have_obstacle && qs_vp_move(s, vp->clearance, allowed,
                                        (n == 1) ? norm_full : qs_norm3(delta), delta,
                                        p_new, &flags)) {
          /* a provisional move (or none): the VP holds for the rest of the step, so vp
           * stays the evaluation at the move's start (committed with it below) */
          s->work.vp_holds = 1;
        } else {
          for (i = 0; i < 3; ++i) {
            p_new[i] = p_new[i] + delta[i];
          }
        }
        if (!qs_finite_n(p_new, 3)) {
          goto numeric_fault;
        }
      }
      if (!qs_eval_filter(s, qbar_new, qbar_dot_new, q_used, h)) {
        goto numeric_fault;
      }
    }
  }

  /* 6. Thrust: forward Euler, clamped (the clamp of the state is the anti-windup). */
  lam_new = s->lam + lamdot * dt;
  if (!qs_finite(lam_new)) {
    goto numeric_fault;
  }
  lam_new = qs_clamp_thrust(c, lam_new, &flags);
  if (flags & (QS_FLAG_THRUST_SATURATED | QS_FLAG_LAMBDA_FLOOR)) {
    flags |= QS_FLAG_LAW_INVALID;
  }

  /* 7. Output (its values were written after item 4; the flags now) and commit. */
  out->flags = flags;
  s->lam = lam_new;
  for (i = 0; i < 3; ++i) {
    s->p[i] = p_new[i];
    s->qbar[i] = qbar_new[i];
    s->qbar_dot[i] = qbar_dot_new[i];
    s->q_used[i] = q_used[i];
  }
  /* a refusing step makes no move (it holds from item 2), so work.provisional is 0 */
  s->vp_pending = s->work.provisional;
  if (s->work.provisional) {
    s->vp_pending_floor = s->work.move_floor;
    s->vp_move_start_eval = *vp;
    for (i = 0; i < 3; ++i) {
      s->vp_move_start[i] = s->work.move_start[i];
    }
  }
  s->flags = flags;
  s->steps = s->steps + 1u;
  return QS_OK;

numeric_fault: /* item 8: a computed value was not finite (one exit for every item) */
  return qs_fault(s, QS_FLAG_FAULT_NUMERIC, QS_ERR_NUMERIC, out);
}

qs_status qs_onboard_step(qs_onboard_t* s, const qs_real x[3], const qs_real xdot[3],
                          const qs_real R[9], qs_real dt, qs_onboard_output_t* out)
{
  qs_status st;
  if (out == NULL) {
    return QS_ERR_NULL;
  }
  if (s == NULL || x == NULL || xdot == NULL || R == NULL) {
    qs_safe_output(s, QS_FLAG_FAULT_INPUT, out);
    return QS_ERR_NULL;
  }
  if (!(s->cfg.m > QS_R(0))) { /* zeroed (init failed or not run): no hover thrust known */
    qs_safe_output(NULL, QS_FLAG_FAULT_INPUT, out);
    return QS_ERR_CONFIG;
  }
  st = qs_step(s, x, xdot, R, dt, out);
  /* Item 7 / 8: the clock advances by dt after a step and after a fault, if dt is valid. */
  if (dt > QS_R(0) && dt <= QS_R(QS_DT_MAX)) { /* false for NaN */
    qs_clock_advance(&s->time, &s->time_lo, dt);
  }
  return st;
}
