/*
 * bench_main.c -- instruction counts per call of the runtime and generated functions on
 * the emulated Cortex-M4F (QEMU mps2-an386), driven by the recorded PIL stream.
 *
 * The stream pil/vectors.c is replayed as in pil/pil_main.c, but each call is bracketed by
 * two calls of bench_mark() (bench/bench_mark.c) and its label is printed afterwards:
 *
 *     <inputs prepared>  bench_mark();  f(args);  bench_mark();   puts("M <label>")
 *
 * bench/qs_icount.c counts the executed instructions and records the count at each
 * bench_mark(); tools/bench_report.py pairs the marks with the labels and subtracts the
 * count of an empty bracket (bench_mark(); bench_mark();), so a figure is the instructions
 * of the call itself: argument set-up, the BL, the callee and everything it calls, the
 * return.  The bench first measures the empty bracket and a known 10-instruction call
 * (a self-test of the counting).
 *
 * Labels: the function name, and for qs_onboard_step a path suffix (":nominal" with the VP
 * outside every obstacle's influence (phi = 0: no per-obstacle terms are evaluated),
 * ":near_obstacle" inside one obstacle's r_out (phi > 0), ":near_two_obstacles" inside two,
 * ":rounding_guard" for a step that leaves item 5's provisional move pending (or refuses
 * one: the stream's scenario with vp_step_fraction = 1 - 1e-5), all of the default
 * configuration (vp_max_substeps = 1), and ":substepped" for every step of the opt-in
 * sub-stepping configuration (vp_max_substeps = 8), split or not,
 * ":fault" for the safe-command path; after the stream, synthetic steps of
 * bench_overlapping: ":three_obstacles" and ":four_obstacles" (3 or 4 active, the VP step
 * limited, not split: vp_max_substeps = 1), ":near_obstacle_guard",
 * ":near_two_obstacles_guard" and ":four_obstacles_guard" (1, 2 or 4 active, the step taking
 * item 5's rounding guard near r_in: a provisional move, checked by the next step's
 * evaluation), ":four_obstacles_refused" (4 active, a step refusing the last step's
 * provisional move: its evaluation at the move's end ran in full and was not finite) and
 * ":four_obstacles_substepped" (the synthetic worst case: 16 sub-steps); and for
 * qs_master_on_feedback ":projected" when the PSPM constraint was active.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "pil_events.h"
#include "qs_controller_f32.h"
#include "qs_dmin_f32.h"
#include "qs_filter_step_f32.h"
#include "qs_gain_margins_f32.h"
#include "qs_haptic_f32.h"
#include "qs_master_f32.h"
#include "qs_pspm_f32.h"
#include "qs_runtime.h"
#include "qs_vp_f32.h"
#include "vectors.h"

void bench_mark(void);
void bench_known10(void);

#define BRACKET(call) \
  do {                \
    bench_mark();     \
    call;             \
    bench_mark();     \
  } while (0)

static void label(const char* name, const char* suffix) {
  fputs("M ", stdout);
  fputs(name, stdout);
  if (suffix) fputs(suffix, stdout);
  fputc('\n', stdout);
}

/* ||p - p_o||^2 (the labels' distance, not the runtime's). */
static qs_real distance2(const qs_obstacle_t* ob, const qs_real p[3]) {
  qs_real d2 = 0;
  for (int i = 0; i < 3; i++) d2 += (p[i] - ob->position[i]) * (p[i] - ob->position[i]);
  return d2;
}

/* Obstacles (gain > 0) whose influence region ||p - p_o|| < r_out contains p (compared
 * squared: a label only, not the runtime's test). */
static int influencing(const qs_onboard_config_t* c, const qs_real p[3]) {
  int count = 0;
  for (int j = 0; j < QS_MAX_OBSTACLES; j++) {
    const qs_obstacle_t* ob = &c->obstacles[j];
    if (ob->gain > (qs_real)0 && distance2(ob, p) < ob->r_out * ob->r_out) count++;
  }
  return count;
}

static qs_onboard_t onboard;
static qs_master_t master;

static void reals_from(const uint32_t* w, qs_real* v, int n) {
  for (int i = 0; i < n; i++) v[i] = (qs_real)pil_f(w[i]);
}

static volatile int sink;

static void call_generated(int g, const uint32_t* p) {
  static float in[PIL_GEN_MAX_WORDS], out[PIL_GEN_MAX_WORDS];
  const float* arg[PIL_GEN_MAX_ARGS];
  float* res[PIL_GEN_MAX_ARGS];
  casadi_int* iw = pil_gen_iw;
  float* w = pil_gen_w;
  int k = 0, m = 0, rc = 0;
  for (int i = 0; i < (int)pil_gen[g].n_in(); i++) {
    arg[i] = in + k;
    k += pil_gen_numel(g, 0, i);
  }
  for (int i = 0; i < k; i++) in[i] = pil_f(p[i]);
  for (int i = 0; i < (int)pil_gen[g].n_out(); i++) {
    res[i] = out + m;
    m += pil_gen_numel(g, 1, i);
  }
  switch (g) { /* direct calls (BL), as the runtime makes them */
    case PIL_GEN_CONTROLLER: BRACKET(rc = qs_controller_f32(arg, res, iw, w, 0)); break;
    case PIL_GEN_VP: BRACKET(rc = qs_vp_f32(arg, res, iw, w, 0)); break;
    case PIL_GEN_FILTER_STEP: BRACKET(rc = qs_filter_step_f32(arg, res, iw, w, 0)); break;
    case PIL_GEN_HAPTIC: BRACKET(rc = qs_haptic_f32(arg, res, iw, w, 0)); break;
    case PIL_GEN_MASTER: BRACKET(rc = qs_master_f32(arg, res, iw, w, 0)); break;
    case PIL_GEN_DMIN: BRACKET(rc = qs_dmin_f32(arg, res, iw, w, 0)); break;
    case PIL_GEN_PSPM: BRACKET(rc = qs_pspm_f32(arg, res, iw, w, 0)); break;
    case PIL_GEN_GAIN_MARGINS: BRACKET(rc = qs_gain_margins_f32(arg, res, iw, w, 0)); break;
    default: return;
  }
  sink = rc;
  label(pil_gen[g].name, 0);
}

/* Whether step item 5 takes its rounding guard (qs_vp_move: a provisional move) from p: the
 * runtime's test vp_check_slope * D > vp_check_offset failing, with D the least clearance
 * ||p - p_o|| - r_in over the used slots (a label only): 0 if not, 1 if it does, 2 if it does
 * with D <= 2B (B = 2 QS_VP_ROUNDING_UNIT D + vp_check_offset: a move there is not cut but
 * checked for its clearance, qs_keeps_clearance). */
static int takes_rounding_guard(const qs_onboard_t* s, const qs_real p[3]) {
  qs_real least = 0;
  int any = 0;
  for (int j = 0; j < QS_MAX_OBSTACLES; j++) {
    const qs_obstacle_t* ob = &s->cfg.obstacles[j];
    const qs_real gap = sqrtf(distance2(ob, p)) - ob->r_in;
    if (ob->gain > (qs_real)0 && (!any || gap < least)) {
      least = gap;
      any = 1;
    }
  }
  if (!any || s->vp_check_slope * least > s->vp_check_offset) return 0;
  {
    /* 16 FLT_EPSILON: QS_VP_ROUNDING_UNIT of the float build (src/qs_runtime_internal.h) */
    const qs_real unit = (qs_real)16 * (qs_real)1.1920929e-7f;
    const qs_real bound = ((qs_real)2 * unit) * least + s->vp_check_offset;
    return (least - (qs_real)2 * bound > (qs_real)0) ? 1 : 2;
  }
}

/* Steps the recorded stream does not reach: n_active (3 or 4) overlapping influence
 * regions, the VP a few cm from every r_in, a command pushing towards one obstacle, and
 * vp_max_substeps = max_substeps (1: the VP step is limited, never split; QS_VP_MAX_SUBSTEPS:
 * the synthetic worst case).  vp_step_fraction is step_fraction where that is > 0 (0.99999 puts
 * the whole influence region inside the band where every move takes item 5's rounding guard),
 * else the default 0.25; the heading is held (QS_HEADING_HOLD, the dearer law).  The rest of
 * the configuration is the stream's last accepted one; origin_x shifts the VP and the
 * obstacles along x (far from the origin the rounding bound B grows with ulp(p)).  Labels:
 * name for the steps that were not split, name_substepped for those that were, name_guard
 * for those that took the rounding guard (and were not split), name_inner for those that
 * took it within 2B of r_in (moves checked for their clearance), name_refused (name_guard if
 * NULL: every step has a path label) for those that refused the last step's provisional
 * move: with name_refused, each step after a provisional move runs with obstacle 0's gain at QS_REAL_MAX in the packed table, so that the evaluation at
 * the move's end runs in full and overflows (not finite), and the gain is restored after it
 * (the refusing step does not evaluate the VP again: it reuses the evaluation at the move's
 * start). */
static void bench_overlapping(const qs_onboard_config_t* base, int n_active, int max_substeps,
                              qs_real step_fraction, qs_real origin_x, const char* name,
                              const char* name_substepped, const char* name_guard,
                              const char* name_inner, const char* name_refused, int steps)
{
  static qs_onboard_t s;
  qs_onboard_config_t c = *base;
  const qs_real P[3] = {origin_x, 0, (qs_real)-1.0};
  const qs_real dir[4][3] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}};
  qs_real R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  const qs_real zero[3] = {0, 0, 0};
  const qs_real q[3] = {(qs_real)0.1, (qs_real)0.02, 0};
  qs_onboard_output_t out;
  qs_status st;
  for (int j = 0; j < 4; j++) {
    const qs_real dist = (qs_real)0.6 + (qs_real)0.02 * (qs_real)j;
    for (int i = 0; i < 3; i++) c.obstacles[j].position[i] = P[i] + dist * dir[j][i];
    c.obstacles[j].r_in = (qs_real)0.55;
    c.obstacles[j].r_out = (qs_real)2.0;
    c.obstacles[j].gain = (j < n_active) ? (qs_real)1.0 : (qs_real)0.0;
  }
  c.vp_max_substeps = max_substeps;
  c.vp_step_fraction = (step_fraction > (qs_real)0) ? step_fraction : (qs_real)0.25;
  c.heading_mode = QS_HEADING_HOLD; /* the dearer heading law, whatever the stream's last */
  if (qs_onboard_init(&s, &c, P, zero, R) != QS_OK) {
    fputs("error: an overlapping-obstacle bench configuration was refused\n", stdout);
    return;
  }
  (void)qs_onboard_on_command(&s, q, 1u, 0);
  (void)qs_onboard_set_period(&s, (qs_real)0.005); /* a fixed-rate loop (the steps' dt) */
  for (int k = 0; k < steps; k++) {
    /* a fresh command before every step, as from a link at the control rate: the step
       reads it from the mailbox (the dearer path of item 1) */
    (void)qs_onboard_on_command(&s, q, 2u + (uint64_t)k, s.time);
    const int guard = takes_rounding_guard(&s, s.p);
    const qs_real gain = s.obstacle_table[5];
    const int poison = name_refused && s.vp_pending;
    if (poison) s.obstacle_table[5] = (qs_real)3.40282347e38f; /* FLT_MAX */
    BRACKET(st = qs_onboard_step(&s, P, zero, R, (qs_real)0.005, &out));
    s.obstacle_table[5] = gain;
    sink = st;
    label("qs_onboard_step", (out.flags & QS_FLAG_FAULT)              ? ":fault"
                             : (out.flags & QS_FLAG_VP_MOVE_REFUSED)
                                 ? (name_refused ? name_refused : name_guard)
                             : (out.flags & QS_FLAG_VP_SUBSTEPPED)    ? name_substepped
                             : (guard == 2)                           ? name_inner
                             : guard                                  ? name_guard
                                                                      : name);
  }
}

int main(void) {
  static char obuf[4096];
  setvbuf(stdout, obuf, _IOFBF, sizeof obuf);
  const char* too_big = pil_gen_check_capacity();
  if (too_big) {
    printf("error: %s exceeds the buffers of pil_events.h (PIL_GEN_MAX_*)\n", too_big);
    return 2;
  }

  for (int i = 0; i < 16; i++) {
    BRACKET((void)0);
    label("_empty", 0);
  }
  for (int i = 0; i < 16; i++) {
    BRACKET(bench_known10());
    label("_known10", 0);
  }

  const uint32_t* v = pil_vectors;
  const uint32_t* end = pil_vectors + pil_vectors_words;
  qs_onboard_config_t cfg;
  qs_onboard_config_t accepted_cfg;
  int have_accepted = 0;
  qs_master_config_t mcfg;
  while (v < end) {
    uint32_t kind = v[0], n = v[1];
    const uint32_t* p = v + 2;
    int want = pil_event_words(kind);
    if (want < 0 || (uint32_t)want != n) {
      printf("error: vectors out of date (event kind %lu); run make -C firmware_c pil-record\n",
             (unsigned long)kind);
      return 2;
    }
    qs_status st = 0;
    switch (kind) {
      case PIL_EV_INIT_ONBOARD: {
        qs_real x0[3], xdot0[3], R0[9];
        pil_onboard_cfg_from_words(p, &cfg);
        reals_from(p + PIL_ONBOARD_CFG_WORDS, x0, 3);
        reals_from(p + PIL_ONBOARD_CFG_WORDS + 3, xdot0, 3);
        reals_from(p + PIL_ONBOARD_CFG_WORDS + 6, R0, 9);
        BRACKET(st = qs_onboard_init(&onboard, &cfg, x0, xdot0, R0));
        label("qs_onboard_init", st == QS_OK ? 0 : ":refused");
        if (st == QS_OK) {
          accepted_cfg = cfg;
          have_accepted = 1;
        }
        break;
      }
      case PIL_EV_INIT_MASTER: {
        pil_master_cfg_from_words(p, &mcfg);
        BRACKET(st = qs_master_init(&master, &mcfg));
        label("qs_master_init", st == QS_OK ? 0 : ":refused");
        break;
      }
      case PIL_EV_ONBOARD_STEP: {
        qs_real x[3], xdot[3], R[9], dt;
        qs_onboard_output_t out;
        reals_from(p, x, 3);
        reals_from(p + 3, xdot, 3);
        reals_from(p + 6, R, 9);
        dt = (qs_real)pil_f(p[15]);
        BRACKET(st = qs_onboard_step(&onboard, x, xdot, R, dt, &out));
        /* the opt-in sub-stepping configuration's steps, split or not, apart from the
           default configuration's (vp_max_substeps = 1) */
        label("qs_onboard_step", (out.flags & QS_FLAG_FAULT)        ? ":fault"
                                 : (onboard.cfg.vp_max_substeps > 1) ? ":substepped"
                                 : (onboard.vp_pending || (out.flags & QS_FLAG_VP_MOVE_REFUSED))
                                     ? ":rounding_guard"
                                 : !(out.phi > (qs_real)0)                ? ":nominal"
                                 : (influencing(&onboard.cfg, out.p) > 1) ? ":near_two_obstacles"
                                                                          : ":near_obstacle");
        break;
      }
      case PIL_EV_ON_COMMAND: {
        qs_real q[3];
        reals_from(p, q, 3);
        uint64_t seq = (uint64_t)p[3] | ((uint64_t)p[4] << 32);
        qs_real t = (qs_real)pil_f(p[5]);
        BRACKET(st = qs_onboard_on_command(&onboard, q, seq, t));
        label("qs_onboard_on_command", st == QS_OK ? 0 : ":rejected");
        break;
      }
      case PIL_EV_SET_YAW_RATE: {
        qs_real w3 = (qs_real)pil_f(p[0]);
        BRACKET(st = qs_onboard_set_yaw_rate(&onboard, w3));
        label("qs_onboard_set_yaw_rate", 0);
        break;
      }
      case PIL_EV_MASTER_STEP: {
        qs_real q[3], qdot[3], tau[3];
        reals_from(p, q, 3);
        reals_from(p + 3, qdot, 3);
        qs_real dt = (qs_real)pil_f(p[6]);
        BRACKET(st = qs_master_step(&master, q, qdot, dt, tau));
        label("qs_master_step", st == QS_OK ? 0 : ":rejected");
        break;
      }
      case PIL_EV_MASTER_FEEDBACK: {
        qs_real y[3];
        reals_from(p, y, 3);
        qs_real t = (qs_real)pil_f(p[3]);
        BRACKET(st = qs_master_on_feedback(&master, y, t));
        label("qs_master_on_feedback", st != QS_OK                                  ? ":rejected"
                                       : (master.flags & QS_FLAG_PSPM_PROJECTED) ? ":projected"
                                                                                 : 0);
        break;
      }
      default:
        call_generated((int)(kind - PIL_EV_CALL), p);
        break;
    }
    sink = st;
    v = p + n;
  }
  if (have_accepted) {
    /* vp_max_substeps = 1 never splits (name_substepped = name); the worst-case run
     * labels a step it did not split apart from the step-limited run's. */
    /* The rounding guard: vp_step_fraction so close to 1 that the whole influence region
     * is within the guard's band, so every step takes it (a step that does not would be
     * labelled ":guard_run_unguarded", a row the bench is not meant to have). */
    bench_overlapping(&accepted_cfg, 1, 1, (qs_real)0.99999, 0, ":guard_run_unguarded",
                      ":guard_run_unguarded", ":near_obstacle_guard", ":near_obstacle_guard",
                      NULL, 40);
    bench_overlapping(&accepted_cfg, 2, 1, (qs_real)0.99999, 0, ":guard_run_unguarded",
                      ":guard_run_unguarded", ":near_two_obstacles_guard",
                      ":near_two_obstacles_guard", NULL, 40);
    bench_overlapping(&accepted_cfg, 3, 1, 0, 0, ":three_obstacles", ":three_obstacles",
                      ":three_obstacles_guard", ":three_obstacles_guard", NULL, 40);
    bench_overlapping(&accepted_cfg, 4, 1, 0, 0, ":four_obstacles", ":four_obstacles",
                      ":four_obstacles_guard", ":four_obstacles_guard", NULL, 40);
    bench_overlapping(&accepted_cfg, 4, 1, (qs_real)0.99999, 0, ":guard_run_unguarded",
                      ":guard_run_unguarded", ":four_obstacles_guard", ":four_obstacles_guard",
                      NULL, 40);
    /* Every other step refuses the last one's provisional move (the one between moves
     * again, from the move's start). */
    bench_overlapping(&accepted_cfg, 4, 1, (qs_real)0.99999, 0, ":guard_run_unguarded",
                      ":guard_run_unguarded", ":four_obstacles_guard", ":four_obstacles_guard",
                      ":four_obstacles_refused", 40);
    /* 5 km from the origin (B about 1.4 cm in float), pushed until within 2B of r_in. */
    bench_overlapping(&accepted_cfg, 4, 1, (qs_real)0.99999, (qs_real)5000.0,
                      ":guard_run_unguarded", ":guard_run_unguarded", ":four_obstacles_guard",
                      ":four_obstacles_guard_within_2b", NULL, 200);
    bench_overlapping(&accepted_cfg, 4, QS_VP_MAX_SUBSTEPS, 0, 0, ":four_obstacles_unsplit",
                      ":four_obstacles_substepped", ":four_obstacles_substepped_guard",
                      ":four_obstacles_substepped_guard", NULL, 40);
  }
  fputs("END\n", stdout);
  fflush(stdout);
  return 0;
}
