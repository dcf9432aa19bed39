/* test_onboard.c -- qs_onboard_init / on_command / step (docs/firmware.md). */
#define _POSIX_C_SOURCE 200809L /* pthreads: the mailbox stress test */
#include "qs_test.h"

#include <float.h>
#include <pthread.h>
#include <stdint.h>
#include <time.h>

#if QS_REAL_IS_DOUBLE
#include "qs_controller.h"
#include "qs_filter_step.h"
#include "qs_gain_margins.h"
#include "qs_haptic.h"
#include "qs_vp.h"
#define GEN(name) name
#define GENM(prefix, field) prefix##_##field
#else
#include "qs_controller_f32.h"
#include "qs_filter_step_f32.h"
#include "qs_gain_margins_f32.h"
#include "qs_haptic_f32.h"
#include "qs_vp_f32.h"
#define GEN(name) name##_f32
#define GENM(prefix, field) prefix##_F32_##field
#endif

/* Work arrays of a generated function, sized by its QS_*_SZ_* macros, arg/res cleared. */
#define NZ(n) ((n) > 0 ? (n) : 1)
#define GEN_WORK(PREFIX)                                            \
  const qs_real* arg[NZ(GENM(PREFIX, SZ_ARG))] = {NULL};            \
  qs_real* res[NZ(GENM(PREFIX, SZ_RES))] = {NULL};                  \
  casadi_int iw[NZ(GENM(PREFIX, SZ_IW))];                           \
  qs_real work[NZ(GENM(PREFIX, SZ_W))]

/* Relative tolerance of the precision under test. */
#define TOL (QS_REAL_IS_DOUBLE ? 1e-12 : 2e-6)

static const qs_real I3[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
static const qs_real ZERO3[3] = {0, 0, 0};

/* The non-finite values the finiteness tests inject, and a finite value near the largest of
 * the precision under test (two of them overflow a sum). */
static const double NONFINITE[3] = {(double)NAN, (double)INFINITY, -(double)INFINITY};
#define HUGE_FINITE (QS_REAL_IS_DOUBLE ? (qs_real)1e308 : (qs_real)3e38)

/* examples/hummingbird.toml plus limits and safeguards. */
static qs_onboard_config_t default_cfg(void)
{
  qs_onboard_config_t c;
  memset(&c, 0, sizeof c);
  c.m = QS_R(0.5);
  c.g = QS_R(9.81);
  c.b = QS_R(2.0);
  c.k = QS_R(2.0);
  c.gamma = QS_R(10.0);
  c.alpha = QS_R(6.0);
  c.eps = QS_R(2.0);
  c.eta = QS_R(10.0);
  c.bp = QS_R(4.0);
  c.epsbar = QS_R(3.0);
  c.obstacles[0].position[0] = QS_R(3.0);
  c.obstacles[0].position[1] = QS_R(0.0);
  c.obstacles[0].position[2] = QS_R(-1.0);
  c.obstacles[0].r_in = QS_R(0.5);
  c.obstacles[0].r_out = QS_R(1.5);
  c.obstacles[0].gain = QS_R(1.0);
  c.thrust_min = QS_R(0.5);
  c.thrust_max = QS_R(15.0);
  c.rate_max[0] = QS_R(3.0);
  c.rate_max[1] = QS_R(3.0);
  c.rate_max[2] = QS_R(1.5);
  c.command_timeout = QS_R(0.2);
  c.command_ramp = QS_R(0.5);
  c.command_norm_max = QS_R(0.12);
  c.heading_mode = QS_HEADING_HOLD;
  c.heading_gain = QS_R(1.0);
  c.heading_ref_cos = QS_R(1.0);
  c.heading_ref_sin = QS_R(0.0);
  c.orthonormality_tol = QS_R(1e-3);
  c.vp_step_fraction = QS_R(0.5);
  c.vp_max_substeps = 8;
  return c;
}

static void rot_x(double a, qs_real R[9])
{
  const qs_real c = (qs_real)cos(a);
  const qs_real s = (qs_real)sin(a);
  const qs_real r[9] = {1, 0, 0, 0, c, s, 0, -s, c};
  memcpy(R, r, sizeof r);
}

static void rot_z(double a, qs_real R[9])
{
  const qs_real c = (qs_real)cos(a);
  const qs_real s = (qs_real)sin(a);
  const qs_real r[9] = {c, s, 0, -s, c, 0, 0, 0, 1};
  memcpy(R, r, sizeof r);
}

static int finite_r(qs_real x)
{
  return (x - x) == QS_R(0);
}

static int output_finite(const qs_onboard_output_t* o)
{
  int ok = finite_r(o->lam) && finite_r(o->phi);
  int i;
  for (i = 0; i < 3; ++i) {
    ok = ok && finite_r(o->w[i]) && finite_r(o->y[i]) && finite_r(o->v_e[i]) &&
         finite_r(o->p[i]) && finite_r(o->pdot[i]);
  }
  return ok;
}

static void pack_gains(const qs_onboard_config_t* c, qs_real g[7])
{
  g[0] = c->m;
  g[1] = c->g;
  g[2] = c->b;
  g[3] = c->k;
  g[4] = c->gamma;
  g[5] = c->alpha;
  g[6] = c->eps;
}

static void pack_obstacles(const qs_onboard_config_t* c, qs_real o[24])
{
  int j;
  for (j = 0; j < 4; ++j) {
    o[6 * j + 0] = c->obstacles[j].position[0];
    o[6 * j + 1] = c->obstacles[j].position[1];
    o[6 * j + 2] = c->obstacles[j].position[2];
    o[6 * j + 3] = c->obstacles[j].r_in;
    o[6 * j + 4] = c->obstacles[j].r_out;
    o[6 * j + 5] = c->obstacles[j].gain;
  }
}

/* Independent calls of the generated functions. */
/* qbar_ddot of the filter (12) under the command q, in the runtime's order of operations
 * (k' = b'^2): (b'^2) (q - qbar) - (2 b') qbar_dot. */
static void filter_accel(const qs_onboard_config_t* c, const qs_real q[3], const qs_real qb[3],
                         const qs_real qbd[3], qs_real qbdd[3])
{
  int i;
  for (i = 0; i < 3; ++i) {
    qbdd[i] = (c->bp * c->bp) * (q[i] - qb[i]) - (QS_R(2) * c->bp) * qbd[i];
  }
}

static void call_vp(const qs_onboard_config_t* c, const qs_real p[3], const qs_real qb[3],
                    const qs_real qbd[3], const qs_real qbdd[3], qs_real pdot[3],
                    qs_real pddot[3], qs_real pdddot[3], qs_real grad[3], qs_real* phi)
{
  qs_real obst[24];
  GEN_WORK(QS_VP);
  pack_obstacles(c, obst);
  arg[GENM(QS_VP, ARG_P)] = p;
  arg[GENM(QS_VP, ARG_QBAR)] = qb;
  arg[GENM(QS_VP, ARG_QBAR_DOT)] = qbd;
  arg[GENM(QS_VP, ARG_QBAR_DDOT)] = qbdd;
  arg[GENM(QS_VP, ARG_ETA)] = &c->eta;
  arg[GENM(QS_VP, ARG_OBSTACLES)] = obst;
  res[GENM(QS_VP, RES_PDOT)] = pdot;
  res[GENM(QS_VP, RES_PDDOT)] = pddot;
  res[GENM(QS_VP, RES_PDDDOT)] = pdddot;
  res[GENM(QS_VP, RES_GRAD_PHI)] = grad;
  res[GENM(QS_VP, RES_PHI)] = phi;
  QS_CHECK(GEN(qs_vp)(arg, res, iw, work, 0) == 0);
}

static void call_controller(const qs_onboard_config_t* c, const qs_real x[3],
                            const qs_real xdot[3], const qs_real R[9], qs_real lam,
                            const qs_real xd[3], const qs_real xd1[3], const qs_real xd2[3],
                            const qs_real xd3[3], qs_real w3, qs_real* lamdot, qs_real w_out[3],
                            qs_real v_e[3])
{
  qs_real gains[7];
  GEN_WORK(QS_CONTROLLER);
  pack_gains(c, gains);
  arg[GENM(QS_CONTROLLER, ARG_X)] = x;
  arg[GENM(QS_CONTROLLER, ARG_XDOT)] = xdot;
  arg[GENM(QS_CONTROLLER, ARG_R)] = R;
  arg[GENM(QS_CONTROLLER, ARG_LAM)] = &lam;
  arg[GENM(QS_CONTROLLER, ARG_XD)] = xd;
  arg[GENM(QS_CONTROLLER, ARG_XD_DOT)] = xd1;
  arg[GENM(QS_CONTROLLER, ARG_XD_DDOT)] = xd2;
  arg[GENM(QS_CONTROLLER, ARG_XD_DDDOT)] = xd3;
  arg[GENM(QS_CONTROLLER, ARG_W3)] = &w3;
  arg[GENM(QS_CONTROLLER, ARG_GAINS)] = gains;
  res[GENM(QS_CONTROLLER, RES_LAMDOT)] = lamdot;
  res[GENM(QS_CONTROLLER, RES_W)] = w_out;
  res[GENM(QS_CONTROLLER, RES_V_E)] = v_e;
  QS_CHECK(GEN(qs_controller)(arg, res, iw, work, 0) == 0);
}

/* Filter (12) over dt from (qb, qbd) under q by the generated qs_filter_step. */
static void call_filter_step(const qs_onboard_config_t* c, const qs_real qb[3],
                             const qs_real qbd[3], const qs_real q[3], qs_real dt,
                             qs_real qb_new[3], qs_real qbd_new[3])
{
  GEN_WORK(QS_FILTER_STEP);
  arg[GENM(QS_FILTER_STEP, ARG_QBAR)] = qb;
  arg[GENM(QS_FILTER_STEP, ARG_QBAR_DOT)] = qbd;
  arg[GENM(QS_FILTER_STEP, ARG_Q)] = q;
  arg[GENM(QS_FILTER_STEP, ARG_BP)] = &c->bp;
  arg[GENM(QS_FILTER_STEP, ARG_DT)] = &dt;
  res[GENM(QS_FILTER_STEP, RES_QBAR)] = qb_new;
  res[GENM(QS_FILTER_STEP, RES_QBAR_DOT)] = qbd_new;
  QS_CHECK(GEN(qs_filter_step)(arg, res, iw, work, 0) == 0);
}

static qs_status init_default(qs_onboard_t* s, const qs_onboard_config_t* c)
{
  return qs_onboard_init(s, c, ZERO3, ZERO3, I3);
}

/* ---- init ------------------------------------------------------------------------------ */

/* At rest and level outside every obstacle's influence init leaves the filter exactly at
 * rest and lambda(0) = m g, whatever m (m = 0.83: lambda(0) / m is not g in float; the start
 * divides m g - lambda(0) by m, which is exactly 0). */
static void test_init_at_rest_leaves_the_filter_at_rest(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  static const double masses[3] = {0.5, 0.83, 0.61};
  int k;
  int i;
  for (k = 0; k < 3; ++k) {
    c.m = (qs_real)masses[k];
    c.thrust_min = QS_R(0.1) * c.m * c.g;
    c.thrust_max = QS_R(2.5) * c.m * c.g; /* > m g, a configuration rule */
    QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, I3) == QS_OK);
    QS_CHECK(s.lam == c.m * c.g && s.flags == 0u);
    for (i = 0; i < 3; ++i) {
      QS_CHECK(s.qbar[i] == 0 && s.qbar_dot[i] == 0);
    }
  }
}

static void test_init_level_hover(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_real lamdot;
  qs_real w[3];
  qs_real v_e[3];
  const qs_real w3 = 0;
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(s.lam == c.m * c.g); /* exactly m g: v(0) = m g e3 */
  QS_CHECK(s.flags == 0u);
  QS_CHECK(s.time == QS_R(0));
  QS_CHECK(s.p[0] == 0 && s.p[1] == 0 && s.p[2] == 0);
  QS_CHECK(s.qbar[0] == 0 && s.qbar_dot[2] == 0);
  QS_CHECK(s.mailbox.has_command == 0 && s.mailbox.generation == 0u);
  QS_CHECK(s.cfg.m == c.m);
  /* v_e(0) = 0 through the generated controller itself. */
  call_controller(&c, ZERO3, ZERO3, I3, s.lam, s.p, ZERO3, ZERO3, ZERO3, w3, &lamdot, w, v_e);
  QS_CHECK_NEAR(v_e[0], 0.0, 1e-6);
  QS_CHECK_NEAR(v_e[1], 0.0, 1e-6);
  QS_CHECK_NEAR(v_e[2], 0.0, 1e-6);
  QS_CHECK_NEAR(lamdot, 0.0, 1e-5);
  QS_CHECK_NEAR(w[0], 0.0, 1e-6);
  QS_CHECK_NEAR(w[1], 0.0, 1e-6);
}

/* The consistent start of docs/firmware.md "Init", checked through the generated qs_vp and
 * qs_controller at the state init leaves: e(0) = 0, e_dot(0) = pdot(0) - xdot0 = 0 and
 * v_e(0) = 0 (all three components), lambda(0) = clamp(m g (e3 . R0 e3)). */
static void check_consistent_start(const qs_onboard_config_t* c, const qs_onboard_t* s,
                                   const qs_real x0[3], const qs_real xdot0[3],
                                   const qs_real R[9])
{
  qs_real pdot[3], pddot[3], pdddot[3], grad[3], qbdd[3], phi;
  qs_real lamdot, w[3], v_e[3];
  int i;
  filter_accel(c, ZERO3, s->qbar, s->qbar_dot, qbdd); /* (12) under q = 0: no command yet */
  call_vp(c, x0, s->qbar, s->qbar_dot, qbdd, pdot, pddot, pdddot, grad, &phi);
  call_controller(c, x0, xdot0, R, s->lam, x0, pdot, pddot, pdddot, 0, &lamdot, w, v_e);
  for (i = 0; i < 3; ++i) {
    QS_CHECK(s->p[i] == x0[i]);
    QS_CHECK_NEAR(pdot[i], xdot0[i], 1e-5 * (1.0 + fabs((double)xdot0[i])));
    QS_CHECK_NEAR(v_e[i], 0.0, 1e-4 * (double)c->m * (double)c->g);
  }
}

/* Tilted, moving, inside an obstacle's influence: every component of v_e(0) is 0, the VP
 * starts with the vehicle's velocity, lambda(0) = m g cos(tilt). */
static void test_init_tilted_moving_near_obstacle(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_real R[9];
  const qs_real x0[3] = {QS_R(2.0), QS_R(0.2), QS_R(-0.4)}; /* 1.18 m from the obstacle */
  const qs_real xdot0[3] = {QS_R(0.5), QS_R(-0.2), QS_R(0.1)};
  qs_real pdot[3], pddot[3], pdddot[3], grad[3], phi;
  rot_x(0.3, R);
  QS_CHECK(qs_onboard_init(&s, &c, x0, xdot0, R) == QS_OK);
  call_vp(&c, x0, ZERO3, ZERO3, ZERO3, pdot, pddot, pdddot, grad, &phi);
  QS_CHECK(phi > 0 && !(grad[0] == 0)); /* the obstacle is active here */
  QS_CHECK(s.lam == c.m * c.g * R[8] && s.flags == 0u);
  check_consistent_start(&c, &s, x0, xdot0, R);
  QS_CHECK(!(s.qbar[0] == 0) && !(s.qbar_dot[1] == 0)); /* the filter does the work */
}

/* The step's VP (the generated per-obstacle pieces summed over the active obstacles only) is
 * the generated whole-table qs_vp bit for bit: three obstacles, overlapping influence
 * regions, one unused slot, the VP at points inside none, one or two r_out. */
static void test_vp_pieces_equal_qs_vp_bitwise(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_real R[9];
  uint32_t lcg = 12345u;
  int within[3] = {0, 0, 0};
  int compared[2] = {0, 0}; /* moving-state comparisons without / with an active obstacle */
  int k;
  c.obstacles[1].position[0] = QS_R(3.0);
  c.obstacles[1].position[1] = QS_R(1.2);
  c.obstacles[1].position[2] = QS_R(-1.0);
  c.obstacles[1].r_in = QS_R(0.3);
  c.obstacles[1].r_out = QS_R(1.4);
  c.obstacles[1].gain = QS_R(0.7);
  c.obstacles[3].position[0] = QS_R(1.5);
  c.obstacles[3].position[1] = QS_R(-1.0);
  c.obstacles[3].position[2] = QS_R(-2.0);
  c.obstacles[3].r_in = QS_R(0.4);
  c.obstacles[3].r_out = QS_R(1.2);
  c.obstacles[3].gain = QS_R(1.5);
  rot_x(0.0, R);
  for (k = 0; k < 400; ++k) {
    qs_real x0[3];
    qs_real pdot[3], pddot[3], pdddot[3], grad[3], phi;
    int i, j, n_in = 0;
    for (i = 0; i < 3; ++i) {
      lcg = lcg * 1664525u + 1013904223u;
      x0[i] = (i == 0 ? QS_R(1.0) : (i == 1 ? QS_R(-1.5) : QS_R(-3.0))) +
              QS_R(3.5) * (qs_real)(lcg >> 8) / (qs_real)(1u << 24);
    }
    for (j = 0; j < 4; ++j) {
      const qs_obstacle_t* ob = &c.obstacles[j];
      double d2 = 0.0;
      for (i = 0; i < 3; ++i) {
        const double di = (double)x0[i] - (double)ob->position[i];
        d2 += di * di;
      }
      const double r_in = (double)ob->r_in;
      const double r_out = (double)ob->r_out;
      if (ob->gain > 0 && d2 <= r_in * r_in * 1.02) {
        n_in = -100; /* inside (or at) an r_in: no valid state, skip the point */
      } else if (ob->gain > 0 && d2 < r_out * r_out) {
        ++n_in;
      }
    }
    if (n_in < 0) {
      continue;
    }
    within[n_in > 2 ? 2 : n_in] += 1;
    QS_CHECK(qs_onboard_init(&s, &c, x0, ZERO3, R) == QS_OK);
    { /* init's last evaluation: at its start state, under q = 0 */
      qs_real qbdd0[3];
      filter_accel(&c, ZERO3, s.qbar, s.qbar_dot, qbdd0);
      call_vp(&c, x0, s.qbar, s.qbar_dot, qbdd0, pdot, pddot, pdddot, grad, &phi);
    }
    QS_CHECK(memcmp(s.work.vp.pdot, pdot, sizeof pdot) == 0);
    QS_CHECK(memcmp(s.work.vp.pddot, pddot, sizeof pddot) == 0);
    QS_CHECK(memcmp(s.work.vp.pdddot, pdddot, sizeof pdddot) == 0);
    QS_CHECK(memcmp(s.work.vp.grad_phi, grad, sizeof grad) == 0);
    QS_CHECK(memcmp(&s.work.vp.phi, &phi, sizeof phi) == 0);
    {
      /* The same at a moving filter state: two steps under a command; the second step's
       * evaluation (at the state its start) against qs_vp there.  Without an active
       * obstacle qs_vp_free gives pddot, pdddot: equal as values (qs_vp subtracts a +0 pdot
       * term, which can only change the sign of an exact zero). */
      const qs_real q[3] = {QS_R(0.08), QS_R(-0.06), QS_R(0.04)}; /* within command_norm_max */
      qs_real p0[3], qb0[3], qbd0[3], qbdd[3];
      qs_onboard_output_t out;
      const qs_real dt = QS_R(0.005);
      QS_CHECK(qs_onboard_on_command(&s, q, 1u, 0) == QS_OK);
      QS_CHECK(qs_onboard_step(&s, x0, ZERO3, R, dt, &out) == QS_OK);
      for (i = 0; i < 3; ++i) {
        p0[i] = s.p[i];
        qb0[i] = s.qbar[i];
        qbd0[i] = s.qbar_dot[i];
      }
      filter_accel(&c, q, qb0, qbd0, qbdd);
      QS_CHECK(qs_onboard_step(&s, x0, ZERO3, R, dt, &out) == QS_OK);
      QS_CHECK(!(qb0[0] == QS_R(0)) && !(qbd0[0] == QS_R(0)));
      if (out.flags & QS_FLAG_VP_SUBSTEPPED) {
        continue; /* near an r_in: s.work.vp is the last sub-step's evaluation */
      }
      compared[n_in > 0] += 1;
      call_vp(&c, p0, qb0, qbd0, qbdd, pdot, pddot, pdddot, grad, &phi);
      QS_CHECK(memcmp(s.work.vp.pdot, pdot, sizeof pdot) == 0);
      QS_CHECK(memcmp(s.work.vp.grad_phi, grad, sizeof grad) == 0);
      QS_CHECK(memcmp(&s.work.vp.phi, &phi, sizeof phi) == 0);
      for (i = 0; i < 3; ++i) {
        QS_CHECK(s.work.vp.pddot[i] == pddot[i] && s.work.vp.pdddot[i] == pdddot[i]);
      }
      if (n_in > 0) { /* with an active obstacle the chain is the same: bit for bit */
        QS_CHECK(memcmp(s.work.vp.pddot, pddot, sizeof pddot) == 0);
        QS_CHECK(memcmp(s.work.vp.pdddot, pdddot, sizeof pdddot) == 0);
      }
    }
  }
  /* every case occurred: outside all, inside one, inside two influence regions */
  QS_CHECK(within[0] > 20 && within[1] > 20 && within[2] > 5);
  QS_CHECK(compared[0] > 20 && compared[1] > 20);
}

static void test_init_clamps_lambda(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_real R[9];
  const qs_real fast_up[3] = {0, 0, QS_R(-20.0)};
  /* lambda(0) = m g (e3 . R0 e3): below thrust_min when tilted past about 84 degrees (and
   * negative upside down) -> the floor; thrust_max > m g (a configuration rule), so the
   * ceiling needs e3 . R0 e3 > 1 (below).  v_e(0) = 0 with the clamped thrust too (the
   * filter state takes it). */
  rot_x(2.0, R); /* e3 . R0 e3 = cos 2 < 0 */
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, fast_up, R) == QS_OK);
  QS_CHECK(s.lam == c.thrust_min);
  QS_CHECK(s.flags == QS_FLAG_LAMBDA_FLOOR);
  check_consistent_start(&c, &s, ZERO3, fast_up, R);
  /* level and climbing fast: m g, no clamp (e_dot(0) = 0, so xdot0 does not enter v(0)) */
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, fast_up, I3) == QS_OK);
  QS_CHECK(s.lam == c.m * c.g && s.flags == 0u);
  check_consistent_start(&c, &s, ZERO3, fast_up, I3);
  /* thrust_max just above m g and an R0 within orthonormality_tol of I with R0[8] > 1: the
   * ceiling, flagged */
  c.thrust_max = QS_R(1.001) * c.m * c.g;
  c.orthonormality_tol = QS_R(0.05);
  memcpy(R, I3, sizeof R);
  R[8] = QS_R(1.01);
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, R) == QS_OK);
  QS_CHECK(s.lam == c.thrust_max && s.flags == QS_FLAG_THRUST_SATURATED);
  check_consistent_start(&c, &s, ZERO3, ZERO3, R);
}

static int all_zero(const void* p, size_t n)
{
  const unsigned char* b = (const unsigned char*)p;
  size_t i;
  for (i = 0; i < n; ++i) {
    if (b[i] != 0) {
      return 0;
    }
  }
  return 1;
}

/* Each range check of qs_onboard_config_problem, in order, with the message it gives. */
static const char* mutate_config(qs_onboard_config_t* c, int which)
{
  const qs_real nan = (qs_real)NAN;
  const qs_real inf = (qs_real)INFINITY;
  switch (which) {
  case 0: c->m = nan; return "m, g, b, k, gamma, alpha, eps, eta, bp, epsbar: finite (tested as their sum)";
  case 1: c->eps = inf; return "m, g, b, k, gamma, alpha, eps, eta, bp, epsbar: finite (tested as their sum)";
  case 2: c->epsbar = -inf; return "m, g, b, k, gamma, alpha, eps, eta, bp, epsbar: finite (tested as their sum)";
  case 3: c->obstacles[2].position[1] = nan; return "obstacles[]: position, r_in, r_out, gain finite (tested as their sum)";
  case 4: c->obstacles[0].gain = inf; return "obstacles[]: position, r_in, r_out, gain finite (tested as their sum)";
  case 5: c->obstacles[1].gain = QS_R(-1.0); return "obstacles[].gain >= 0 (0: unused slot)";
  case 6: c->obstacles[0].r_in = 0; return "obstacles[].r_in > 0 (active obstacle)";
  case 7: c->obstacles[0].r_out = c->obstacles[0].r_in; return "obstacles[].r_out > r_in (active obstacle)";
  case 8: c->thrust_min = 0; return "thrust_min: finite and > 0";
  case 9: c->thrust_min = nan; return "thrust_min: finite and > 0";
  case 10: c->thrust_min = QS_R(6.0); c->thrust_max = QS_R(6.0); return "thrust_max: finite and > max(thrust_min, m*g)";
  case 11: c->thrust_max = c->m * c->g; return "thrust_max: finite and > max(thrust_min, m*g)";
  case 12: c->thrust_max = inf; return "thrust_max: finite and > max(thrust_min, m*g)";
  case 13: c->rate_max[2] = 0; return "rate_max[i]: finite and > 0";
  case 14: c->rate_max[0] = nan; return "rate_max[i]: finite and > 0";
  case 15: c->rate_max[1] = inf; return "rate_max[i]: finite and > 0";
  case 16: c->command_timeout = QS_R(-0.1); return "command_timeout: finite and >= 0";
  case 17: c->command_timeout = inf; return "command_timeout: finite and >= 0";
  case 18: c->command_ramp = 0; return "command_ramp: finite and > 0";
  case 19: c->heading_mode = 2; return "heading_mode: QS_HEADING_HOLD or QS_HEADING_EXTERNAL";
  case 20: c->heading_gain = QS_R(-1.0); return "heading_gain: finite and >= 0";
  case 21: c->heading_ref_cos = QS_R(0.9); return "heading_ref_cos, heading_ref_sin: a unit vector (|c^2 + s^2 - 1| <= 1e-3)";
  case 22: c->heading_ref_sin = nan; return "heading_ref_cos, heading_ref_sin: a unit vector (|c^2 + s^2 - 1| <= 1e-3)";
  case 23: c->orthonormality_tol = 0; return "orthonormality_tol in (0, 0.1]";
  case 24: c->orthonormality_tol = QS_R(0.2); return "orthonormality_tol in (0, 0.1]";
  case 25: c->orthonormality_tol = nan; return "orthonormality_tol in (0, 0.1]";
  case 26: c->vp_step_fraction = QS_R(1.0); return "vp_step_fraction in (0, 1)";
  case 27: c->vp_step_fraction = 0; return "vp_step_fraction in (0, 1)";
  case 28: c->vp_max_substeps = 0; return "vp_max_substeps in [1, QS_VP_MAX_SUBSTEPS]";
  case 29: c->vp_max_substeps = QS_VP_MAX_SUBSTEPS + 1; return "vp_max_substeps in [1, QS_VP_MAX_SUBSTEPS]";
  case 30: c->command_norm_max = 0; return "command_norm_max (Prop. 1's q_max) in [1e-3, QS_COMMAND_MAX]";
  case 31: c->command_norm_max = QS_R(QS_COMMAND_MAX) + QS_R(0.5); return "command_norm_max (Prop. 1's q_max) in [1e-3, QS_COMMAND_MAX]";
  case 32: c->command_norm_max = nan; return "command_norm_max (Prop. 1's q_max) in [1e-3, QS_COMMAND_MAX]";
  case 33: c->command_norm_max = -inf; return "command_norm_max (Prop. 1's q_max) in [1e-3, QS_COMMAND_MAX]";
  default: return NULL;
  }
}

static void test_init_every_config_check(void)
{
  int which;
  int count = 0;
  for (which = 0;; ++which) {
    qs_onboard_config_t c = default_cfg();
    qs_onboard_t s;
    const char* expect = mutate_config(&c, which);
    const char* got;
    if (expect == NULL) {
      break;
    }
    ++count;
    got = qs_onboard_config_problem(&c);
    if (!QS_CHECK(got != NULL && strcmp(got, expect) == 0)) {
      printf("    case %d: expected \"%s\", got \"%s\"\n", which, expect, got ? got : "NULL");
    }
    memset(&s, 0xa5, sizeof s);
    QS_CHECK(init_default(&s, &c) == QS_ERR_CONFIG);
    QS_CHECK(all_zero(&s, sizeof s));
  }
  QS_CHECK(count == 34);
  {
    /* Valid corner cases: inactive slots need no radii; timeout 0; tol 0.1; one sub-step. */
    qs_onboard_config_t c = default_cfg();
    qs_onboard_t s;
    c.obstacles[3].r_in = QS_R(-5.0);
    c.command_timeout = 0;
    c.orthonormality_tol = QS_R(0.1);
    c.vp_max_substeps = 1;
    c.heading_mode = QS_HEADING_EXTERNAL;
    QS_CHECK(qs_onboard_config_problem(&c) == NULL);
    QS_CHECK(init_default(&s, &c) == QS_OK);
    c.vp_max_substeps = QS_VP_MAX_SUBSTEPS;
    QS_CHECK(init_default(&s, &c) == QS_OK);
  }
  QS_CHECK(strcmp(qs_onboard_config_problem(NULL), "cfg is NULL") == 0);
}

/* The model's ten values and each obstacle field are tested for finiteness as sums
 * (docs/firmware.md "Finiteness"): a NaN or an infinity in any one of them, opposite
 * infinities in two, or finite values whose sum overflows, are refused with the rule that
 * names them. */
#define QS_MODEL_FINITE_TEXT "m, g, b, k, gamma, alpha, eps, eta, bp, epsbar: finite (tested as their sum)"
#define QS_OBSTACLE_FINITE_TEXT "obstacles[]: position, r_in, r_out, gain finite (tested as their sum)"
static void test_config_finiteness_of_every_field(void)
{
  int field;
  int b;
  for (field = 0; field < 10 + 6; ++field) {
    for (b = 0; b < 3; ++b) {
      qs_onboard_config_t c = default_cfg();
      qs_real* const values[16] = {
          &c.m, &c.g, &c.b, &c.k, &c.gamma, &c.alpha, &c.eps, &c.eta, &c.bp, &c.epsbar,
          &c.obstacles[2].position[0], &c.obstacles[2].position[1], &c.obstacles[2].position[2],
          &c.obstacles[2].r_in, &c.obstacles[2].r_out, &c.obstacles[2].gain};
      const char* expect = (field < 10) ? QS_MODEL_FINITE_TEXT : QS_OBSTACLE_FINITE_TEXT;
      const char* got;
      *values[field] = (qs_real)NONFINITE[b];
      got = qs_onboard_config_problem(&c);
      if (!QS_CHECK(got != NULL && strcmp(got, expect) == 0)) {
        printf("    field %d, value %g: got \"%s\"\n", field, NONFINITE[b], got ? got : "NULL");
      }
    }
  }
  {
    qs_onboard_config_t c = default_cfg();
    c.m = (qs_real)INFINITY;
    c.epsbar = (qs_real)-INFINITY;
    QS_CHECK(strcmp(qs_onboard_config_problem(&c), QS_MODEL_FINITE_TEXT) == 0);
  }
  {
    qs_onboard_config_t c = default_cfg();
    c.obstacles[1].position[0] = HUGE_FINITE; /* finite, but their sum overflows */
    c.obstacles[1].position[1] = HUGE_FINITE;
    QS_CHECK(strcmp(qs_onboard_config_problem(&c), QS_OBSTACLE_FINITE_TEXT) == 0);
  }
}

/* on_command refuses a NaN or an infinity in any of q and t, opposite infinities and a finite
 * q whose square overflows as QS_ERR_INPUT, counted; the mailbox keeps the last accepted
 * command.  (A finite q beyond command_norm_max is accepted, scaled: the next test.) */
static void test_on_command_finiteness_of_every_value(void)
{
  const qs_real q_ok[3] = {QS_R(0.01), QS_R(0.02), QS_R(0.03)}; /* within command_norm_max */
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  uint32_t ignored = 0u;
  uint64_t seq = 2u;
  int slot;
  int b;
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q_ok, 1u, 0) == QS_OK);
  for (slot = 0; slot < 4; ++slot) {
    for (b = 0; b < 3; ++b) {
      qs_real in[4] = {QS_R(0.4), QS_R(0.5), QS_R(0.6), QS_R(0.01)};
      in[slot] = (qs_real)NONFINITE[b]; /* q (0-2), t (3) */
      QS_CHECK(qs_onboard_on_command(&s, in, seq++, in[3]) == QS_ERR_INPUT);
      ++ignored;
    }
  }
  {
    const qs_real opposite[3] = {(qs_real)INFINITY, (qs_real)-INFINITY, 0};
    const qs_real huge[3] = {HUGE_FINITE, HUGE_FINITE, 0};
    QS_CHECK(qs_onboard_on_command(&s, opposite, seq++, 0) == QS_ERR_INPUT);
    QS_CHECK(qs_onboard_on_command(&s, huge, seq++, 0) == QS_ERR_INPUT);
    ignored += 2u;
  }
  QS_CHECK(s.mailbox.ignored == ignored && s.mailbox.accepted == 1u && s.mailbox.seq == 1u);
  QS_CHECK(s.mailbox.q[0] == q_ok[0] && s.mailbox.q[1] == q_ok[1] && s.mailbox.q[2] == q_ok[2]);
  QS_CHECK(s.mailbox.has_command == 1); /* not limited */
}

/* A command beyond command_norm_max (Prop. 1's q_max) keeps its direction at that norm: the
 * stored q against q * bound / ||q|| in double, to the header's 3 epsilon; the flag rides in
 * has_command and every step that reads it reports QS_FLAG_COMMAND_LIMITED, until a command
 * within the bound (kept exactly, flag clear) arrives.  The 1.2e5 m command of a review's
 * probe, which latched a numeric fault before the bound, flies. */
static void test_on_command_limits_the_norm(void)
{
  const qs_real cases[4][3] = {
      {QS_R(0.3), QS_R(-0.2), QS_R(0.1)},
      {QS_R(-120033.891), QS_R(17205.0371), 0},
      {QS_R(QS_COMMAND_MAX) / 2, QS_R(-8.25), 0},
      {QS_R(1e-3), QS_R(0.12), QS_R(-2e-3)},
  };
  qs_onboard_config_t c = default_cfg();
  const double bound = (double)c.command_norm_max;
  const double eps = QS_REAL_IS_DOUBLE ? 2.220446049250313e-16 : 1.1920929e-7;
  qs_onboard_t s;
  qs_onboard_output_t out;
  qs_real R[9];
  int k;
  int i;
  rot_x(0.0, R);
  c.obstacles[0].gain = 0; /* free flight: the command alone moves the VP */
  QS_CHECK(init_default(&s, &c) == QS_OK);
  for (k = 0; k < 4; ++k) {
    double norm = 0;
    double stored = 0;
    for (i = 0; i < 3; ++i) {
      norm += (double)cases[k][i] * (double)cases[k][i];
    }
    norm = sqrt(norm);
    QS_CHECK(qs_onboard_on_command(&s, cases[k], (uint64_t)k + 1u, s.time) == QS_OK);
    QS_CHECK(s.mailbox.has_command == (int)(1u | QS_FLAG_COMMAND_LIMITED));
    for (i = 0; i < 3; ++i) {
      const double want = (double)cases[k][i] * (bound / norm);
      QS_CHECK_NEAR((double)s.mailbox.q[i], want, 3 * eps * bound);
      stored += (double)s.mailbox.q[i] * (double)s.mailbox.q[i];
    }
    QS_CHECK(sqrt(stored) <= bound * (1 + 3 * eps));
    QS_CHECK(qs_onboard_step(&s, s.p, ZERO3, R, QS_R(0.005), &out) == QS_OK);
    QS_CHECK((out.flags & QS_FLAG_COMMAND_LIMITED) != 0u);
    QS_CHECK(s.q_used[0] == s.mailbox.q[0] && s.q_used[2] == s.mailbox.q[2]);
  }
  {
    const qs_real inside[3] = {QS_R(0.06), QS_R(-0.05), QS_R(0.04)}; /* 0.088 m */
    QS_CHECK(qs_onboard_on_command(&s, inside, 9u, s.time) == QS_OK);
    QS_CHECK(s.mailbox.has_command == 1);
    QS_CHECK(s.mailbox.q[0] == inside[0] && s.mailbox.q[1] == inside[1] &&
             s.mailbox.q[2] == inside[2]);
    QS_CHECK(qs_onboard_step(&s, s.p, ZERO3, R, QS_R(0.005), &out) == QS_OK);
    QS_CHECK((out.flags & QS_FLAG_COMMAND_LIMITED) == 0u);
  }
  for (k = 0; k < 400; ++k) { /* the absurd command, re-sent every step for 2 s */
    const qs_real p0 = s.p[0];
    QS_CHECK(qs_onboard_on_command(&s, cases[1], 10u + (uint64_t)k, s.time) == QS_OK);
    QS_CHECK(qs_onboard_step(&s, s.p, ZERO3, R, QS_R(0.005), &out) == QS_OK);
    QS_CHECK((out.flags & (QS_FLAG_COMMAND_LIMITED | QS_FLAG_LINK_TIMEOUT)) ==
             QS_FLAG_COMMAND_LIMITED);
    /* free flight: |pdot| = eta |qbar| <= eta q_max (the filter does not overshoot) */
    QS_CHECK(fabs((double)(s.p[0] - p0)) <= (double)c.eta * bound * 0.005 * 1.001);
  }
  {
    /* The review's probe: vp_step_fraction = 0.999 and that command, towards an obstacle it
     * starts 0.3 m from (before the limit, one move ended where the float derivatives
     * overflowed and every later step faulted).  No fault; the VP stays out of r_in. */
    qs_onboard_config_t c2 = default_cfg();
    const qs_real towards[3] = {QS_R(120033.891), QS_R(-1720.50371), 0}; /* at its centre */
    const qs_real x0[3] = {QS_R(1.6), QS_R(0.0201), QS_R(-1.0)}; /* obstacle 0 at (3, 0, -1) */
    double min_clearance = 1e9;
    c2.vp_step_fraction = QS_R(0.999);
    c2.obstacles[0].gain = QS_R(1e-4); /* weak: the command balances it close to r_in */
    c2.command_timeout = QS_R(1e9);
    c2.thrust_max = QS_R(1000.0);
    c2.rate_max[0] = c2.rate_max[1] = c2.rate_max[2] = QS_R(1000.0);
    QS_CHECK(qs_onboard_init(&s, &c2, x0, ZERO3, R) == QS_OK);
    for (k = 0; k < 400; ++k) {
      double d = 0;
      QS_CHECK(qs_onboard_on_command(&s, towards, 1u + (uint64_t)k, s.time) == QS_OK);
      QS_CHECK(qs_onboard_step(&s, s.p, ZERO3, R, QS_R(0.005), &out) == QS_OK);
      for (i = 0; i < 3; ++i) {
        const double di = (double)s.p[i] - (double)c2.obstacles[0].position[i];
        d += di * di;
      }
      d = sqrt(d) - (double)c2.obstacles[0].r_in;
      min_clearance = d < min_clearance ? d : min_clearance;
    }
    QS_CHECK(s.faults == 0u && min_clearance > 0.0);
    printf("  absurd command towards an obstacle (fraction 0.999): min clearance %.3g m "
           "(from 0.9 m)\n", min_clearance);
    QS_CHECK(min_clearance < 0.05); /* it was pushed close to r_in, not held off */
  }
}

/* The first non-positive margin of qs_gain_margins refuses the gains with QS_ERR_GAIN(i). */
static void test_init_gain_refusal_names_condition(void)
{
  struct {
    int field; /* 0 m, 1 g, 2 b, 3 k, 4 gamma, 5 alpha, 6 eps, 7 eta, 8 bp, 9 epsbar */
    double value;
    int expect;
  } cases[] = {
      {6, 4.0, QS_GAIN_MARGIN_Q_MINOR1},      /* eps = b/m */
      {6, 3.999, -1},                          /* just inside (6) */
      {6, 10.0, QS_GAIN_MARGIN_P_MINOR2},     /* b eps - eps^2 m + k < 0 */
      {6, 0.0, QS_GAIN_MARGIN_EPS_POSITIVE},
      {0, 0.0, QS_GAIN_MARGIN_M_POSITIVE},
      {1, -9.81, QS_GAIN_MARGIN_G_POSITIVE},
      {2, 0.0, QS_GAIN_MARGIN_B_POSITIVE},
      {3, -1.0, QS_GAIN_MARGIN_K_POSITIVE},
      {4, 0.0, QS_GAIN_MARGIN_GAMMA_POSITIVE},
      {5, -6.0, QS_GAIN_MARGIN_ALPHA_POSITIVE},
      {7, 0.0, QS_GAIN_MARGIN_ETA_POSITIVE},
      {8, 0.0, QS_GAIN_MARGIN_BP_POSITIVE},
      {9, 0.0, QS_GAIN_MARGIN_EPSBAR_POSITIVE},
      {9, 1.0, QS_GAIN_MARGIN_QBAR_MINOR2},   /* 4 bp^2 epsbar < eta^2 */
      {9, 8.0, QS_GAIN_MARGIN_QBAR_MINOR3},   /* epsbar = 2 bp */
      {9, 9.7, QS_GAIN_MARGIN_VP_MINOR2},     /* epsbar > bp (1 + sqrt 2) */
  };
  size_t i;
  for (i = 0; i < sizeof cases / sizeof cases[0]; ++i) {
    qs_onboard_config_t c = default_cfg();
    qs_onboard_t s;
    qs_real* fields[10];
    qs_status st;
    fields[0] = &c.m;
    fields[1] = &c.g;
    fields[2] = &c.b;
    fields[3] = &c.k;
    fields[4] = &c.gamma;
    fields[5] = &c.alpha;
    fields[6] = &c.eps;
    fields[7] = &c.eta;
    fields[8] = &c.bp;
    fields[9] = &c.epsbar;
    *fields[cases[i].field] = (qs_real)cases[i].value;
    QS_CHECK(qs_onboard_config_problem(&c) == NULL);
    st = init_default(&s, &c);
    if (cases[i].expect < 0) {
      QS_CHECK(st == QS_OK);
    } else {
      char buf[200];
      if (!QS_CHECK(st == QS_ERR_GAIN(cases[i].expect))) {
        printf("    case %u: status %d (%s)\n", (unsigned)i, st, qs_status_string(st));
      }
      QS_CHECK(QS_ERR_IS_GAIN(st));
      QS_CHECK(all_zero(&s, sizeof s));
      (void)qs_status_format(st, buf, sizeof buf);
      QS_CHECK(strstr(buf, qs_gain_condition_label(cases[i].expect)) != NULL);
    }
  }
  {
    qs_onboard_config_t c = default_cfg();
    qs_onboard_t s;
    c.eps = c.b / c.m;
    QS_CHECK(init_default(&s, &c) == QS_ERR_GAIN(QS_GAIN_MARGIN_Q_MINOR1));
    QS_CHECK(strstr(qs_status_string(QS_ERR_GAIN(QS_GAIN_MARGIN_Q_MINOR1)), "Q_MINOR1") != NULL);
  }
}

static void test_init_input_errors(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_real x[3] = {0, 0, 0};
  qs_real R[9];
  QS_CHECK(qs_onboard_init(NULL, &c, ZERO3, ZERO3, I3) == QS_ERR_NULL);
  QS_CHECK(qs_onboard_init(&s, NULL, ZERO3, ZERO3, I3) == QS_ERR_NULL);
  QS_CHECK(qs_onboard_init(&s, &c, NULL, ZERO3, I3) == QS_ERR_NULL);
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, NULL, I3) == QS_ERR_NULL);
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, NULL) == QS_ERR_NULL);
  x[1] = (qs_real)NAN;
  QS_CHECK(qs_onboard_init(&s, &c, x, ZERO3, I3) == QS_ERR_INPUT);
  QS_CHECK(all_zero(&s, sizeof s));
  memcpy(R, I3, sizeof R);
  R[0] = QS_R(1.01);
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, R) == QS_ERR_INPUT);
  memcpy(R, I3, sizeof R);
  R[8] = QS_R(-1.0); /* reflection: det = -1 */
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, R) == QS_ERR_INPUT);
  /* Inside the obstacle's r_in: qs_vp is NaN there. */
  x[0] = QS_R(3.0);
  x[1] = QS_R(0.0);
  x[2] = QS_R(-1.2);
  QS_CHECK(qs_onboard_init(&s, &c, x, ZERO3, I3) == QS_ERR_NUMERIC);
  QS_CHECK(all_zero(&s, sizeof s));
  { /* A finite but absurd velocity: the filter state init computes from it (qbar = xdot0 /
     * eta, written before the last evaluation) makes that evaluation overflow: refused, and
     * the state is zeroed again. */
#if QS_REAL_IS_DOUBLE
    const qs_real huge = 3e307;
#else
    const qs_real huge = 3e37f;
#endif
    const qs_real xdot0[3] = {0, 0, huge};
    QS_CHECK(qs_onboard_init(&s, &c, ZERO3, xdot0, I3) == QS_ERR_NUMERIC);
    QS_CHECK(all_zero(&s, sizeof s));
  }
}

/* ---- command mailbox --------------------------------------------------------------------- */

static void test_on_command_ordering(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real q5[3] = {QS_R(0.01), QS_R(0.02), QS_R(0.03)};
  const qs_real q3[3] = {QS_R(-0.05), 0, 0};
  const qs_real q6[3] = {QS_R(0.04), QS_R(-0.01), 0};
  qs_real qn[3] = {0, 0, 0};
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(out.flags & QS_FLAG_NO_COMMAND);
  QS_CHECK(s.q_used[0] == 0 && s.q_used[1] == 0 && s.q_used[2] == 0);

  QS_CHECK(qs_onboard_on_command(&s, q5, 5u, QS_R(0.0)) == QS_OK);
  QS_CHECK(s.mailbox.accepted == 1u && s.mailbox.ignored == 0u);
  QS_CHECK(s.mailbox.generation == 2u); /* even: consistent */
  QS_CHECK(qs_onboard_on_command(&s, q3, 3u, QS_R(0.0)) == QS_ERR_STALE); /* older */
  QS_CHECK(qs_onboard_on_command(&s, q3, 5u, QS_R(0.0)) == QS_ERR_STALE); /* duplicate */
  QS_CHECK(s.mailbox.ignored == 2u && s.mailbox.accepted == 1u);
  qn[0] = (qs_real)NAN;
  QS_CHECK(qs_onboard_on_command(&s, qn, 9u, QS_R(0.0)) == QS_ERR_INPUT);
  qn[0] = 0;
  QS_CHECK(qs_onboard_on_command(&s, qn, 9u, (qs_real)INFINITY) == QS_ERR_INPUT);
  QS_CHECK(s.mailbox.ignored == 4u && s.mailbox.accepted == 1u);
  QS_CHECK(s.mailbox.seq == 5u && s.mailbox.q[0] == q5[0] && s.mailbox.generation == 2u);
  QS_CHECK(qs_onboard_on_command(NULL, q5, 7u, 0) == QS_ERR_NULL);
  QS_CHECK(qs_onboard_on_command(&s, NULL, 7u, 0) == QS_ERR_NULL);

  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(!(out.flags & QS_FLAG_NO_COMMAND));
  QS_CHECK(s.q_used[0] == q5[0] && s.q_used[1] == q5[1] && s.q_used[2] == q5[2]);

  QS_CHECK(qs_onboard_on_command(&s, q6, 6u, QS_R(0.01)) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q5, 5u, QS_R(0.01)) == QS_ERR_STALE);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(s.q_used[0] == q6[0] && s.q_used[1] == q6[1] && s.q_used[2] == q6[2]);
  QS_CHECK(s.mailbox.accepted == 2u && s.mailbox.ignored == 5u);
  /* Sequence 0 is a valid first packet; 64-bit sequence numbers. */
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q5, 0u, 0) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q5, 0u, 0) == QS_ERR_STALE);
  QS_CHECK(qs_onboard_on_command(&s, q5, UINT64_C(0x100000000), 0) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q5, UINT64_C(0xffffffff), 0) == QS_ERR_STALE);
}

/* The mailbox under contention: a writer thread posts q = (v, v, v) as fast as it can while
 * the control loop steps; every command the step uses must be one the writer posted whole
 * (its three components equal), which needs both generation checks of the reader. */
typedef struct {
  qs_onboard_t* s;
  volatile int stop;
  uint32_t posted;
} mailbox_writer_t;

static void* mailbox_writer(void* arg)
{
  mailbox_writer_t* w = (mailbox_writer_t*)arg;
  uint64_t seq = 1;
  while (!w->stop) {
    const qs_real v = (qs_real)(seq % 1000u) * QS_R(1e-3);
    const qs_real q[3] = {v, v, v};
    volatile int pause;
    (void)qs_onboard_on_command(w->s, q, seq, 0);
    ++seq;
    /* A short pause between posts: back to back, the writer can keep the reader busy for
     * whole runs (QS_FLAG_MAILBOX_BUSY every step), and nothing is read. */
    for (pause = 0; pause < 64; ++pause) {
    }
  }
  w->posted = (uint32_t)seq;
  return NULL;
}

/* Seconds on CLOCK_MONOTONIC. */
static double monotonic_s(void)
{
  struct timespec t;
  (void)clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void test_mailbox_under_a_writer_thread(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  mailbox_writer_t w;
  pthread_t writer;
  int torn = 0;
  int changes = 0;
  qs_real last = QS_R(-1);
  int n;
  double t_end;
  c.obstacles[0].gain = 0; /* no obstacle: short steps, many reads */
  c.command_timeout = QS_R(1e9);
  QS_CHECK(init_default(&s, &c) == QS_OK);
  w.s = &s;
  w.stop = 0;
  w.posted = 0;
  QS_CHECK(pthread_create(&writer, NULL, mailbox_writer, &w) == 0);
  /* At least 200000 steps, and on until 100 commands were read: with two free cores the
   * threads run side by side and the steps suffice; on one core (or a loaded machine) they
   * take turns by time slice, one change read per turn, so it takes more steps (at most
   * 20 s of them). */
  t_end = monotonic_s() + 20.0;
  for (n = 0; n < 200000 || (changes <= 100 && ((n & 4095) != 0 || monotonic_s() < t_end));
       ++n) {
    (void)qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.001), &out);
    torn += !(s.q_used[0] == s.q_used[1] && s.q_used[1] == s.q_used[2]);
    changes += !(s.q_used[0] == last);
    last = s.q_used[0];
  }
  w.stop = 1;
  QS_CHECK(pthread_join(writer, NULL) == 0);
  QS_CHECK(torn == 0);
  QS_CHECK(changes > 100); /* the writer ran alongside */
  printf("  mailbox stress: %d steps, %u commands posted, %d changes read, %d torn\n", n,
         w.posted, changes, torn);
}

/* A reader that finds the writer mid-write keeps the previous command (MAILBOX_BUSY). */
static void test_mailbox_busy_keeps_previous_command(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real qa[3] = {QS_R(0.01), 0, 0};
  QS_CHECK(init_default(&s, &c) == QS_OK);
  /* Busy before any command: no command, q = 0. */
  s.mailbox.generation = 1u;
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(out.flags & QS_FLAG_MAILBOX_BUSY);
  QS_CHECK(out.flags & QS_FLAG_NO_COMMAND);
  s.mailbox.generation = 0u;
  QS_CHECK(qs_onboard_on_command(&s, qa, 1u, s.time) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(!(out.flags & (QS_FLAG_MAILBOX_BUSY | QS_FLAG_NO_COMMAND)));
  QS_CHECK(s.q_used[0] == qa[0]);
  /* Simulate a writer interrupted half-way: generation odd, q partly overwritten (the
   * writer's new sequence number comes with it). */
  s.mailbox.generation = s.mailbox.generation + 1u;
  s.mailbox.q[0] = QS_R(0.09);
  s.mailbox.seq = 2u;
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(out.flags & QS_FLAG_MAILBOX_BUSY);
  QS_CHECK(!(out.flags & QS_FLAG_NO_COMMAND));
  QS_CHECK(s.q_used[0] == qa[0]);
  /* Writer done. */
  s.mailbox.generation = s.mailbox.generation + 1u;
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(!(out.flags & QS_FLAG_MAILBOX_BUSY));
  QS_CHECK(s.q_used[0] == QS_R(0.09));
  /* A command scaled to command_norm_max: the steps that keep using it while the mailbox
   * is busy report the limit too (it is the command in use), until a command within the
   * bound is read. */
  {
    const qs_real far[3] = {QS_R(4) * c.command_norm_max, 0, 0};
    const qs_real near[3] = {QS_R(0.5) * c.command_norm_max, 0, 0};
    QS_CHECK(qs_onboard_on_command(&s, far, 3u, s.time) == QS_OK);
    QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
    QS_CHECK((out.flags & (QS_FLAG_COMMAND_LIMITED | QS_FLAG_MAILBOX_BUSY)) ==
             QS_FLAG_COMMAND_LIMITED);
    s.mailbox.generation = s.mailbox.generation + 1u; /* a write in progress */
    QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
    QS_CHECK(out.flags & QS_FLAG_MAILBOX_BUSY);
    QS_CHECK(out.flags & QS_FLAG_COMMAND_LIMITED);
    QS_CHECK(s.q_used[0] == c.command_norm_max);
    s.mailbox.generation = s.mailbox.generation + 1u;
    QS_CHECK(qs_onboard_on_command(&s, near, 4u, s.time) == QS_OK);
    QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
    QS_CHECK(!(out.flags & (QS_FLAG_COMMAND_LIMITED | QS_FLAG_MAILBOX_BUSY)));
    QS_CHECK(s.q_used[0] == near[0]);
  }
}

static void test_link_timeout_ramp_and_clearing(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real q[3] = {QS_R(0.05), QS_R(-0.02), QS_R(0.01)};
  const qs_real q2[3] = {QS_R(0.03), 0, 0};
  const qs_real dt = QS_R(0.01);
  int n;
  int saw_timeout = 0;
  int saw_zero = 0;
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q, 1u, 0) == QS_OK);
  for (n = 0; n < 100; ++n) {
    const qs_real age = (s.time - 0) + s.time_lo; /* docs/firmware.md item 1 */
    int i;
    QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
    if (age > c.command_timeout) {
      qs_real f = QS_R(1) - (age - c.command_timeout) / c.command_ramp;
      if (f < 0) {
        f = 0;
        saw_zero = 1;
      }
      saw_timeout = 1;
      QS_CHECK(out.flags & QS_FLAG_LINK_TIMEOUT);
      for (i = 0; i < 3; ++i) {
        QS_CHECK(s.q_used[i] == f * q[i]);
      }
    } else {
      QS_CHECK(!(out.flags & QS_FLAG_LINK_TIMEOUT));
      for (i = 0; i < 3; ++i) {
        QS_CHECK(s.q_used[i] == q[i]);
      }
    }
  }
  QS_CHECK(saw_timeout && saw_zero);
  QS_CHECK(s.q_used[0] == 0 && s.q_used[1] == 0 && s.q_used[2] == 0);
  /* A fresh packet clears the flag at once. */
  QS_CHECK(qs_onboard_on_command(&s, q2, 2u, s.time) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(!(out.flags & QS_FLAG_LINK_TIMEOUT));
  QS_CHECK(s.q_used[0] == q2[0] && s.q_used[1] == 0);
  /* ... and an old-stamped one (age > timeout) keeps it. */
  QS_CHECK(qs_onboard_on_command(&s, q2, 3u, s.time - QS_R(0.5)) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(out.flags & QS_FLAG_LINK_TIMEOUT);
  QS_CHECK(s.q_used[0] < q2[0] && s.q_used[0] > 0);
}

/* A command stamped ahead of the clock (a foreign clock or a corrupt stamp) is aged from the
 * step that reads it, and counted: the link timeout still fires at command_timeout after
 * that step.  A stamp equal to s->time is not counted. */
static void test_command_stamped_ahead_still_times_out(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real q[3] = {QS_R(0.05), 0, 0};
  const qs_real dt = QS_R(0.01);
  qs_real t_read;
  int n;
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q, 1u, QS_R(1e6)) == QS_OK);
  t_read = s.time;
  for (n = 0; n < 100; ++n) {
    const qs_real age = (s.time - t_read) + s.time_lo;
    QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
    QS_CHECK(s.stamps_ahead == 1u);
    QS_CHECK(s.cmd_t == t_read);
    QS_CHECK(!(out.flags & QS_FLAG_LINK_TIMEOUT) == !(age > c.command_timeout));
  }
  QS_CHECK(out.flags & QS_FLAG_LINK_TIMEOUT);
  QS_CHECK(s.q_used[0] == 0); /* 1 s > timeout + ramp: ramped to zero */
  /* A fresh, correctly stamped packet: used at once, not counted. */
  QS_CHECK(qs_onboard_on_command(&s, q, 2u, s.time) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(!(out.flags & QS_FLAG_LINK_TIMEOUT));
  QS_CHECK(s.q_used[0] == q[0] && s.stamps_ahead == 1u);
}

/* docs/firmware.md "Clock": 48 h of 5 ms steps.  The clock is advanced through the public
 * step's input-fault path (it advances the clock exactly as a good step does and costs only
 * the input check), compared every hour with the exact sum of the steps, then the link
 * timeout fires at its nominal age and the ramp reaches 0.  A plain qs_real sum (as the clock
 * was) is shown to stop at 2^17 s in the float build: the timeout would never fire. */
static void test_clock_48h_link_timeout(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real dt = QS_R(0.005);
  const long steps_per_hour = 3600L * 200L;
  const long hours = 48;
  const qs_real q[3] = {QS_R(0.02), QS_R(-0.01), QS_R(0.005)};
  const qs_real x_bad[3] = {(qs_real)NAN, 0, 0};
  /* Exact reference: n dt is exact in double for a float dt (24 + 26 bits); in the double
   * build the product is rounded once (<= 2^-53 * 1.8e5 s = 2e-11 s). */
  const double ref_tol = QS_REAL_IS_DOUBLE ? 1e-10 : 0.0;
  double worst = 0.0;
  double worst_hi = 0.0;
  qs_real naive = 0;
  qs_real t_cmd;
  qs_real t_lo; /* the clock's low part when the packet is stamped */
  long n;
  long h;
  int k;
  int first_timeout = -1;
  int bad_steps = 0;
  c.command_timeout = QS_R(0.5025); /* between two steps of the nominal ages */
  c.command_ramp = QS_R(1.0);
  QS_CHECK(init_default(&s, &c) == QS_OK);
  for (h = 1; h <= hours; ++h) {
    for (n = 0; n < steps_per_hour; ++n) {
      bad_steps += qs_onboard_step(&s, x_bad, ZERO3, I3, dt, &out) != QS_ERR_INPUT;
      naive = naive + dt;
    }
    {
      const double exact = (double)(h * steps_per_hour) * (double)dt;
      const double clock = (double)s.time + (double)s.time_lo;
      const double err = fabs(clock - exact);
      const double err_hi = fabs((double)s.time - exact); /* time: the clock rounded */
      worst = err > worst ? err : worst;
      worst_hi = err_hi > worst_hi ? err_hi : worst_hi;
    }
  }
  QS_CHECK(bad_steps == 0);
  QS_CHECK(s.faults == (uint32_t)(hours * steps_per_hour) && s.steps == 0u);
  printf("  clock after %ld h of 5 ms steps: |time + time_lo - sum dt| <= %.3g s (hourly), "
         "|time - sum dt| <= %.3g s; plain qs_real sum: %.9g s\n",
         hours, worst, worst_hi, (double)naive);
  /* Measured 0: the partial sums n dt of a 5 ms float step fit two floats, so the clock is
   * exact (the bound of docs/firmware.md, 2 u^2 t per step, allows 0.02 s here). */
  QS_CHECK(worst <= 1e-6 + ref_tol);
  /* time is within half an ulp (plus the tiny clock error) of the exact sum: 2^-24 t. */
  QS_CHECK(worst_hi <= (QS_REAL_IS_DOUBLE ? 1e-10 : 0.0078125 + 1e-6));
  QS_CHECK(fabs((double)s.time_lo) <= (QS_REAL_IS_DOUBLE ? 1e-10 : 0.0078125));
#if !QS_REAL_IS_DOUBLE
  QS_CHECK(naive == QS_R(131072.0)); /* 2^17 s: adding 5 ms no longer changes a float */
#endif

  /* A packet stamped with s.time (the clock rounded to a float: up to 7.8 ms from the exact
   * clock at 48 h), then silence: the flag and the ramp follow the exact age. */
  t_cmd = s.time;
  t_lo = s.time_lo;
  QS_CHECK(qs_onboard_on_command(&s, q, 1u, t_cmd) == QS_OK);
  for (k = 0; k < 320; ++k) {
    const double age = ((double)s.time - (double)t_cmd) + (double)s.time_lo; /* exact here */
    const double over = age - (double)c.command_timeout;
    int i;
    QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
    if (fabs(over) < 1e-5) {
      continue; /* rounding of the age in qs_real may decide */
    }
    if (over > 0) {
      double f = 1.0 - over / (double)c.command_ramp;
      f = f < 0.0 ? 0.0 : f;
      if (first_timeout < 0) {
        first_timeout = k;
      }
      QS_CHECK(out.flags & QS_FLAG_LINK_TIMEOUT);
      for (i = 0; i < 3; ++i) {
        QS_CHECK_NEAR(s.q_used[i], f * (double)q[i], 1e-6 * fabs((double)q[i]));
      }
    } else {
      QS_CHECK(!(out.flags & QS_FLAG_LINK_TIMEOUT));
      for (i = 0; i < 3; ++i) {
        QS_CHECK(s.q_used[i] == q[i]);
      }
    }
  }
  printf("  link timeout after 48 h: first flagged step %d (nominal 101 at 5 ms; the stamp is "
         "%.3g ms ahead of the exact clock)\n",
         first_timeout, -1e3 * (double)t_lo);
  /* Nominal: the first step with k dt > 0.5025 s is k = 101; the float stamp may move it by
   * up to 7.8 ms, i.e. 2 steps. */
  QS_CHECK(first_timeout >= 99 && first_timeout <= 103);
  QS_CHECK(s.q_used[0] == 0 && s.q_used[1] == 0 && s.q_used[2] == 0); /* ramp done (k > 303) */
  QS_CHECK(s.steps == 320u);
}

/* ---- fault paths --------------------------------------------------------------------------- */

static void check_safe_output(const qs_onboard_t* s, const qs_onboard_output_t* o, uint32_t flag)
{
  const qs_onboard_config_t* c = &s->cfg;
  qs_real mg = c->m * c->g;
  int i;
  if (mg < c->thrust_min) {
    mg = c->thrust_min;
  }
  if (mg > c->thrust_max) {
    mg = c->thrust_max;
  }
  QS_CHECK(output_finite(o));
  QS_CHECK(o->lam == mg);
  QS_CHECK(o->flags == flag);
  QS_CHECK(o->phi == 0);
  for (i = 0; i < 3; ++i) {
    QS_CHECK(o->w[i] == 0 && o->y[i] == 0 && o->v_e[i] == 0 && o->pdot[i] == 0);
    QS_CHECK(o->p[i] == s->p[i]);
  }
}

/* The dynamic state a fault must not advance. */
typedef struct {
  qs_real lam, qbar[3], qbar_dot[3], p[3], q_used[3];
  uint32_t steps;
} dyn_state_t;

static dyn_state_t dyn_state(const qs_onboard_t* s)
{
  dyn_state_t d;
  memset(&d, 0, sizeof d);
  d.lam = s->lam;
  memcpy(d.qbar, s->qbar, sizeof d.qbar);
  memcpy(d.qbar_dot, s->qbar_dot, sizeof d.qbar_dot);
  memcpy(d.p, s->p, sizeof d.p);
  memcpy(d.q_used, s->q_used, sizeof d.q_used);
  d.steps = s->steps;
  return d;
}

static void test_fault_paths(void)
{
  const qs_real nan = (qs_real)NAN;
  const qs_real inf = (qs_real)INFINITY;
  const qs_real q[3] = {QS_R(0.02), QS_R(0.01), 0};
  struct {
    int kind; /* 0 x, 1 xdot, 2 R, 3 dt */
    int index;
    double value;
    uint32_t flag;
    int time_advances;
  } cases[] = {
      {0, 0, (double)NAN, QS_FLAG_FAULT_INPUT, 1},
      {0, 2, (double)INFINITY, QS_FLAG_FAULT_INPUT, 1},
      {1, 1, (double)NAN, QS_FLAG_FAULT_INPUT, 1},
      {1, 2, -(double)INFINITY, QS_FLAG_FAULT_INPUT, 1},
      {2, 4, (double)NAN, QS_FLAG_FAULT_INPUT, 1},
      {2, 0, 1.01, QS_FLAG_FAULT_ATTITUDE, 1},  /* not orthonormal (tol 1e-3) */
      {2, 3, 0.01, QS_FLAG_FAULT_ATTITUDE, 1},  /* skewed */
      {2, -1, 0.0, QS_FLAG_FAULT_ATTITUDE, 1},  /* reflection, det = -1 */
      {3, 0, 0.0, QS_FLAG_FAULT_INPUT, 0},      /* dt = 0 */
      {3, 0, -0.01, QS_FLAG_FAULT_INPUT, 0},
      {3, 0, (double)NAN, QS_FLAG_FAULT_INPUT, 0},
      {3, 0, (double)INFINITY, QS_FLAG_FAULT_INPUT, 0},
  };
  size_t k;
  (void)nan;
  (void)inf;
  for (k = 0; k < sizeof cases / sizeof cases[0]; ++k) {
    qs_onboard_config_t c = default_cfg();
    qs_onboard_t s;
    qs_onboard_output_t out;
    qs_real x[3] = {QS_R(0.1), QS_R(-0.1), QS_R(0.05)};
    qs_real xdot[3] = {QS_R(0.2), 0, 0};
    qs_real R[9];
    qs_real dt = QS_R(0.01);
    qs_real t0;
    qs_real t0_lo;
    dyn_state_t before;
    dyn_state_t after;
    uint32_t faults0;
    int n;
    rot_x(0.1, R);
    QS_CHECK(init_default(&s, &c) == QS_OK);
    QS_CHECK(qs_onboard_on_command(&s, q, 1u, 0) == QS_OK);
    for (n = 0; n < 5; ++n) {
      QS_CHECK(qs_onboard_step(&s, x, xdot, R, dt, &out) == QS_OK);
    }
    switch (cases[k].kind) {
    case 0: x[cases[k].index] = (qs_real)cases[k].value; break;
    case 1: xdot[cases[k].index] = (qs_real)cases[k].value; break;
    case 2:
      if (cases[k].index < 0) {
        R[6] = -R[6];
        R[7] = -R[7];
        R[8] = -R[8];
      } else if (cases[k].index == 3) {
        R[3] = R[3] + (qs_real)cases[k].value;
      } else if (cases[k].index == 0) {
        R[0] = (qs_real)cases[k].value;
      } else {
        R[cases[k].index] = (qs_real)cases[k].value;
      }
      break;
    default: dt = (qs_real)cases[k].value; break;
    }
    before = dyn_state(&s);
    t0 = s.time;
    t0_lo = s.time_lo;
    faults0 = s.faults;
    memset(&out, 0xff, sizeof out); /* NaN patterns: every field must be rewritten */
    QS_CHECK(qs_onboard_step(&s, x, xdot, R, dt, &out) == QS_ERR_INPUT);
    check_safe_output(&s, &out, cases[k].flag);
    after = dyn_state(&s);
    QS_CHECK(memcmp(&before, &after, sizeof before) == 0);
    QS_CHECK(s.faults == faults0 + 1u);
    QS_CHECK(s.flags == cases[k].flag);
    if (cases[k].time_advances) { /* the compensated clock advances by dt */
      QS_CHECK_NEAR((double)s.time + (double)s.time_lo, ((double)t0 + (double)t0_lo) + (double)dt,
                    1e-15);
    } else {
      QS_CHECK(s.time == t0 && s.time_lo == t0_lo);
    }
    /* Recovery: the next good step proceeds from the unchanged state. */
    rot_x(0.1, R);
    x[0] = QS_R(0.1); x[1] = QS_R(-0.1); x[2] = QS_R(0.05);
    xdot[0] = QS_R(0.2); xdot[1] = 0; xdot[2] = 0;
    QS_CHECK(qs_onboard_step(&s, x, xdot, R, QS_R(0.01), &out) == QS_OK);
    QS_CHECK(output_finite(&out) && !(out.flags & QS_FLAG_FAULT));
  }
}

/* Item 0 tests dt, x, xdot, R as one sum (docs/firmware.md "Finiteness"): a NaN or an
 * infinity in any of the 16 values, opposite infinities that would cancel in a sum of
 * values, and finite values whose sum overflows are all refused as input faults. */
static void test_input_finiteness_as_a_sum(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  int slot;
  int b;
  QS_CHECK(init_default(&s, &c) == QS_OK);
  for (slot = 0; slot < 16; ++slot) {
    for (b = 0; b < 3; ++b) {
      qs_real in[16] = {0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, QS_R(0.01)};
      in[slot] = (qs_real)NONFINITE[b]; /* x (0-2), xdot (3-5), R (6-14), dt (15) */
      QS_CHECK(qs_onboard_step(&s, &in[0], &in[3], &in[6], in[15], &out) == QS_ERR_INPUT);
      check_safe_output(&s, &out, QS_FLAG_FAULT_INPUT);
    }
  }
  {
    qs_real x[3] = {(qs_real)INFINITY, 0, 0};
    qs_real xdot[3] = {(qs_real)-INFINITY, 0, 0};
    QS_CHECK(qs_onboard_step(&s, x, xdot, I3, QS_R(0.01), &out) == QS_ERR_INPUT);
    check_safe_output(&s, &out, QS_FLAG_FAULT_INPUT);
  }
  {
    qs_real x[3] = {HUGE_FINITE, HUGE_FINITE, 0}; /* finite, but their sum overflows */
    QS_CHECK(qs_onboard_step(&s, x, ZERO3, I3, QS_R(0.01), &out) == QS_ERR_INPUT);
    check_safe_output(&s, &out, QS_FLAG_FAULT_INPUT);
  }
  { /* a finite dt longer than QS_DT_MAX is no control period: an input fault, and the clock
     * does not advance (two steps of 3e38 made it NaN, and the link timeout never fired) */
    const qs_real t0 = s.time;
    const qs_real t0_lo = s.time_lo;
    const qs_real long_dts[2] = {QS_R(QS_DT_MAX) * QS_R(1.001), QS_R(3e38)};
    int k;
    for (k = 0; k < 2; ++k) {
      QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, long_dts[k], &out) == QS_ERR_INPUT);
      check_safe_output(&s, &out, QS_FLAG_FAULT_INPUT);
      QS_CHECK(s.time == t0 && s.time_lo == t0_lo);
    }
  }
  QS_CHECK(s.steps == 0u && s.faults == 16u * 3u + 4u);
  { /* QS_DT_MAX itself is a step */
    const qs_real t0 = s.time;
    QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(QS_DT_MAX), &out) == QS_OK);
    QS_CHECK(s.time == t0 + QS_R(QS_DT_MAX) && s.steps == 1u);
  }
}

static void test_numeric_fault(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  dyn_state_t before;
  dyn_state_t after;
  qs_real x[3] = {0, 0, 0};
  QS_CHECK(init_default(&s, &c) == QS_OK);
  /* VP inside an obstacle's r_in (not reachable by stepping; forced here): qs_vp is NaN. */
  s.p[0] = QS_R(3.0);
  s.p[1] = QS_R(0.1);
  s.p[2] = QS_R(-1.0);
  before = dyn_state(&s);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_ERR_NUMERIC);
  check_safe_output(&s, &out, QS_FLAG_FAULT_NUMERIC);
  after = dyn_state(&s);
  QS_CHECK(memcmp(&before, &after, sizeof before) == 0);
  QS_CHECK(s.time == QS_R(0.01) && s.faults == 1u && s.steps == 0u);
  /* Overflow in the controller from a finite but absurd position. */
  QS_CHECK(init_default(&s, &c) == QS_OK);
  x[0] = HUGE_FINITE; /* k e overflows */
  QS_CHECK(qs_onboard_step(&s, x, ZERO3, I3, QS_R(0.01), &out) == QS_ERR_NUMERIC);
  check_safe_output(&s, &out, QS_FLAG_FAULT_NUMERIC);
  QS_CHECK(s.lam == c.m * c.g);
}

/* The VP exactly on an active obstacle's r_in (d == r_in: gap = 0, the potential's inside
 * region, phi = +inf): init refuses such an x0 and a step there takes the fault path. */
static void test_vp_exactly_on_r_in(void)
{
  qs_onboard_config_t c = default_cfg(); /* obstacle 0: centre (3, 0, -1), r_in 0.5 */
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real on_r_in[3] = {QS_R(3.5), QS_R(0.0), QS_R(-1.0)}; /* d = 0.5 exactly */
  QS_CHECK(qs_onboard_init(&s, &c, on_r_in, ZERO3, I3) == QS_ERR_NUMERIC);
  QS_CHECK(all_zero(&s, sizeof s));
  QS_CHECK(init_default(&s, &c) == QS_OK);
  s.p[0] = on_r_in[0];
  s.p[1] = on_r_in[1];
  s.p[2] = on_r_in[2];
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_ERR_NUMERIC);
  check_safe_output(&s, &out, QS_FLAG_FAULT_NUMERIC);
  QS_CHECK(s.p[0] == on_r_in[0] && s.steps == 0u && s.faults == 1u);
}

static void test_null_arguments(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), NULL) == QS_ERR_NULL);
  QS_CHECK(qs_onboard_step(&s, NULL, ZERO3, I3, QS_R(0.01), &out) == QS_ERR_NULL);
  check_safe_output(&s, &out, QS_FLAG_FAULT_INPUT);
  QS_CHECK(s.time == 0 && s.faults == 0u);
  memset(&out, 0xff, sizeof out);
  QS_CHECK(qs_onboard_step(NULL, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_ERR_NULL);
  QS_CHECK(output_finite(&out) && out.lam == 0);
  QS_CHECK(qs_onboard_set_yaw_rate(NULL, 0) == QS_ERR_NULL);
  QS_CHECK(qs_onboard_set_yaw_rate(&s, (qs_real)NAN) == QS_ERR_INPUT);
}

/* A state whose init failed is zeroed: stepping it is refused (no hover thrust is known),
 * with an all-zero output flagged as an input fault, and so is a packet for it; the state
 * stays zeroed. */
static void test_step_after_failed_init(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_t zero;
  qs_onboard_output_t out;
  c.thrust_min = QS_R(-1);
  QS_CHECK(init_default(&s, &c) == QS_ERR_CONFIG);
  memset(&zero, 0, sizeof zero);
  memset(&out, 0xff, sizeof out);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_ERR_CONFIG);
  QS_CHECK(output_finite(&out) && out.lam == 0 && out.flags == QS_FLAG_FAULT_INPUT);
  QS_CHECK(memcmp(&s, &zero, sizeof s) == 0);
  { /* a packet before a successful init is refused, nothing stored or counted */
    const qs_real q[3] = {QS_R(0.01), 0, 0};
    QS_CHECK(qs_onboard_on_command(&s, q, 1u, 0) == QS_ERR_CONFIG);
    QS_CHECK(memcmp(&s, &zero, sizeof s) == 0);
  }
}

/* ---- limits ---------------------------------------------------------------------------------- */

static void test_lambda_floor_and_thrust_ceiling(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real below[3] = {0, 0, QS_R(3.0)}; /* 3 m below the VP (NED: z down) */
  const qs_real above[3] = {0, 0, QS_R(-3.0)};
  const qs_real dt = QS_R(0.5);
  qs_real lam0;
  /* Below the VP the law asks for more thrust: one long step saturates at thrust_max. */
  QS_CHECK(init_default(&s, &c) == QS_OK);
  lam0 = s.lam;
  QS_CHECK(qs_onboard_step(&s, below, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(out.lam == lam0); /* output is lambda_n */
  QS_CHECK(s.lam == c.thrust_max);
  QS_CHECK(out.flags & QS_FLAG_THRUST_SATURATED);
  QS_CHECK(out.flags & QS_FLAG_LAW_INVALID);
  QS_CHECK(!(out.flags & QS_FLAG_LAMBDA_FLOOR));
  QS_CHECK(qs_onboard_step(&s, below, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(out.lam == c.thrust_max && s.lam <= c.thrust_max); /* the clamped state is used */
  /* Above it: floor. */
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, above, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(s.lam == c.thrust_min);
  QS_CHECK(out.flags & QS_FLAG_LAMBDA_FLOOR);
  QS_CHECK(out.flags & QS_FLAG_LAW_INVALID);
  QS_CHECK(!(out.flags & QS_FLAG_THRUST_SATURATED));
  QS_CHECK(qs_onboard_step(&s, above, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(out.lam == c.thrust_min && out.lam > 0);
  /* Small error, short step: no saturation, lambda_{n+1} = lambda_n + lamdot dt exactly. */
  QS_CHECK(init_default(&s, &c) == QS_OK);
  {
    const qs_real x[3] = {QS_R(0.01), 0, QS_R(0.02)};
    qs_real pdot[3], pddot[3], pdddot[3], grad[3], phi;
    qs_real lamdot, w[3], v_e[3];
    const qs_real zero = 0;
    call_vp(&c, s.p, s.qbar, s.qbar_dot, ZERO3, pdot, pddot, pdddot, grad, &phi);
    call_controller(&c, x, ZERO3, I3, s.lam, s.p, pdot, pddot, pdddot, zero, &lamdot, w, v_e);
    lam0 = s.lam;
    QS_CHECK(qs_onboard_step(&s, x, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
    QS_CHECK(s.lam == lam0 + lamdot * QS_R(0.01));
    QS_CHECK(!(out.flags & (QS_FLAG_LAW_INVALID | QS_FLAG_THRUST_SATURATED | QS_FLAG_LAMBDA_FLOOR)));
  }
}

static void test_rate_limits_and_heading(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  qs_real R[9];
  int i;
  /* Rolled 0.5 rad with tight rate limits: clamped, flagged. */
  c.rate_max[0] = QS_R(0.05);
  c.rate_max[1] = QS_R(0.05);
  rot_x(0.5, R);
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, R) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, R, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(out.flags & QS_FLAG_RATE_SATURATED);
  QS_CHECK(out.flags & QS_FLAG_LAW_INVALID);
  for (i = 0; i < 3; ++i) {
    QS_CHECK(out.w[i] <= c.rate_max[i] && out.w[i] >= -c.rate_max[i]);
  }
  QS_CHECK(out.w[0] == c.rate_max[0] || out.w[0] == -c.rate_max[0]);
  /* Heading hold: yawed by 0.5 rad, w3 = -heading_gain sin(0.5) (within rate_max[2]). */
  c = default_cfg();
  c.heading_gain = QS_R(2.0);
  rot_z(0.5, R);
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, R) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, R, QS_R(0.01), &out) == QS_OK);
  QS_CHECK_NEAR(out.w[2], -2.0 * sin(0.5), 1e-6);
  QS_CHECK(!(out.flags & QS_FLAG_RATE_SATURATED));
  /* A reference heading of 0.5 rad: no correction. */
  c.heading_ref_cos = (qs_real)cos(0.5);
  c.heading_ref_sin = (qs_real)sin(0.5);
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, R) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, R, QS_R(0.01), &out) == QS_OK);
  QS_CHECK_NEAR(out.w[2], 0.0, 1e-6);
  /* Large yaw error: w3 clamped to rate_max[2]. */
  c = default_cfg();
  c.heading_gain = QS_R(10.0);
  rot_z(1.0, R);
  QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, R) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, R, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(out.w[2] == -c.rate_max[2]);
  QS_CHECK(out.flags & QS_FLAG_RATE_SATURATED);
  /* Pointing straight down the body x axis (R00 = R10 = 0): sin term taken as 0. */
  {
    const qs_real Rp[9] = {0, 0, 1, 0, 1, 0, -1, 0, 0}; /* pitch 90 degrees */
    c = default_cfg();
    c.rate_max[0] = c.rate_max[1] = QS_R(100.0);
    c.rate_max[2] = QS_R(100.0);
    QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, Rp) == QS_OK);
    QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, Rp, QS_R(0.01), &out) == QS_OK);
    QS_CHECK(out.w[2] == 0);
  }
  /* External yaw rate: passed through, clamped. */
  c = default_cfg();
  c.heading_mode = QS_HEADING_EXTERNAL;
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_set_yaw_rate(&s, QS_R(0.3)) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(out.w[2] == QS_R(0.3));
  QS_CHECK(qs_onboard_set_yaw_rate(&s, QS_R(-5.0)) == QS_OK);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, QS_R(0.01), &out) == QS_OK);
  QS_CHECK(out.w[2] == -c.rate_max[2]);
  QS_CHECK(out.flags & QS_FLAG_RATE_SATURATED);
  /* w3 alone clamped, at hover: w3 does not enter (7)-(9), so the law still holds */
  QS_CHECK(out.w[0] > -c.rate_max[0] && out.w[0] < c.rate_max[0]);
  QS_CHECK(out.w[1] > -c.rate_max[1] && out.w[1] < c.rate_max[1]);
  QS_CHECK(!(out.flags & (QS_FLAG_LAW_INVALID | QS_FLAG_THRUST_SATURATED | QS_FLAG_LAMBDA_FLOOR)));
}

/* ---- VP ---------------------------------------------------------------------------------------- */

/* Without obstacles one step is: q_used = q, qbar_ddot (12), qs_vp, Taylor step over dt,
 * exact filter step; compared bit for bit with direct calls of the generated code. */
static void test_step_composition_without_obstacles(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real q[3] = {QS_R(0.03), QS_R(-0.02), QS_R(0.01)};
  const qs_real x[3] = {QS_R(0.05), QS_R(0.02), QS_R(-0.01)};
  const qs_real xdot[3] = {QS_R(0.1), QS_R(-0.05), QS_R(0.02)};
  const qs_real dt = QS_R(0.02);
  qs_real R[9];
  int n;
  int i;
  c.obstacles[0].gain = 0; /* no active obstacle */
  rot_x(0.05, R);
  QS_CHECK(qs_onboard_init(&s, &c, x, xdot, R) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q, 1u, 0) == QS_OK);
  for (n = 0; n < 20; ++n) {
    const qs_real kp = c.bp * c.bp;
    qs_real qbdd[3], pdot[3], pddot[3], pdddot[3], grad[3], phi;
    qs_real lamdot, w[3], v_e[3], y[3];
    qs_real p_new[3], qb_new[3], qbd_new[3];
    const qs_real lam = s.lam;
    const qs_real h2 = dt * dt;
    const qs_real h3 = h2 * dt;
    qs_real sin_err;
    for (i = 0; i < 3; ++i) {
      qbdd[i] = kp * (q[i] - s.qbar[i]) - (QS_R(2) * c.bp) * s.qbar_dot[i];
    }
    call_vp(&c, s.p, s.qbar, s.qbar_dot, qbdd, pdot, pddot, pdddot, grad, &phi);
    sin_err = (R[1] * c.heading_ref_cos - R[0] * c.heading_ref_sin) /
              (qs_real)sqrt((double)(R[0] * R[0] + R[1] * R[1]));
    call_controller(&c, x, xdot, R, lam, s.p, pdot, pddot, pdddot, -c.heading_gain * sin_err,
                    &lamdot, w, v_e);
    {
      GEN_WORK(QS_HAPTIC);
      arg[GENM(QS_HAPTIC, ARG_XDOT)] = xdot;
      arg[GENM(QS_HAPTIC, ARG_GRAD_PHI)] = grad;
      arg[GENM(QS_HAPTIC, ARG_ETA)] = &c.eta;
      res[GENM(QS_HAPTIC, RES_Y)] = y;
      QS_CHECK(GEN(qs_haptic)(arg, res, iw, work, 0) == 0);
    }
    for (i = 0; i < 3; ++i) {
      const qs_real d =
          (pdot[i] * dt + (pddot[i] * h2) / QS_R(2)) + (pdddot[i] * h3) / QS_R(6);
      p_new[i] = s.p[i] + d;
    }
    call_filter_step(&c, s.qbar, s.qbar_dot, q, dt, qb_new, qbd_new);
    QS_CHECK(qs_onboard_step(&s, x, xdot, R, dt, &out) == QS_OK);
    if (!QS_CHECK(out.flags == 0u)) {
      printf("    step %d: flags 0x%x\n", n, (unsigned)out.flags);
    }
    QS_CHECK(qs_onboard_on_command(&s, q, (uint64_t)n + 2u, s.time) == QS_OK);
    QS_CHECK(out.lam == lam);
    QS_CHECK(s.lam == lam + lamdot * dt);
    QS_CHECK(out.phi == phi);
    for (i = 0; i < 3; ++i) {
      QS_CHECK(out.w[i] == w[i]);
      QS_CHECK(out.v_e[i] == v_e[i]);
      QS_CHECK(out.y[i] == y[i]);
      QS_CHECK(out.pdot[i] == pdot[i]);
      QS_CHECK(s.p[i] == p_new[i]);
      QS_CHECK(s.qbar[i] == qb_new[i]);
      QS_CHECK(s.qbar_dot[i] == qbd_new[i]);
    }
  }
  QS_CHECK(s.steps == 20u && s.faults == 0u);
  QS_CHECK_NEAR(s.time, 20 * 0.02, 1e-5);
}

static double dist_to(const qs_real p[3], const qs_obstacle_t* o)
{
  const double d0 = (double)p[0] - (double)o->position[0];
  const double d1 = (double)p[1] - (double)o->position[1];
  const double d2 = (double)p[2] - (double)o->position[2];
  return sqrt(d0 * d0 + d1 * d1 + d2 * d2);
}

/* Drive the VP at an obstacle with long steps; returns the flags seen, fails on any entry
 * into r_in or any fault. */
static uint32_t run_at_obstacle(int max_substeps, double fraction, double dt_d, int steps,
                                double* min_clearance)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real q[3] = {QS_R(0.3), 0, 0}; /* eta q = 3 m/s towards +x */
  uint32_t seen = 0;
  int n;
  c.obstacles[0].position[0] = QS_R(1.0);
  c.obstacles[0].position[1] = QS_R(0.05);
  c.obstacles[0].position[2] = QS_R(0.0);
  c.obstacles[0].r_in = QS_R(0.5);
  c.obstacles[0].r_out = QS_R(1.0);
  c.obstacles[0].gain = QS_R(0.2);
  c.command_norm_max = QS_R(QS_COMMAND_MAX); /* the 3 m/s approach, not Prop. 1's bound */
  c.vp_max_substeps = max_substeps;
  c.vp_step_fraction = (qs_real)fraction;
  c.thrust_max = QS_R(1000.0);
  c.rate_max[0] = c.rate_max[1] = c.rate_max[2] = QS_R(1000.0);
  QS_CHECK(init_default(&s, &c) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&s, q, 1u, 0) == QS_OK);
  memset(&out, 0, sizeof out);
  *min_clearance = 1e9;
  for (n = 0; n < steps; ++n) {
    qs_status st;
    double d;
    /* Perfect tracking: the UAV is at the VP with its velocity. */
    qs_real x[3];
    memcpy(x, s.p, sizeof x);
    {
      qs_real xdot[3];
      memcpy(xdot, out.pdot, sizeof xdot);
      st = qs_onboard_step(&s, x, xdot, I3, (qs_real)dt_d, &out);
    }
    if (!QS_CHECK(st == QS_OK)) {
      printf("    step %d: %s\n", n, qs_status_string(st));
      break;
    }
    seen |= out.flags;
    d = dist_to(s.p, &c.obstacles[0]) - (double)c.obstacles[0].r_in;
    if (d < *min_clearance) {
      *min_clearance = d;
    }
    if (!QS_CHECK(d > 0.0)) {
      printf("    step %d: VP inside r_in (clearance %g)\n", n, d);
      break;
    }
    /* Keep the command fresh. */
    QS_CHECK(qs_onboard_on_command(&s, q, (uint64_t)n + 2u, s.time) == QS_OK);
  }
  return seen;
}

/* The step keeps exp(A h) of the filter for the last step length h: with a step length
 * that changes now and then, the cached transition gives bit for bit what recomputing it
 * every step gives. */
static void test_filter_transition_cache(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t cached;
  qs_onboard_t fresh;
  qs_onboard_output_t out_c;
  qs_onboard_output_t out_f;
  const qs_real q[3] = {QS_R(0.2), QS_R(-0.1), QS_R(0.05)};
  const qs_real x[3] = {QS_R(0.05), QS_R(0.02), QS_R(-0.01)};
  const qs_real xdot[3] = {QS_R(0.1), QS_R(-0.05), QS_R(0.02)};
  const qs_real dts[4] = {QS_R(0.005), QS_R(0.005), QS_R(0.004), QS_R(0.005)};
  qs_real R[9];
  int recomputed = 0;
  int n;
  rot_x(0.05, R);
  QS_CHECK(qs_onboard_init(&cached, &c, x, xdot, R) == QS_OK);
  QS_CHECK(qs_onboard_init(&fresh, &c, x, xdot, R) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&cached, q, 1u, 0) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&fresh, q, 1u, 0) == QS_OK);
  for (n = 0; n < 60; ++n) {
    const qs_real dt = dts[n % 4];
    const qs_real before = cached.filter_h;
    fresh.filter_valid = 0; /* forces exp(A h) to be evaluated again */
    QS_CHECK(qs_onboard_step(&cached, x, xdot, R, dt, &out_c) == QS_OK);
    QS_CHECK(qs_onboard_step(&fresh, x, xdot, R, dt, &out_f) == QS_OK);
    recomputed += !(before == cached.filter_h);
    QS_CHECK(memcmp(cached.qbar, fresh.qbar, sizeof cached.qbar) == 0);
    QS_CHECK(memcmp(cached.qbar_dot, fresh.qbar_dot, sizeof cached.qbar_dot) == 0);
    QS_CHECK(memcmp(cached.p, fresh.p, sizeof cached.p) == 0);
    QS_CHECK(memcmp(&cached.lam, &fresh.lam, sizeof cached.lam) == 0);
    QS_CHECK(memcmp(out_c.w, out_f.w, sizeof out_c.w) == 0);
  }
  /* h changed at steps 0 (first), 2, 3, 6, 7, ...: the cache was used in between */
  QS_CHECK(recomputed > 0 && recomputed < 60);
  QS_CHECK(cached.filter_valid && cached.filter_h == dts[59 % 4]);
  /* The kept transition is what a step with the same h applies: a marked one changes the
   * result (it was not recomputed), and a new h replaces it. */
  cached.filter_transition[0] = QS_R(2) * cached.filter_transition[0];
  fresh.filter_valid = 0;
  QS_CHECK(qs_onboard_step(&cached, x, xdot, R, dts[59 % 4], &out_c) == QS_OK);
  QS_CHECK(qs_onboard_step(&fresh, x, xdot, R, dts[59 % 4], &out_f) == QS_OK);
  QS_CHECK(memcmp(cached.qbar, fresh.qbar, sizeof cached.qbar) != 0);
  QS_CHECK(qs_onboard_step(&cached, x, xdot, R, QS_R(0.003), &out_c) == QS_OK);
  QS_CHECK(qs_onboard_step(&fresh, x, xdot, R, QS_R(0.003), &out_f) == QS_OK);
  QS_CHECK(memcmp(cached.filter_transition, fresh.filter_transition,
                  sizeof cached.filter_transition) == 0);
}

/* qs_onboard_set_period keeps exp(A dt) for steps of dt: the first step then does not
 * recompute it (a marked transition shows in its result), and every result is bit for bit
 * that of a loop without the call (the kept transition is the one that step would compute);
 * bad arguments are refused. */
static void test_set_period(void)
{
  static qs_onboard_t plain;
  static qs_onboard_t fixed;
  static qs_onboard_t zeroed;
  qs_onboard_config_t c = default_cfg();
  qs_onboard_output_t a;
  qs_onboard_output_t b;
  const qs_real q[3] = {QS_R(0.05), QS_R(-0.02), QS_R(0.01)};
  const qs_real x[3] = {QS_R(0.01), 0, QS_R(-0.02)};
  const qs_real xdot[3] = {QS_R(0.1), 0, 0};
  const qs_real dt = QS_R(0.005);
  qs_real transition[4];
  int n;
  QS_CHECK(init_default(&plain, &c) == QS_OK && init_default(&fixed, &c) == QS_OK);
  QS_CHECK(qs_onboard_set_period(&fixed, dt) == QS_OK);
  QS_CHECK(fixed.filter_valid && fixed.filter_h == dt);
  memcpy(transition, fixed.filter_transition, sizeof transition);
  memset(&a, 0, sizeof a); /* the padding too: the outputs are compared with memcmp */
  memset(&b, 0, sizeof b);
  QS_CHECK(qs_onboard_on_command(&plain, q, 1u, 0) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&fixed, q, 1u, 0) == QS_OK);
  for (n = 0; n < 40; ++n) {
    const qs_real h = (n % 10 == 9) ? QS_R(0.004) : dt; /* now and then another length */
    QS_CHECK(qs_onboard_step(&plain, x, xdot, I3, h, &a) == QS_OK);
    QS_CHECK(qs_onboard_step(&fixed, x, xdot, I3, h, &b) == QS_OK);
    QS_CHECK(memcmp(&a, &b, sizeof a) == 0);
    QS_CHECK(memcmp(plain.qbar, fixed.qbar, sizeof plain.qbar) == 0);
    QS_CHECK(memcmp(plain.p, fixed.p, sizeof plain.p) == 0 && plain.lam == fixed.lam);
    if (n == 0) { /* the step's own transition for dt is the kept one */
      QS_CHECK(memcmp(plain.filter_transition, transition, sizeof transition) == 0);
    }
  }
  /* The first step uses the kept transition, not one of its own: a marked one changes it. */
  QS_CHECK(init_default(&fixed, &c) == QS_OK && init_default(&plain, &c) == QS_OK);
  QS_CHECK(qs_onboard_set_period(&fixed, dt) == QS_OK);
  fixed.filter_transition[0] = QS_R(2) * fixed.filter_transition[0];
  QS_CHECK(qs_onboard_on_command(&plain, q, 1u, 0) == QS_OK);
  QS_CHECK(qs_onboard_on_command(&fixed, q, 1u, 0) == QS_OK);
  QS_CHECK(qs_onboard_step(&plain, x, xdot, I3, dt, &a) == QS_OK);
  QS_CHECK(qs_onboard_step(&fixed, x, xdot, I3, dt, &b) == QS_OK);
  QS_CHECK(memcmp(plain.qbar, fixed.qbar, sizeof plain.qbar) != 0);
  QS_CHECK(qs_onboard_set_period(NULL, dt) == QS_ERR_NULL);
  QS_CHECK(qs_onboard_set_period(&fixed, 0) == QS_ERR_INPUT);
  QS_CHECK(qs_onboard_set_period(&fixed, -dt) == QS_ERR_INPUT);
  QS_CHECK(qs_onboard_set_period(&fixed, (qs_real)NAN) == QS_ERR_INPUT);
  QS_CHECK(qs_onboard_set_period(&fixed, QS_R(QS_DT_MAX) * QS_R(1.5)) == QS_ERR_INPUT);
  QS_CHECK(qs_onboard_set_period(&fixed, QS_R(QS_DT_MAX)) == QS_OK);
  c.m = QS_R(-1.0);
  QS_CHECK(init_default(&zeroed, &c) != QS_OK);
  QS_CHECK(qs_onboard_set_period(&zeroed, dt) == QS_ERR_CONFIG);
}

/* docs/firmware.md item 5, rounding: far from the origin (ulp(p) ~ 1e-4 m in float), with
 * vp_step_fraction just below 1 and a command that drives the VP at the obstacle, a move
 * limited to fraction * D rounds onto r_in; that fault recurred at every later step (the
 * state does not advance on a fault).  Below the clearance where rounding can matter, moves
 * are cut (within 2B of r_in, checked for their clearance) and provisional until the next
 * step's evaluation: no fault, the VP stays outside and keeps approaching (to within a few
 * rounding bounds). */
static void test_vp_rounding_never_reaches_r_in(void)
{
  /* Far from the origin for the precision under test, and the largest fraction below 1. */
  static const double origins[3] = {0.0, QS_REAL_IS_DOUBLE ? 1e6 : 1000.0,
                                    QS_REAL_IS_DOUBLE ? 1e7 : 5000.0};
  const qs_real fraction = QS_REAL_IS_DOUBLE ? (qs_real)0.99999999999999989 : (qs_real)0.99999994f;
  static const int substeps[2] = {1, 16};
  int o;
  int k;
  for (o = 0; o < 3; ++o) {
    for (k = 0; k < 2; ++k) {
      qs_onboard_config_t c = default_cfg();
      qs_onboard_t s;
      qs_onboard_output_t out;
      const qs_real x0[3] = {(qs_real)origins[o], 0, 0};
      const qs_real q[3] = {QS_R(QS_COMMAND_MAX), 0, 0}; /* the largest accepted */
      double min_clearance = 1e9;
      int faults = 0;
      int n;
      c.obstacles[0].position[0] = (qs_real)(origins[o] + 2.0);
      c.obstacles[0].position[1] = 0;
      c.obstacles[0].position[2] = 0;
      c.obstacles[0].r_in = QS_R(0.5);
      c.obstacles[0].r_out = QS_R(1.5);
      c.obstacles[0].gain = QS_R(1e-6);
      c.vp_step_fraction = fraction;
      c.vp_max_substeps = substeps[k];
      c.command_norm_max = QS_R(QS_COMMAND_MAX); /* q at that norm: not scaled */
      c.command_timeout = QS_R(1e9);
      c.thrust_max = QS_R(1000.0);
      c.rate_max[0] = c.rate_max[1] = c.rate_max[2] = QS_R(1000.0);
      QS_CHECK(qs_onboard_init(&s, &c, x0, ZERO3, I3) == QS_OK);
      QS_CHECK(qs_onboard_on_command(&s, q, 1u, 0) == QS_OK);
      memset(&out, 0, sizeof out);
      for (n = 0; n < 2000; ++n) {
        qs_real x[3];
        qs_real xdot[3];
        double d;
        memcpy(x, s.p, sizeof x);
        memcpy(xdot, out.pdot, sizeof xdot);
        faults += qs_onboard_step(&s, x, xdot, I3, QS_R(0.05), &out) != QS_OK;
        d = dist_to(s.p, &c.obstacles[0]) - (double)c.obstacles[0].r_in;
        min_clearance = d < min_clearance ? d : min_clearance;
      }
      QS_CHECK(faults == 0);
      QS_CHECK(min_clearance > 0.0);
      /* It got close (within the rounding bounds, ~0.06 m at 5 km in float), not held at
       * its first limited move (~1.5 m). */
      QS_CHECK(min_clearance < 0.1);
      printf("  VP rounding at x0 = %g m, %d sub-step(s): min clearance %.3g m, %d faults\n",
             origins[o], substeps[k], min_clearance, faults);
    }
  }
}

/* The least clearance ||p - p_o|| - r_in over the used slots of c (double), and whether p is
 * inside some used slot's r_out (where the obstacle is active). */
static double least_clearance(const qs_onboard_config_t* c, const qs_real p[3], int* in_r_out)
{
  double least = 1e300;
  int j;
  *in_r_out = 0;
  for (j = 0; j < QS_MAX_OBSTACLES; ++j) {
    const qs_obstacle_t* o = &c->obstacles[j];
    if (o->gain > 0) {
      const double d = dist_to(p, o);
      least = (d - (double)o->r_in < least) ? d - (double)o->r_in : least;
      *in_r_out |= d < 0.999 * (double)o->r_out;
    }
  }
  return least;
}

/* One obstacle 1 m ahead of origin_x along x (r_in 0.5, r_out 1, gain 0.002), the command
 * q = (0.05, 0, 0) (eta q = 0.5 m/s straight at it), vp_step_fraction the largest below 1:
 * the configuration of run_band's single-obstacle runs. */
static qs_onboard_config_t band_cfg(double origin_x, int max_substeps)
{
  qs_onboard_config_t c = default_cfg();
  c.obstacles[0].position[0] = (qs_real)(origin_x + 1.0);
  c.obstacles[0].position[1] = 0;
  c.obstacles[0].position[2] = 0;
  c.obstacles[0].r_in = QS_R(0.5);
  c.obstacles[0].r_out = QS_R(1.0);
  c.obstacles[0].gain = QS_R(0.002);
  c.vp_step_fraction = QS_REAL_IS_DOUBLE ? (qs_real)0.99999999999999989 : (qs_real)0.99999994f;
  c.vp_max_substeps = max_substeps;
  c.command_timeout = QS_R(1e9);
  c.thrust_max = QS_R(1000.0);
  c.rate_max[0] = c.rate_max[1] = c.rate_max[2] = QS_R(1000.0);
  return c;
}

/* Drive the VP from x0 = (origin_x, 0, 0) under the command q (the UAV at the last
 * reference) with the configuration c, whose vp_step_fraction is so near 1 that the whole
 * approach is within rounding of r_in (docs/firmware.md item 5): every move is provisional,
 * and the next step's evaluation at its end checks it.  Every third step after a move that
 * ends inside some r_out runs with every used slot's gain at HUGE_FINITE in the packed
 * table, so that this evaluation overflows: the step refuses the move -- its outputs are the
 * controller's at the move's start with the stored evaluation (qs_controller called here,
 * with the rate limits), the VP holds there and the filter takes one exact step over dt
 * (qs_filter_step).  A move whose end overflows unforced (qs_vp there, called here, not
 * finite) or leaves less than its floor is refused the same way (counted in *unforced),
 * and no other move is.  Every
 * pending move keeps the floor min(D, B) of its start, and the VP never enters an r_in.
 * With one sub-step, each move starts at the step's p: the stored start and evaluation are p
 * and qs_vp there.  *s is left with a move pending.  Returns the number of refusals. */
static int run_band(qs_onboard_t* s, const qs_onboard_config_t* cfg, const qs_real q[3],
                    double origin_x, int* pending, int* within_2b, int* unforced)
{
  static qs_onboard_t before;
  const qs_onboard_config_t c = *cfg;
  qs_onboard_output_t out;
  const qs_real dt = QS_R(0.02);
  const qs_real x0[3] = {(qs_real)origin_x, 0, 0};
  int refused = 0;
  int n;
  int j;
  *pending = 0;
  *within_2b = 0;
  *unforced = 0;
  QS_CHECK(qs_onboard_init(s, &c, x0, ZERO3, I3) == QS_OK);
  QS_CHECK(qs_onboard_on_command(s, q, 1u, 0) == QS_OK);
  memset(&out, 0, sizeof out);
  memcpy(out.p, x0, sizeof out.p);
  for (n = 0; n < 300 || !s->vp_pending; ++n) {
    int in_r_out;
    int poisoned;
    int overflowed = 0; /* the pending move's end, evaluated by the step, is not finite */
    qs_real gains[QS_MAX_OBSTACLES];
    qs_real x[3];
    qs_real xdot[3];
    (void)least_clearance(&c, s->p, &in_r_out);
    /* (the poisoned gains overflow the evaluation only where an obstacle is active) */
    poisoned = s->vp_pending && n % 3 == 0 && in_r_out;
    memcpy(x, out.p, sizeof x); /* perfect tracking: the UAV at the last reference */
    memcpy(xdot, out.pdot, sizeof xdot);
    before = *s;
    for (j = 0; j < QS_MAX_OBSTACLES; ++j) {
      gains[j] = s->obstacle_table[6 * j + 5];
      if (poisoned && gains[j] > 0) {
        s->obstacle_table[6 * j + 5] = HUGE_FINITE;
      }
    }
    if (before.vp_pending && !poisoned) {
      /* the check the step makes, here by the whole-table qs_vp (the runtime's evaluation
       * is bit for bit qs_vp's) and the distances in double */
      qs_real qbdd[3], pdot[3], pddot[3], pdddot[3], grad[3], phi;
      double sum = 0;
      int i;
      filter_accel(&c, q, before.qbar, before.qbar_dot, qbdd);
      call_vp(&c, before.p, before.qbar, before.qbar_dot, qbdd, pdot, pddot, pdddot, grad,
              &phi);
      for (i = 0; i < 3; ++i) {
        sum += (double)pdot[i] + (double)pddot[i] + (double)pdddot[i] + (double)grad[i];
      }
      overflowed = !isfinite(sum + (double)phi) ||
                   least_clearance(&c, before.p, &in_r_out) < (double)before.vp_pending_floor;
    }
    if (!QS_CHECK(qs_onboard_step(s, x, xdot, I3, dt, &out) == QS_OK) || n > 400) {
      break;
    }
    for (j = 0; j < QS_MAX_OBSTACLES; ++j) {
      s->obstacle_table[6 * j + 5] = gains[j];
    }
    QS_CHECK(least_clearance(&c, s->p, &in_r_out) > 0.0);
    if (poisoned || overflowed) {
      const qs_vp_eval_t* e = &before.vp_move_start_eval;
      qs_real lamdot, w[3], v_e[3], qb[3], qbd[3];
      int i;
      refused += poisoned;
      *unforced += overflowed;
      QS_CHECK(out.flags & QS_FLAG_VP_MOVE_REFUSED);
      QS_CHECK(out.flags & QS_FLAG_VP_STEP_LIMITED);
      call_controller(&c, x, xdot, I3, before.lam, before.vp_move_start, e->pdot, e->pddot,
                      e->pdddot, -c.heading_gain * QS_R(0), &lamdot, w, v_e);
      for (i = 0; i < 3; ++i) { /* the rate limits, as the step applies them (item 3) */
        if (!(fabs((double)w[i]) <= (double)c.rate_max[i])) {
          w[i] = (w[i] > 0) ? c.rate_max[i] : -c.rate_max[i];
        }
      }
      call_filter_step(&c, before.qbar, before.qbar_dot, q, dt, qb, qbd);
      QS_CHECK(memcmp(out.p, before.vp_move_start, sizeof out.p) == 0);
      QS_CHECK(memcmp(s->p, before.vp_move_start, sizeof s->p) == 0);
      QS_CHECK(memcmp(out.pdot, e->pdot, sizeof out.pdot) == 0);
      QS_CHECK(out.phi == e->phi);
      QS_CHECK(memcmp(out.w, w, sizeof w) == 0 && memcmp(out.v_e, v_e, sizeof v_e) == 0);
      QS_CHECK(s->lam == before.lam + lamdot * dt);
      QS_CHECK(memcmp(s->qbar, qb, sizeof qb) == 0 &&
               memcmp(s->qbar_dot, qbd, sizeof qbd) == 0);
      QS_CHECK(!s->vp_pending && !(out.flags & QS_FLAG_VP_SUBSTEPPED));
      continue;
    }
    QS_CHECK(!(out.flags & QS_FLAG_VP_MOVE_REFUSED));
    QS_CHECK(out.flags & QS_FLAG_VP_STEP_LIMITED); /* the band: every step */
    QS_CHECK(memcmp(out.p, before.p, sizeof out.p) == 0); /* an accepted move: tracked */
    if (s->vp_pending) {
      const qs_vp_eval_t* e = &s->vp_move_start_eval;
      /* B = 2 F eps D + offset with D the clearance at the move's start (its evaluation) */
      const qs_real D = e->clearance;
      const qs_real B =
          (QS_R(32) * (QS_REAL_IS_DOUBLE ? (qs_real)DBL_EPSILON : (qs_real)FLT_EPSILON)) * D +
          s->vp_check_offset;
      ++*pending;
      *within_2b += !(D - QS_R(2) * B > 0);
      QS_CHECK(s->vp_pending_floor == ((D < B) ? D : B));
      QS_CHECK(least_clearance(&c, s->p, &in_r_out) >=
               (double)s->vp_pending_floor * (1.0 - 1e-3));
      if (c.vp_max_substeps == 1) {
        qs_real qbdd[3], pdot[3], pddot[3], pdddot[3], grad[3], phi;
        filter_accel(&c, q, before.qbar, before.qbar_dot, qbdd);
        call_vp(&c, before.p, before.qbar, before.qbar_dot, qbdd, pdot, pddot, pdddot, grad,
                &phi);
        QS_CHECK(memcmp(s->vp_move_start, before.p, sizeof s->vp_move_start) == 0);
        QS_CHECK(memcmp(e->pdot, pdot, sizeof pdot) == 0 &&
                 memcmp(e->pddot, pddot, sizeof pddot) == 0);
        QS_CHECK(memcmp(e->pdddot, pdddot, sizeof pdddot) == 0);
        QS_CHECK(memcmp(e->grad_phi, grad, sizeof grad) == 0 && e->phi == phi);
      }
    }
  }
  return refused;
}

/* run_band near the origin with one sub-step (every check), then with 16 sub-steps and far
 * from the origin (within 2B of r_in: moves checked for their clearance), then the floor's
 * refusal, a fault while a move is pending and the step after it. */
static void test_vp_band_moves_are_provisional(void)
{
  static qs_onboard_t s;
  static qs_onboard_t before;
  static qs_onboard_t twin;
  qs_onboard_output_t out;
  qs_onboard_output_t out_twin;
  const qs_real dt = QS_R(0.02);
  /* B (item 5) 2.9 cm in float at 5 km and 5.3 cm in double at 5e12 m, more than half the
   * closest approach (4.4 cm near the origin), so the approach gets within 2B of r_in */
  const double far = QS_REAL_IS_DOUBLE ? 5e12 : 5000.0;
  int pending;
  int within_2b;
  int unforced;
  const qs_real q[3] = {QS_R(0.05), 0, 0};
  qs_onboard_config_t c = band_cfg(0.0, 1);
  int refused = run_band(&s, &c, q, 0.0, &pending, &within_2b, &unforced);
  printf("  VP band moves, 1 sub-step: %d provisional, %d refused, %d within 2B\n", pending,
         refused, within_2b);
  QS_CHECK(pending > 150 && refused > 40 && unforced == 0);
  c = band_cfg(far, 16);
  refused = run_band(&s, &c, q, far, &pending, &within_2b, &unforced);
  printf("  VP band moves, 16 sub-steps at %g m: %d provisional, %d refused, %d within 2B\n",
         far, pending, refused, within_2b);
  QS_CHECK(pending > 50 && refused > 20 && within_2b > 10 && unforced == 0);
  /* A pending move whose end leaves less than its floor is refused too. */
  c = band_cfg(0.0, 1);
  refused = run_band(&s, &c, q, 0.0, &pending, &within_2b, &unforced);
  QS_CHECK(s.vp_pending);
  memset(&out, 0, sizeof out);
  before = s;
  s.vp_pending_floor = QS_R(1e30);
  QS_CHECK(qs_onboard_step(&s, before.p, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(out.flags & QS_FLAG_VP_MOVE_REFUSED);
  QS_CHECK(memcmp(s.p, before.vp_move_start, sizeof s.p) == 0 && !s.vp_pending);
  /* A fault while a move is pending reports the move's start, keeps the state, and the step
   * after it is the step the fault interrupted (a twin that never faulted). */
  refused = run_band(&s, &c, q, 0.0, &pending, &within_2b, &unforced);
  QS_CHECK(s.vp_pending);
  twin = s;
  {
    qs_real bad[3];
    memcpy(bad, s.p, sizeof bad);
    bad[1] = (qs_real)NAN;
    before = s;
    QS_CHECK(qs_onboard_step(&s, bad, ZERO3, I3, dt, &out) == QS_ERR_INPUT);
    QS_CHECK(memcmp(out.p, s.vp_move_start, sizeof out.p) == 0);
    QS_CHECK(memcmp(s.p, before.p, sizeof s.p) == 0 && s.vp_pending);
    QS_CHECK(out.w[0] == 0 && out.w[1] == 0 && out.w[2] == 0);
  }
  memset(&out, 0, sizeof out);
  memset(&out_twin, 0, sizeof out_twin);
  QS_CHECK(qs_onboard_step(&s, before.vp_move_start, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(qs_onboard_step(&twin, before.vp_move_start, ZERO3, I3, dt, &out_twin) == QS_OK);
  QS_CHECK(memcmp(&out, &out_twin, sizeof out) == 0); /* the clock aside: no command ages */
  QS_CHECK(memcmp(s.p, twin.p, sizeof s.p) == 0 && s.vp_pending == twin.vp_pending);
}

/* run_band with four overlapping active obstacles around the VP (as the bench's synthetic
 * scene: at 0.60, 0.62, 0.64 and 0.66 m along +-x and +-y, r_in 0.55, here r_out 1.2 and
 * gain 0.002, so that the command q = (0.05, 0.01, 0) brings the VP to within a few cm of
 * r_in), near the origin with 1 and 8 sub-steps, and far from it (within 2B of r_in, so moves
 * are checked for their clearance to all four). */
/* Obstacles 0-3 of c at 0.60, 0.62, 0.64 and 0.66 m from (origin_x, 0, 0) along +-x and +-y,
 * r_in 0.55, with r_out and gain given. */
static void four_obstacles(qs_onboard_config_t* c, double origin_x, qs_real r_out, qs_real gain)
{
  static const double dir[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
  int j;
  for (j = 0; j < 4; ++j) {
    const double dist = 0.6 + 0.02 * j;
    c->obstacles[j].position[0] = (qs_real)(origin_x + dist * dir[j][0]);
    c->obstacles[j].position[1] = (qs_real)(dist * dir[j][1]);
    c->obstacles[j].position[2] = 0;
    c->obstacles[j].r_in = QS_R(0.55);
    c->obstacles[j].r_out = r_out;
    c->obstacles[j].gain = gain;
  }
}

static void test_vp_band_moves_four_obstacles(void)
{
  static qs_onboard_t s;
  const qs_real q[3] = {QS_R(0.05), QS_R(0.01), 0};
  /* B about 3 cm in both precisions (at 5e12 m in double, B exceeds the clearance the VP
   * settles at, and the floor min(D, B) = D then holds it: few moves to check) */
  const double far = QS_REAL_IS_DOUBLE ? 3e12 : 5000.0;
  static const int substeps[3] = {1, 8, 1};
  int run;
  for (run = 0; run < 3; ++run) {
    const double origin_x = (run == 2) ? far : 0.0;
    qs_onboard_config_t c = band_cfg(origin_x, substeps[run]);
    int pending;
    int within_2b;
    int unforced;
    int refused;
    four_obstacles(&c, origin_x, QS_R(1.2), QS_R(0.002));
    refused = run_band(&s, &c, q, origin_x, &pending, &within_2b, &unforced);
    printf("  VP band moves, four obstacles, %d sub-step(s) at %g m: %d provisional, %d refused"
           " (+ %d unforced), %d within 2B\n", substeps[run], origin_x, pending, refused,
           unforced, within_2b);
    QS_CHECK(pending > 100 && refused > 40);
    QS_CHECK((run == 2) ? within_2b > 10 : within_2b == 0);
  }
  /* The bench's scene itself (r_out 2, gain 1, its command): the VP reaches to within about
   * 1.4e-5 m of r_in in its first steps, where in float the derivatives at a move's end
   * overflow unforced: those moves are refused (and checked as the forced refusals are). */
  {
    const qs_real q_bench[3] = {QS_R(0.1), QS_R(0.02), 0};
    qs_onboard_config_t c = band_cfg(0.0, 1);
    int pending;
    int within_2b;
    int unforced;
    int refused;
    four_obstacles(&c, 0.0, QS_R(2.0), QS_R(1.0));
    refused = run_band(&s, &c, q_bench, 0.0, &pending, &within_2b, &unforced);
    printf("  VP band moves, the bench's four obstacles: %d provisional, %d refused (+ %d"
           " unforced)\n", pending, refused, unforced);
    QS_CHECK(pending > 5);
    QS_CHECK(QS_REAL_IS_DOUBLE || unforced > 0);
  }
}

static void test_vp_substeps_near_obstacle(void)
{
  double clearance;
  uint32_t seen = run_at_obstacle(8, 0.5, 0.05, 400, &clearance);
  QS_CHECK(seen & QS_FLAG_VP_SUBSTEPPED);
  QS_CHECK(!(seen & QS_FLAG_FAULT));
  QS_CHECK(clearance > 0.0);
  printf("  VP at obstacle, 8 sub-steps: min clearance %.4g m, flags 0x%x\n", clearance, seen);
  /* One sub-step only and long steps: the displacement has to be limited. */
  seen = run_at_obstacle(1, 0.5, 0.2, 200, &clearance);
  QS_CHECK(seen & QS_FLAG_VP_STEP_LIMITED);
  QS_CHECK(!(seen & QS_FLAG_VP_SUBSTEPPED));
  QS_CHECK(clearance > 0.0);
  printf("  VP at obstacle, 1 sub-step:  min clearance %.4g m, flags 0x%x\n", clearance, seen);
  /* A tiny fraction and the maximum of sub-steps: both flags. */
  seen = run_at_obstacle(QS_VP_MAX_SUBSTEPS, 0.05, 0.2, 200, &clearance);
  QS_CHECK((seen & QS_FLAG_VP_SUBSTEPPED) && (seen & QS_FLAG_VP_STEP_LIMITED));
  QS_CHECK(clearance > 0.0);
}

/* The sub-step count is the smallest n with ||Delta(dt)||/n <= fraction * D. */
/* docs/firmware.md item 5: the smallest n in [1, vp_max_substeps] with ||Delta(dt)|| / n <=
 * vp_step_fraction D, from qs_vp at the state of s (VP at the origin, obstacle 0 the nearest
 * with clearance D = 1.5 m). */
static int expected_substeps(const qs_onboard_config_t* c, const qs_onboard_t* s, qs_real dt)
{
  qs_real qbdd[3], pdot[3], pddot[3], pdddot[3], grad[3], phi, d[3], nd, allowed;
  int n;
  int i;
  filter_accel(c, ZERO3, s->qbar, s->qbar_dot, qbdd);
  call_vp(c, s->p, s->qbar, s->qbar_dot, qbdd, pdot, pddot, pdddot, grad, &phi);
  for (i = 0; i < 3; ++i) {
    d[i] = (pdot[i] * dt + (pddot[i] * (dt * dt)) / QS_R(2)) + (pdddot[i] * (dt * dt * dt)) / QS_R(6);
  }
  nd = (qs_real)sqrt((double)((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2]));
  allowed = c->vp_step_fraction * (QS_R(2.0) - QS_R(0.5));
  for (n = 1; n < c->vp_max_substeps; ++n) {
    if (nd / (qs_real)n <= allowed) {
      break;
    }
  }
  return n;
}

static void test_vp_substep_count(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  int n_expect;
  const qs_real dt = QS_R(0.1);
  c.obstacles[0].position[0] = QS_R(2.0);
  c.obstacles[0].position[1] = 0;
  c.obstacles[0].position[2] = 0;
  c.obstacles[0].r_in = QS_R(0.5);
  c.obstacles[0].r_out = QS_R(1.0);
  c.vp_max_substeps = QS_VP_MAX_SUBSTEPS;
  QS_CHECK(init_default(&s, &c) == QS_OK);
  /* Filter already moving: qbar = 0.2 (2 m/s), no command (q = 0). */
  s.qbar[0] = QS_R(0.2);
  n_expect = expected_substeps(&c, &s, dt);
  QS_CHECK(n_expect == 1); /* 0.2 m vs allowed 0.75 m */
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(!(out.flags & QS_FLAG_VP_SUBSTEPPED));
  QS_CHECK(s.filter_h == dt);
  /* 20 m/s: ||Delta(dt)|| ~ 2 m -> 3 sub-steps of dt / 3 (the filter's step length). */
  QS_CHECK(init_default(&s, &c) == QS_OK);
  s.qbar[0] = QS_R(2.0);
  n_expect = expected_substeps(&c, &s, dt);
  QS_CHECK(n_expect == 3);
  QS_CHECK(qs_onboard_step(&s, ZERO3, ZERO3, I3, dt, &out) == QS_OK);
  QS_CHECK(out.flags & QS_FLAG_VP_SUBSTEPPED);
  QS_CHECK(s.filter_h == dt / (qs_real)n_expect);
  QS_CHECK(dist_to(s.p, &c.obstacles[0]) > (double)c.obstacles[0].r_in);
}

/* ---- closed loop --------------------------------------------------------------------------- */

/* Quadrotor (1)-(2) integrated in double (Rodrigues for R) under the runtime's commands:
 * the UAV follows the VP, which moves at eta q. */
static void test_closed_loop_tracks_vp(void)
{
  qs_onboard_config_t c = default_cfg();
  qs_onboard_t s;
  qs_onboard_output_t out;
  const qs_real q[3] = {QS_R(0.01), QS_R(-0.005), QS_R(0.002)};
  double x[3] = {0.2, -0.1, 0.1};
  double v[3] = {0, 0, 0};
  double R[9];
  const double dt = 0.002;
  double max_ve = 0.0;
  int n;
  int i;
  c.obstacles[0].gain = 0;
  {
    qs_real Rr[9];
    rot_x(0.05, Rr);
    for (i = 0; i < 9; ++i) {
      R[i] = (double)Rr[i];
    }
  }
  {
    qs_real Rr[9];
    for (i = 0; i < 9; ++i) {
      Rr[i] = (qs_real)R[i];
    }
    QS_CHECK(qs_onboard_init(&s, &c, ZERO3, ZERO3, Rr) == QS_OK);
  }
  QS_CHECK(qs_onboard_on_command(&s, q, 1u, 0) == QS_OK);
  for (n = 0; n < 5000; ++n) { /* 10 s */
    qs_real xr[3], vr[3], Rr[9];
    double w[3], lam, th, k[3], K[9], RK[9];
    int a, b;
    for (i = 0; i < 3; ++i) {
      xr[i] = (qs_real)x[i];
      vr[i] = (qs_real)v[i];
    }
    for (i = 0; i < 9; ++i) {
      Rr[i] = (qs_real)R[i];
    }
    if (!QS_CHECK(qs_onboard_step(&s, xr, vr, Rr, (qs_real)dt, &out) == QS_OK)) {
      break;
    }
    if ((n % 50) == 0) {
      QS_CHECK(qs_onboard_on_command(&s, q, (uint64_t)n + 10u, s.time) == QS_OK);
    }
    if (n > 2500) {
      const double ve = sqrt((double)(out.v_e[0] * out.v_e[0] + out.v_e[1] * out.v_e[1] +
                                      out.v_e[2] * out.v_e[2]));
      if (ve > max_ve) {
        max_ve = ve;
      }
    }
    lam = (double)out.lam;
    for (i = 0; i < 3; ++i) {
      w[i] = (double)out.w[i];
    }
    /* m xddot = -lam R e3 + m g e3 */
    for (i = 0; i < 3; ++i) {
      const double acc = -lam * R[6 + i] / (double)c.m + (i == 2 ? (double)c.g : 0.0);
      x[i] += v[i] * dt;
      v[i] += acc * dt;
    }
    /* R <- R expm(S(w) dt) */
    th = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) * dt;
    for (i = 0; i < 9; ++i) {
      K[i] = 0.0;
    }
    if (th > 0.0) {
      for (i = 0; i < 3; ++i) {
        k[i] = w[i] * dt / th;
      }
      /* column-major S(k): S = [[0,-k2,k1],[k2,0,-k0],[-k1,k0,0]] */
      K[1] = k[2];
      K[2] = -k[1];
      K[3] = -k[2];
      K[5] = k[0];
      K[6] = k[1];
      K[7] = -k[0];
    }
    {
      double E[9], K2[9];
      for (a = 0; a < 3; ++a) {
        for (b = 0; b < 3; ++b) {
          K2[a + 3 * b] = K[a + 0] * K[0 + 3 * b] + K[a + 3] * K[1 + 3 * b] + K[a + 6] * K[2 + 3 * b];
        }
      }
      for (i = 0; i < 9; ++i) {
        E[i] = ((i % 4) == 0 ? 1.0 : 0.0) + sin(th) * K[i] + (1.0 - cos(th)) * K2[i];
      }
      for (a = 0; a < 3; ++a) {
        for (b = 0; b < 3; ++b) {
          RK[a + 3 * b] = R[a + 0] * E[0 + 3 * b] + R[a + 3] * E[1 + 3 * b] + R[a + 6] * E[2 + 3 * b];
        }
      }
      memcpy(R, RK, sizeof R);
    }
  }
  {
    /* After 10 s the VP moved at eta q (0.1, -0.05, 0.02) m/s and the UAV is on it. */
    double e = 0.0;
    double pv = 0.0;
    for (i = 0; i < 3; ++i) {
      e += (x[i] - (double)s.p[i]) * (x[i] - (double)s.p[i]);
      pv += ((double)out.pdot[i] - (double)c.eta * (double)q[i]) *
            ((double)out.pdot[i] - (double)c.eta * (double)q[i]);
    }
    printf("  closed loop 10 s: |x - p| = %.3g m, |pdot - eta q| = %.3g m/s, max |v_e| (t > 5 s) = %.3g N\n",
           sqrt(e), sqrt(pv), max_ve);
    QS_CHECK(sqrt(e) < 0.02);
    QS_CHECK(sqrt(pv) < 1e-3);
    QS_CHECK_NEAR(s.p[0], 0.1 * 10.0, 0.1);
    QS_CHECK(max_ve < 0.05);
    QS_CHECK(s.faults == 0u);
  }
}

void qs_suite_onboard(void)
{
  QS_RUN(test_init_level_hover);
  QS_RUN(test_init_at_rest_leaves_the_filter_at_rest);
  QS_RUN(test_init_tilted_moving_near_obstacle);
  QS_RUN(test_vp_pieces_equal_qs_vp_bitwise);
  QS_RUN(test_init_clamps_lambda);
  QS_RUN(test_init_every_config_check);
  QS_RUN(test_config_finiteness_of_every_field);
  QS_RUN(test_on_command_finiteness_of_every_value);
  QS_RUN(test_on_command_limits_the_norm);
  QS_RUN(test_vp_exactly_on_r_in);
  QS_RUN(test_init_gain_refusal_names_condition);
  QS_RUN(test_init_input_errors);
  QS_RUN(test_on_command_ordering);
  QS_RUN(test_mailbox_busy_keeps_previous_command);
  QS_RUN(test_link_timeout_ramp_and_clearing);
  QS_RUN(test_command_stamped_ahead_still_times_out);
  QS_RUN(test_mailbox_under_a_writer_thread);
  QS_RUN(test_clock_48h_link_timeout);
  QS_RUN(test_fault_paths);
  QS_RUN(test_input_finiteness_as_a_sum);
  QS_RUN(test_numeric_fault);
  QS_RUN(test_null_arguments);
  QS_RUN(test_step_after_failed_init);
  QS_RUN(test_lambda_floor_and_thrust_ceiling);
  QS_RUN(test_rate_limits_and_heading);
  QS_RUN(test_step_composition_without_obstacles);
  QS_RUN(test_filter_transition_cache);
  QS_RUN(test_set_period);
  QS_RUN(test_vp_substeps_near_obstacle);
  QS_RUN(test_vp_rounding_never_reaches_r_in);
  QS_RUN(test_vp_band_moves_are_provisional);
  QS_RUN(test_vp_band_moves_four_obstacles);
  QS_RUN(test_vp_substep_count);
  QS_RUN(test_closed_loop_tracks_vp);
}
