/*
 * record.c -- records the PIL input stream from deterministic closed-loop runs of the float
 * runtime on the host, and writes it to pil/vectors.c and pil/vectors.h.
 *
 *   make -C firmware_c pil-record      (builds this program and runs it:  record OUT_DIR)
 *
 * Everything is deterministic: the plant is integrated in double with RK4 (no libm call
 * other than sqrt, correctly rounded), the network jitter and loss come from a fixed-seed
 * integer LCG, and the runtime is the float build with the portable math, so the same host
 * toolchain regenerates the same file byte for byte.
 *
 * Closed loop, per scenario (one shared clock):
 *   plant     m xddot = -lambda R e3 + m g e3 + f_gust(t),  R_dot = R S(w),  RK4 at 1 ms,
 *             R re-orthonormalised (Gram-Schmidt) after every RK4 step; lambda and w are the
 *             onboard output, held over the control period (zero-order hold);
 *   onboard   qs_onboard_step at 100 Hz on the plant state (rounded to float, plus a small
 *             deterministic measurement noise), qs_onboard_on_command on packet arrival;
 *   master    qs_master_step at 200 Hz on a simulated 3-DOF device (mass, damping) held by
 *             a spring-damper "human" that tracks a scripted hand trajectory, so the
 *             device feels tau of (19); qs_master_on_feedback on packet arrival;
 *   link      q(k) master -> UAV and y(k) UAV -> master at 50 Hz each, with sequence
 *             numbers, base delay + jitter (reordering), random loss, duplicates and
 *             scripted outages.
 * Every runtime call is recorded as an event with its inputs; every 10th control period
 * the arguments of the generated qs_*_f32 functions (qs_gain_margins_f32: at each init)
 * are recorded as direct-call events as well, built from the runtime state as the runtime
 * builds them; a final set of direct calls probes the edges of their domains (inside r_in,
 * lambda = 0, dt = 0, non-finite inputs: inf and NaN results).
 * QS_RECORD_TRACE=1 in the environment prints a trace line per 5 control periods (stderr).
 *
 * The scenarios are chosen so that the stream covers: the VP near an obstacle's r_in
 * (a soft obstacle the operator pushes against: with opt-in sub-steps, with item 5's limit
 * of the default vp_max_substeps = 1, and with vp_step_fraction = 1 - 1e-5, where every
 * move is a provisional move of the rounding guard), the PSPM constraint active, the thrust at
 * its floor (an updraft gust, then a fast descent), faults (NaN and non-orthonormal
 * measurements, a non-positive dt, non-finite packets), link timeout and stale packets,
 * and configurations the runtime must refuse.  The counts of each category are printed
 * and written into vectors.c; recording fails if a category is empty.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "pil_events.h"
#include "qs_runtime.h"

/* ---- the recorded stream -------------------------------------------------------------- */

static uint32_t* vec;
static size_t vec_len, vec_cap;
static uint32_t n_events, n_inputs;
static uint32_t counts[PIL_CAT_COUNT];
static uint32_t n_kind[PIL_EV_CALL + PIL_GEN_COUNT];

static void push_word(uint32_t w) {
  if (vec_len == vec_cap) {
    vec_cap = vec_cap ? 2 * vec_cap : 65536;
    vec = realloc(vec, vec_cap * sizeof *vec);
    if (!vec) {
      fprintf(stderr, "record: out of memory\n");
      exit(2);
    }
  }
  vec[vec_len++] = w;
}

static void emit(uint32_t kind, const uint32_t* payload, int n) {
  if (pil_event_words(kind) != n) {
    fprintf(stderr, "record: internal error: event %u has %d words\n", (unsigned)kind, n);
    exit(2);
  }
  push_word(kind);
  push_word((uint32_t)n);
  for (int i = 0; i < n; i++) push_word(payload[i]);
  n_events++;
  if (kind != PIL_EV_INIT_ONBOARD && kind != PIL_EV_INIT_MASTER) n_inputs++;
  n_kind[kind]++;
}

typedef struct {
  uint32_t w[128];
  int n;
} wbuf;
static void wr(wbuf* b, qs_real v) { b->w[b->n++] = pil_u((float)v); }
static void wrv(wbuf* b, const qs_real* v, int n) {
  for (int i = 0; i < n; i++) wr(b, v[i]);
}
static void wrf(wbuf* b, float v) { b->w[b->n++] = pil_u(v); }
static void wrfv(wbuf* b, const float* v, int n) {
  for (int i = 0; i < n; i++) wrf(b, v[i]);
}

/* ---- deterministic pseudo-random numbers ------------------------------------------------ */

static uint64_t rng_state = 0x9E3779B97F4A7C15ull;
static double urand(void) { /* [0, 1) with 53 bits, from a 64-bit LCG (Knuth MMIX) */
  rng_state = rng_state * 6364136223846793005ull + 1442695040888963407ull;
  return (double)(rng_state >> 11) * (1.0 / 9007199254740992.0);
}

/* ---- wrapped runtime calls (recorded) ---------------------------------------------------- */

static qs_onboard_t onboard;
static qs_onboard_config_t onboard_cfg;
static qs_master_t master;
static qs_master_config_t master_cfg;

static qs_real gains7[7];
static void gains_of(const qs_onboard_config_t* c) {
  gains7[0] = c->m;
  gains7[1] = c->g;
  gains7[2] = c->b;
  gains7[3] = c->k;
  gains7[4] = c->gamma;
  gains7[5] = c->alpha;
  gains7[6] = c->eps;
}

static void obstacles_of(const qs_onboard_config_t* c, qs_real obs[24]) {
  for (int j = 0; j < QS_MAX_OBSTACLES; j++) {
    const qs_obstacle_t* o = &c->obstacles[j];
    obs[6 * j + 0] = o->position[0];
    obs[6 * j + 1] = o->position[1];
    obs[6 * j + 2] = o->position[2];
    obs[6 * j + 3] = o->r_in;
    obs[6 * j + 4] = o->r_out;
    obs[6 * j + 5] = o->gain;
  }
}

static void rec_call(int g, const wbuf* b) { emit((uint32_t)(PIL_EV_CALL + g), b->w, b->n); }

static void rec_gain_margins(const qs_onboard_config_t* c) {
  wbuf b = {{0}, 0};
  gains_of(c);
  wrv(&b, gains7, 7);
  wr(&b, c->eta);
  wr(&b, c->bp);
  wr(&b, c->epsbar);
  rec_call(PIL_GEN_GAIN_MARGINS, &b);
}

static qs_status rec_onboard_init(const qs_onboard_config_t* c, const qs_real x0[3],
                                  const qs_real xdot0[3], const qs_real R0[9]) {
  uint32_t w[PIL_INIT_ONBOARD_WORDS];
  pil_onboard_cfg_to_words(c, w);
  for (int i = 0; i < 3; i++) w[PIL_ONBOARD_CFG_WORDS + i] = pil_u((float)x0[i]);
  for (int i = 0; i < 3; i++) w[PIL_ONBOARD_CFG_WORDS + 3 + i] = pil_u((float)xdot0[i]);
  for (int i = 0; i < 9; i++) w[PIL_ONBOARD_CFG_WORDS + 6 + i] = pil_u((float)R0[i]);
  emit(PIL_EV_INIT_ONBOARD, w, PIL_INIT_ONBOARD_WORDS);
  rec_gain_margins(c);
  qs_status st = qs_onboard_init(&onboard, c, x0, xdot0, R0);
  if (st == QS_OK) onboard_cfg = *c;
  return st;
}

static qs_status rec_master_init(const qs_master_config_t* c) {
  uint32_t w[PIL_MASTER_CFG_WORDS];
  pil_master_cfg_to_words(c, w);
  emit(PIL_EV_INIT_MASTER, w, PIL_MASTER_CFG_WORDS);
  qs_status st = qs_master_init(&master, c);
  if (st == QS_OK) master_cfg = *c;
  return st;
}

/* Direct-call arguments of qs_vp, qs_controller, qs_filter_step and qs_haptic, built from the
 * onboard state before a step as qs_onboard_step builds them (docs/firmware.md items 2-5). */
static void rec_onboard_direct_calls(const float x[3], const float xdot[3], const float R[9],
                                     float dt, const qs_onboard_output_t* out) {
  const qs_onboard_t* s = &onboard;
  const qs_onboard_config_t* c = &onboard_cfg;
  float qbar_ddot[3], obs[24], pdot[3], pddot[3], pdddot[3], grad[3];
  float kp = (float)(c->bp * c->bp);
  for (int i = 0; i < 3; i++)
    qbar_ddot[i] = kp * ((float)s->q_used[i] - (float)s->qbar[i]) -
                   2.0f * (float)c->bp * (float)s->qbar_dot[i];
  qs_real obsr[24];
  obstacles_of(c, obsr);
  for (int i = 0; i < 24; i++) obs[i] = (float)obsr[i];
  float eta = (float)c->eta;
  {
    wbuf b = {{0}, 0};
    wrv(&b, s->p, 3);
    wrv(&b, s->qbar, 3);
    wrv(&b, s->qbar_dot, 3);
    wrfv(&b, qbar_ddot, 3);
    wrf(&b, eta);
    wrfv(&b, obs, 24);
    rec_call(PIL_GEN_VP, &b);
    float in[PIL_GEN_MAX_WORDS], res[PIL_GEN_MAX_WORDS];
    for (int i = 0; i < b.n; i++) in[i] = pil_f(b.w[i]);
    pil_gen_call(PIL_GEN_VP, in, res);
    memcpy(pdot, res, sizeof pdot);
    memcpy(pddot, res + 3, sizeof pddot);
    memcpy(pdddot, res + 6, sizeof pdddot);
    memcpy(grad, res + 9, sizeof grad);
  }
  {
    wbuf b = {{0}, 0};
    wrfv(&b, x, 3);
    wrfv(&b, xdot, 3);
    wrfv(&b, R, 9);
    wr(&b, s->lam);
    wrv(&b, s->p, 3);
    wrfv(&b, pdot, 3);
    wrfv(&b, pddot, 3);
    wrfv(&b, pdddot, 3);
    wr(&b, out->w[2]);
    gains_of(c);
    wrv(&b, gains7, 7);
    rec_call(PIL_GEN_CONTROLLER, &b);
  }
  {
    wbuf b = {{0}, 0};
    wrv(&b, s->qbar, 3);
    wrv(&b, s->qbar_dot, 3);
    wrv(&b, s->q_used, 3);
    wr(&b, c->bp);
    wrf(&b, dt);
    rec_call(PIL_GEN_FILTER_STEP, &b);
  }
  {
    wbuf b = {{0}, 0};
    wrfv(&b, xdot, 3);
    wrfv(&b, grad, 3);
    wrf(&b, eta);
    rec_call(PIL_GEN_HAPTIC, &b);
  }
}

static int direct_calls_due;

static qs_status rec_onboard_step(const float x[3], const float xdot[3], const float R[9],
                                  float dt, qs_onboard_output_t* out) {
  wbuf b = {{0}, 0};
  wrfv(&b, x, 3);
  wrfv(&b, xdot, 3);
  wrfv(&b, R, 9);
  wrf(&b, dt);
  emit(PIL_EV_ONBOARD_STEP, b.w, b.n);
  qs_onboard_t before = onboard;
  qs_real xr[3], xdr[3], Rr[9];
  for (int i = 0; i < 3; i++) {
    xr[i] = x[i];
    xdr[i] = xdot[i];
  }
  for (int i = 0; i < 9; i++) Rr[i] = R[i];
  qs_status st = qs_onboard_step(&onboard, xr, xdr, Rr, (qs_real)dt, out);
  pil_count_onboard_step(&onboard_cfg, &onboard, out, counts);
  if (direct_calls_due && st == QS_OK) {
    /* the arguments from the state before the step, with the q_used of this step */
    qs_onboard_t after = onboard;
    onboard = before;
    memcpy(onboard.q_used, after.q_used, sizeof onboard.q_used);
    rec_onboard_direct_calls(x, xdot, R, dt, out);
    onboard = after;
    direct_calls_due = 0;
  }
  return st;
}

static qs_status rec_on_command(const qs_real q[3], uint64_t seq, qs_real t) {
  wbuf b = {{0}, 0};
  wrv(&b, q, 3);
  b.w[b.n++] = (uint32_t)seq;
  b.w[b.n++] = (uint32_t)(seq >> 32);
  wr(&b, t);
  emit(PIL_EV_ON_COMMAND, b.w, b.n);
  return qs_onboard_on_command(&onboard, q, seq, t);
}

static qs_status rec_set_yaw_rate(qs_real w3) {
  wbuf b = {{0}, 0};
  wr(&b, w3);
  emit(PIL_EV_SET_YAW_RATE, b.w, b.n);
  return qs_onboard_set_yaw_rate(&onboard, w3);
}

static int master_calls_due, feedback_calls_due;

static qs_status rec_master_step(const qs_real q[3], const qs_real qdot[3], qs_real dt,
                                 qs_real tau[3]) {
  wbuf b = {{0}, 0};
  wrv(&b, q, 3);
  wrv(&b, qdot, 3);
  wr(&b, dt);
  emit(PIL_EV_MASTER_STEP, b.w, b.n);
  if (master_calls_due) {
    wbuf c = {{0}, 0};
    wrv(&c, q, 3);
    wrv(&c, qdot, 3);
    wrv(&c, master.ybar, 3);
    wrv(&c, master_cfg.B, 3);
    wrv(&c, master_cfg.K1, 3);
    wrv(&c, master_cfg.K, 3);
    rec_call(PIL_GEN_MASTER, &c);
    master_calls_due = 0;
    feedback_calls_due = 1;
  }
  return qs_master_step(&master, q, qdot, dt, tau);
}

static qs_status rec_master_feedback(const qs_real y[3], qs_real t_k) {
  wbuf b = {{0}, 0};
  wrv(&b, y, 3);
  wr(&b, t_k);
  emit(PIL_EV_MASTER_FEEDBACK, b.w, b.n);
  if (feedback_calls_due) {
    wbuf c = {{0}, 0};
    wrv(&c, master_cfg.B, 3);
    wrv(&c, master.q_hi, 3);
    wrv(&c, master.q_lo, 3);
    wr(&c, t_k - master.t_last);
    rec_call(PIL_GEN_DMIN, &c);
    /* PSPM with the D_min of this interval, as qs_master_on_feedback computes it */
    float in[PIL_GEN_MAX_WORDS], Dmin[PIL_GEN_MAX_WORDS];
    for (int i = 0; i < c.n; i++) in[i] = pil_f(c.w[i]);
    pil_gen_call(PIL_GEN_DMIN, in, Dmin);
    wbuf d = {{0}, 0};
    wr(&d, master.E);
    wrf(&d, Dmin[0]);
    wrv(&d, master.q_last, 3);
    wrv(&d, y, 3);
    wrv(&d, master.ybar, 3);
    wrv(&d, master_cfg.K, 3);
    wr(&d, master_cfg.E_max);
    rec_call(PIL_GEN_PSPM, &d);
    feedback_calls_due = 0;
  }
  qs_status st = qs_master_on_feedback(&master, y, t_k);
  if (st == QS_OK && (master.flags & QS_FLAG_PSPM_PROJECTED)) counts[PIL_CAT_PSPM_PROJECTED]++;
  return st;
}

/* ---- plant: rigid body, NED, double precision ---------------------------------------------- */

typedef struct {
  double x[3], v[3], R[9]; /* R row-major: R[3*i + j] */
} plant_t;

static void plant_deriv(const plant_t* s, double m, double g, double lam, const double w[3],
                        const double f_ext[3], plant_t* d) {
  for (int i = 0; i < 3; i++) {
    d->x[i] = s->v[i];
    /* m xddot = -lam R e3 + m g e3 + f_ext */
    d->v[i] = (-lam * s->R[3 * i + 2] + f_ext[i]) / m + (i == 2 ? g : 0.0);
  }
  /* R_dot = R S(w), S(w) = [0 -w3 w2; w3 0 -w1; -w2 w1 0] */
  const double S[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0};
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) {
      double acc = 0;
      for (int k = 0; k < 3; k++) acc += s->R[3 * i + k] * S[3 * k + j];
      d->R[3 * i + j] = acc;
    }
}

static void plant_axpy(const plant_t* a, double h, const plant_t* d, plant_t* out) {
  for (int i = 0; i < 3; i++) {
    out->x[i] = a->x[i] + h * d->x[i];
    out->v[i] = a->v[i] + h * d->v[i];
  }
  for (int i = 0; i < 9; i++) out->R[i] = a->R[i] + h * d->R[i];
}

static void orthonormalise(double R[9]) { /* Gram-Schmidt on the columns */
  double c[3][3];
  for (int j = 0; j < 3; j++)
    for (int i = 0; i < 3; i++) c[j][i] = R[3 * i + j];
  for (int j = 0; j < 3; j++) {
    for (int k = 0; k < j; k++) {
      double dot = c[j][0] * c[k][0] + c[j][1] * c[k][1] + c[j][2] * c[k][2];
      for (int i = 0; i < 3; i++) c[j][i] -= dot * c[k][i];
    }
    double n = sqrt(c[j][0] * c[j][0] + c[j][1] * c[j][1] + c[j][2] * c[j][2]);
    for (int i = 0; i < 3; i++) c[j][i] /= n;
  }
  for (int j = 0; j < 3; j++)
    for (int i = 0; i < 3; i++) R[3 * i + j] = c[j][i];
}

static void plant_rk4(plant_t* s, double h, double m, double g, double lam, const double w[3],
                      const double f_ext[3]) {
  plant_t k1, k2, k3, k4, t;
  plant_deriv(s, m, g, lam, w, f_ext, &k1);
  plant_axpy(s, h / 2, &k1, &t);
  plant_deriv(&t, m, g, lam, w, f_ext, &k2);
  plant_axpy(s, h / 2, &k2, &t);
  plant_deriv(&t, m, g, lam, w, f_ext, &k3);
  plant_axpy(s, h, &k3, &t);
  plant_deriv(&t, m, g, lam, w, f_ext, &k4);
  for (int i = 0; i < 3; i++) {
    s->x[i] += h / 6 * (k1.x[i] + 2 * k2.x[i] + 2 * k3.x[i] + k4.x[i]);
    s->v[i] += h / 6 * (k1.v[i] + 2 * k2.v[i] + 2 * k3.v[i] + k4.v[i]);
  }
  for (int i = 0; i < 9; i++) s->R[i] += h / 6 * (k1.R[i] + 2 * k2.R[i] + 2 * k3.R[i] + k4.R[i]);
  orthonormalise(s->R);
}

/* ---- link ------------------------------------------------------------------------------------ */

typedef struct {
  double t_arrive;
  double t_sent;
  uint64_t seq;
  qs_real v[3];
  int to_uav; /* 1: q(k) to the onboard side, 0: y(k) to the master */
  int used;
} packet_t;

#define MAX_PACKETS 512
static packet_t packets[MAX_PACKETS];

static void send_packet(int to_uav, const qs_real v[3], uint64_t seq, double t, double delay) {
  for (int i = 0; i < MAX_PACKETS; i++) {
    if (!packets[i].used) {
      packets[i].used = 1;
      packets[i].to_uav = to_uav;
      packets[i].seq = seq;
      packets[i].t_sent = t;
      packets[i].t_arrive = t + delay;
      memcpy(packets[i].v, v, sizeof packets[i].v);
      return;
    }
  }
  fprintf(stderr, "record: packet queue full\n");
  exit(2);
}

/* The earliest packet due by time t (ties: earliest sent), or NULL. */
static packet_t* next_due(double t) {
  packet_t* best = NULL;
  for (int i = 0; i < MAX_PACKETS; i++) {
    packet_t* p = &packets[i];
    if (!p->used || p->t_arrive > t + 1e-12) continue;
    if (!best || p->t_arrive < best->t_arrive ||
        (p->t_arrive == best->t_arrive && p->t_sent < best->t_sent))
      best = p;
  }
  return best;
}

/* ---- scenarios --------------------------------------------------------------------------------- */

typedef struct {
  double t;
  double q[3];
} keyframe_t;

typedef struct {
  const char* name;
  double duration;
  qs_onboard_config_t cfg;
  qs_master_config_t mcfg;
  const keyframe_t* hand; /* scripted hand position (m), piecewise linear */
  int n_hand;
  double gust_t0, gust_t1, gust[3]; /* external force on the UAV (N) over [t0, t1) */
  double delay, jitter, loss, dup;  /* link: base delay (s), uniform jitter (s), loss and
                                       duplicate probabilities */
  double outage_t0, outage_t1;      /* all packets sent in [t0, t1) are lost */
  int faults;                       /* inject measurement faults and bad packets */
  int yaw_external;                 /* drive w3 with qs_onboard_set_yaw_rate */
} scenario_t;

static void base_config(qs_onboard_config_t* c, qs_master_config_t* mc) {
  memset(c, 0, sizeof *c);
  /* examples/hummingbird.toml */
  c->m = 0.5f;
  c->g = 9.81f;
  c->b = 2.0f;
  c->k = 2.0f;
  c->gamma = 10.0f;
  c->alpha = 6.0f;
  c->eps = 2.0f;
  c->eta = 10.0f;
  c->bp = 4.0f;
  c->epsbar = 3.0f;
  c->thrust_min = 1.0f;
  c->thrust_max = 12.0f;
  c->rate_max[0] = 4.0f;
  c->rate_max[1] = 4.0f;
  c->rate_max[2] = 2.0f;
  c->command_timeout = 0.25f;
  c->command_ramp = 0.5f;
  c->command_norm_max = 0.12f; /* [teleop] q_max */
  c->heading_mode = QS_HEADING_HOLD;
  c->heading_gain = 1.0f;
  c->heading_ref_cos = 0.8660254f; /* psi_ref = 30 deg */
  c->heading_ref_sin = 0.5f;
  c->orthonormality_tol = 1e-3f;
  c->vp_step_fraction = 0.25f;
  c->vp_max_substeps = 1; /* the flight default: the VP step near an obstacle limited */
  memset(mc, 0, sizeof *mc);
  for (int i = 0; i < 3; i++) {
    mc->B[i] = 1.0f;
    mc->K1[i] = 10.0f;
    mc->K[i] = 30.0f;
  }
  mc->E0 = 0.02f;
  mc->E_max = 0.2f;
}

static void set_obstacle(qs_onboard_config_t* c, int j, double x, double y, double z, double r_in,
                         double r_out, double gain) {
  c->obstacles[j].position[0] = (qs_real)x;
  c->obstacles[j].position[1] = (qs_real)y;
  c->obstacles[j].position[2] = (qs_real)z;
  c->obstacles[j].r_in = (qs_real)r_in;
  c->obstacles[j].r_out = (qs_real)r_out;
  c->obstacles[j].gain = (qs_real)gain;
}

static const keyframe_t hand_approach[] = {
    {0.0, {0, 0, 0}},        {0.2, {0, 0, 0}},       {0.5, {0.12, 0, 0}},
    {2.6, {0.12, 0.01, 0}},  {2.9, {-0.06, 0, 0}},   {3.4, {0, -0.04, 0}},
    {4.0, {0, 0, 0}},
};
/* as hand_approach, then along the soft obstacle towards the stiff one, so that the VP,
   held back by the limit, still gets inside both influence regions */
static const keyframe_t hand_approach_limited[] = {
    {0.0, {0, 0, 0}},        {0.2, {0, 0, 0}},       {0.5, {0.12, 0, 0}},
    {2.6, {0.12, 0.01, 0}},  {2.9, {0.02, 0.1, 0}},  {3.5, {0, 0.02, 0}},
    {4.0, {0, 0, 0}},
};
static const keyframe_t hand_gust[] = {
    {0.0, {0, 0, 0}},       {0.2, {0, 0, -0.05}}, {0.9, {0.03, 0, -0.05}}, {1.2, {0.03, 0, 0}},
    {2.2, {0, 0, 0}},       {2.4, {0, 0, 0.12}},  {3.0, {0, 0, 0.12}},     {3.3, {0, 0, 0}},
    {3.6, {0, 0, 0}},
};
static const keyframe_t hand_link[] = {
    {0.0, {0, 0, 0}},         {0.3, {0.05, 0.08, 0}}, {1.2, {0.05, 0.08, 0}},
    {1.4, {-0.08, 0.02, 0}},  {2.4, {-0.08, 0.02, 0.03}}, {3.0, {0, 0, 0}},
    {3.5, {0, 0, 0}},
};

static void hand_at(const scenario_t* sc, double t, double q[3]) {
  const keyframe_t* k = sc->hand;
  int n = sc->n_hand;
  if (t <= k[0].t) {
    memcpy(q, k[0].q, sizeof k[0].q);
    return;
  }
  for (int i = 1; i < n; i++) {
    if (t < k[i].t) {
      double a = (t - k[i - 1].t) / (k[i].t - k[i - 1].t);
      for (int j = 0; j < 3; j++) q[j] = k[i - 1].q[j] + a * (k[i].q[j] - k[i - 1].q[j]);
      return;
    }
  }
  memcpy(q, k[n - 1].q, sizeof k[0].q);
}

/* ---- one closed-loop run ------------------------------------------------------------------------ */

#define DT_CTRL 0.01
#define DT_MASTER 0.005
#define DT_PLANT 0.001
#define LINK_PERIOD 0.02
#define DIRECT_EVERY 10

static int trace; /* QS_RECORD_TRACE=1: a line per 5 control periods on stderr */

static void run_scenario(const scenario_t* sc) {
  const double x0[3] = {0, 0, -1}, v0[3] = {0, 0, 0};
  qs_real x0r[3], v0r[3], R0r[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  for (int i = 0; i < 3; i++) {
    x0r[i] = (qs_real)x0[i];
    v0r[i] = (qs_real)v0[i];
  }
  qs_status st = rec_onboard_init(&sc->cfg, x0r, v0r, R0r);
  if (st != QS_OK) {
    fprintf(stderr, "record: scenario %s: qs_onboard_init: %s\n", sc->name, qs_status_string(st));
    exit(2);
  }
  st = rec_master_init(&sc->mcfg);
  if (st != QS_OK) {
    fprintf(stderr, "record: scenario %s: qs_master_init: %s\n", sc->name, qs_status_string(st));
    exit(2);
  }
  memset(packets, 0, sizeof packets);

  plant_t pl;
  memcpy(pl.x, x0, sizeof pl.x);
  memcpy(pl.v, v0, sizeof pl.v);
  const double I3[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  memcpy(pl.R, I3, sizeof pl.R);
  double m = sc->cfg.m, g = sc->cfg.g;

  /* master device: mass 0.08 kg, damping 1.2 N s/m; the hand: 150 N/m, 4 N s/m */
  const double md = 0.08, Dd = 1.2, Kh = 150.0, Bh = 4.0;
  double q[3] = {0, 0, 0}, qd[3] = {0, 0, 0};
  qs_real tau[3] = {0, 0, 0};

  qs_onboard_output_t out;
  memset(&out, 0, sizeof out);
  double lam_cmd = sc->cfg.m * sc->cfg.g, w_cmd[3] = {0, 0, 0};
  uint64_t seq_q = 0, seq_y = 0;
  long n_master = (long)(sc->duration / DT_MASTER + 0.5);
  long ctrl_every = (long)(DT_CTRL / DT_MASTER + 0.5);
  long link_every = (long)(LINK_PERIOD / DT_MASTER + 0.5);
  long plant_sub = (long)(DT_MASTER / DT_PLANT + 0.5);
  long n_ctrl = 0;

  for (long k = 0; k < n_master; k++) {
    double t = k * DT_MASTER;

    /* packets due now: commands to the UAV, feedback to the master */
    packet_t* p;
    while ((p = next_due(t)) != NULL) {
      if (p->to_uav) {
        rec_on_command(p->v, p->seq, (qs_real)t);
      } else {
        rec_master_feedback(p->v, (qs_real)t);
      }
      p->used = 0;
    }

    /* master: haptic step, then the device and the hand over DT_MASTER */
    qs_real qr[3], qdr[3];
    for (int i = 0; i < 3; i++) {
      qr[i] = (qs_real)q[i];
      qdr[i] = (qs_real)qd[i];
    }
    if (n_ctrl % DIRECT_EVERY == 3 && k % ctrl_every == 0) master_calls_due = 1;
    rec_master_step(qr, qdr, (qs_real)DT_MASTER, tau);
    if (sc->faults && k == 300) { /* a non-finite device reading: QS_ERR_INPUT, tau = 0 */
      qs_real bad[3] = {qr[0], (qs_real)NAN, qr[2]};
      rec_master_step(qr, bad, (qs_real)DT_MASTER, tau);
    }
    double hand[3];
    hand_at(sc, t, hand);
    for (int i = 0; i < 3; i++) {
      double f = (double)tau[i] + Kh * (hand[i] - q[i]) - Bh * qd[i] - Dd * qd[i];
      qd[i] += DT_MASTER / md * f; /* semi-implicit Euler */
      q[i] += DT_MASTER * qd[i];
    }

    /* link: the master sends q(k) */
    if (k % link_every == 0) {
      seq_q++;
      int lost = (t >= sc->outage_t0 && t < sc->outage_t1) || urand() < sc->loss;
      double delay = sc->delay + sc->jitter * urand();
      if (!lost) send_packet(1, qr, seq_q, t, delay);
      if (!lost && urand() < sc->dup) send_packet(1, qr, seq_q, t, delay + 0.013);
    }

    /* onboard control period */
    if (k % ctrl_every == 0) {
      float x[3], xd[3], R[9], dt = (float)DT_CTRL;
      for (int i = 0; i < 3; i++) {
        x[i] = (float)(pl.x[i] + 2e-4 * (urand() - 0.5));
        xd[i] = (float)(pl.v[i] + 2e-3 * (urand() - 0.5));
      }
      for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) R[3 * j + i] = (float)pl.R[3 * i + j]; /* column-major */
      if (sc->faults) {
        if (n_ctrl == 150) x[1] = NAN;                     /* NaN position */
        if (n_ctrl == 151) xd[2] = INFINITY;               /* infinite velocity */
        if (n_ctrl == 190)                                  /* R not orthonormal */
          for (int i = 0; i < 9; i++) R[i] *= 1.02f;
        if (n_ctrl == 191) R[8] = -R[8];                    /* reflection: det R < 0 */
        if (n_ctrl == 230) dt = 0.0f;                       /* non-positive dt */
      }
      if (sc->yaw_external && n_ctrl % 50 == 0)
        rec_set_yaw_rate((qs_real)(0.4 * ((n_ctrl / 50) % 2 ? -1.0 : 1.0)));
      if (n_ctrl % DIRECT_EVERY == 0) direct_calls_due = 1;
      qs_status sst = rec_onboard_step(x, xd, R, dt, &out);
      if (trace && n_ctrl % 5 == 0)
        fprintf(stderr, "%-12s t=%5.2f st=%d x=(%6.3f %6.3f %6.3f) p=(%6.3f %6.3f %6.3f) lam=%6.3f "
                "w=(%6.3f %6.3f %6.3f) y=(%6.3f %6.3f %6.3f) q=(%6.3f %6.3f %6.3f) E=%.4f fl=%04x\n",
                sc->name, t, sst, pl.x[0], pl.x[1], pl.x[2], (double)out.p[0], (double)out.p[1],
                (double)out.p[2], (double)out.lam, (double)out.w[0], (double)out.w[1],
                (double)out.w[2], (double)out.y[0], (double)out.y[1], (double)out.y[2], q[0], q[1],
                q[2], (double)master.E, (unsigned)out.flags);
      lam_cmd = out.lam;
      for (int i = 0; i < 3; i++) w_cmd[i] = out.w[i];
      n_ctrl++;

      if ((n_ctrl - 1) % (long)(LINK_PERIOD / DT_CTRL + 0.5) == 0) { /* the UAV sends y(k) */
        seq_y++;
        int lost = (t >= sc->outage_t0 && t < sc->outage_t1) || urand() < sc->loss;
        double delay = sc->delay + sc->jitter * urand();
        if (!lost) send_packet(0, out.y, seq_y, t, delay);
      }
    }

    /* the plant over DT_MASTER, with the last onboard command held */
    for (long j = 0; j < plant_sub; j++) {
      double tj = t + j * DT_PLANT, f_ext[3] = {0, 0, 0};
      if (tj >= sc->gust_t0 && tj < sc->gust_t1) memcpy(f_ext, sc->gust, sizeof f_ext);
      plant_rk4(&pl, DT_PLANT, m, g, lam_cmd, w_cmd, f_ext);
    }
  }

  if (sc->faults) {
    /* bad packets: non-finite q and t (QS_ERR_INPUT), a replayed old sequence number
       (QS_ERR_STALE), feedback earlier than the last (QS_ERR_INPUT) */
    qs_real qn[3] = {0, (qs_real)NAN, 0}, qz[3] = {0, 0, 0};
    rec_on_command(qn, seq_q + 1, (qs_real)sc->duration);
    rec_on_command(qz, seq_q + 2, (qs_real)INFINITY);
    rec_on_command(qz, 1, (qs_real)sc->duration);
    rec_master_feedback(qz, (qs_real)0.0);
    qs_real yn[3] = {(qs_real)NAN, 0, 0};
    rec_master_feedback(yn, (qs_real)sc->duration);
  }
}

/* Configurations the runtime must refuse (each recorded as an init event). */
static void record_refused_configs(void) {
  qs_onboard_config_t c;
  qs_master_config_t mc;
  const qs_real x0[3] = {0, 0, -1}, v0[3] = {0, 0, 0}, R0[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  base_config(&c, &mc);
  c.eps = 5.0f; /* (6): eps < b/m = 4 fails */
  rec_onboard_init(&c, x0, v0, R0);
  base_config(&c, &mc);
  c.epsbar = 1.0f; /* V_p: eta^2/(4 k') = 1.5625 < epsbar fails */
  rec_onboard_init(&c, x0, v0, R0);
  base_config(&c, &mc);
  set_obstacle(&c, 0, 1, 0, 0, 0.8, 0.5, 1.0); /* r_out < r_in */
  rec_onboard_init(&c, x0, v0, R0);
  base_config(&c, &mc);
  c.vp_max_substeps = QS_VP_MAX_SUBSTEPS + 1;
  rec_onboard_init(&c, x0, v0, R0);
  base_config(&c, &mc);
  c.thrust_min = 0.0f;
  rec_onboard_init(&c, x0, v0, R0);
  base_config(&c, &mc);
  mc.E0 = 0.5f; /* > E_max */
  rec_master_init(&mc);
  base_config(&c, &mc);
  mc.K[1] = 0.0f;
  rec_master_init(&mc);
}

/* Direct calls at the edges of the generated functions' domains: inside / on r_in, at an
 * obstacle's centre, on r_out, lambda = 0, dt = 0 and huge, an empty PSPM interval, a
 * reservoir at 0 and at its ceiling, non-finite inputs.  Several give inf or NaN, whose
 * default-NaN sign differs between x86 and ARM (the replay canonicalises NaNs). */
static void record_edge_calls(void) {
  qs_onboard_config_t c;
  qs_master_config_t mc;
  base_config(&c, &mc);
  set_obstacle(&c, 0, 1.0, 0.0, -1.0, 0.5, 1.5, 1.0);
  set_obstacle(&c, 1, -1.0, 2.0, -1.0, 0.3, 0.9, 0.2);
  qs_real obs[24];
  obstacles_of(&c, obs);
  const double px[] = {1.0, 1.2, 1.5, 1.5000001, 0.5, 0.4999, 2.5, 2.5000005, 0.0, -0.2};
  for (unsigned i = 0; i < sizeof px / sizeof px[0]; i++) {
    wbuf b = {{0}, 0};
    qs_real p[3] = {(qs_real)px[i], 0, -1}, qb[3] = {0.1f, 0.02f, 0}, qbd[3] = {0.3f, 0, 0},
            qbdd[3] = {-1.0f, 0.5f, 0};
    wrv(&b, p, 3);
    wrv(&b, qb, 3);
    wrv(&b, qbd, 3);
    wrv(&b, qbdd, 3);
    wr(&b, c.eta);
    wrv(&b, obs, 24);
    rec_call(PIL_GEN_VP, &b);
  }
  gains_of(&c);
  const float lams[] = {4.905f, 0.0f, -0.0f, 1e-30f, (float)INFINITY};
  for (unsigned i = 0; i < sizeof lams / sizeof lams[0]; i++) {
    wbuf b = {{0}, 0};
    qs_real x[3] = {0.1f, -0.2f, -1.1f}, xd[3] = {0.5f, 0, -0.1f},
            R[9] = {0.8660254f, 0.5f, 0, -0.5f, 0.8660254f, 0, 0, 0, 1},
            z[3] = {0, 0, -1}, v[3] = {1, 0, 0}, a[3] = {0, 0.2f, 0}, j[3] = {0, 0, 0.1f};
    wrv(&b, x, 3);
    wrv(&b, xd, 3);
    wrv(&b, R, 9);
    wrf(&b, lams[i]);
    wrv(&b, z, 3);
    wrv(&b, v, 3);
    wrv(&b, a, 3);
    wrv(&b, j, 3);
    wr(&b, 0.1f);
    wrv(&b, gains7, 7);
    rec_call(PIL_GEN_CONTROLLER, &b);
  }
  const float dts[] = {0.0f, 1e-7f, 0.01f, 30.0f, 1e30f, -0.01f, (float)NAN};
  for (unsigned i = 0; i < sizeof dts / sizeof dts[0]; i++) {
    wbuf b = {{0}, 0};
    qs_real qb[3] = {0.05f, -0.02f, 0}, qbd[3] = {0.1f, 0, -0.3f}, q[3] = {0.12f, 0, 0};
    wrv(&b, qb, 3);
    wrv(&b, qbd, 3);
    wrv(&b, q, 3);
    wr(&b, c.bp);
    wrf(&b, dts[i]);
    rec_call(PIL_GEN_FILTER_STEP, &b);
  }
  const float Ts[] = {0.0f, 1e-9f, 0.02f, -1.0f, (float)INFINITY};
  for (unsigned i = 0; i < sizeof Ts / sizeof Ts[0]; i++) {
    wbuf b = {{0}, 0};
    qs_real qh[3] = {0.1f, 0.02f, 0}, ql[3] = {0.05f, 0.02f, -0.01f};
    wrv(&b, mc.B, 3);
    wrv(&b, qh, 3);
    wrv(&b, ql, 3);
    wrf(&b, Ts[i]);
    rec_call(PIL_GEN_DMIN, &b);
  }
  const float Es[][2] = {{0, 0}, {0.2f, 0}, {0.0f, 1e-6f}, {0.05f, 0.5f}, {0.2f, 5.0f}};
  const float ys[][3] = {{0, 0, 0}, {0.1f, 0, 0}, {0.5f, -0.5f, 0.2f}, {0.12f, 0.12f, 0.12f},
                         {(float)NAN, 0, 0}};
  for (unsigned i = 0; i < sizeof Es / sizeof Es[0]; i++)
    for (unsigned k = 0; k < sizeof ys / sizeof ys[0]; k++) {
      wbuf b = {{0}, 0};
      qs_real q[3] = {0.02f, 0.01f, 0}, yb[3] = {0.01f, 0, 0};
      wrf(&b, Es[i][0]);
      wrf(&b, Es[i][1]);
      wrv(&b, q, 3);
      wrfv(&b, ys[k], 3);
      wrv(&b, yb, 3);
      wrv(&b, mc.K, 3);
      wr(&b, mc.E_max);
      rec_call(PIL_GEN_PSPM, &b);
    }
  {
    wbuf b = {{0}, 0};
    qs_real xd[3] = {(qs_real)INFINITY, 1, 0}, gp[3] = {(qs_real)-INFINITY, 0, (qs_real)NAN};
    wrv(&b, xd, 3);
    wrv(&b, gp, 3);
    wr(&b, c.eta);
    rec_call(PIL_GEN_HAPTIC, &b);
  }
  {
    wbuf b = {{0}, 0};
    qs_real q[3] = {1e30f, -1e30f, 0}, qd[3] = {(qs_real)INFINITY, 0, 0}, yb[3] = {-1e30f, 0, 0};
    wrv(&b, q, 3);
    wrv(&b, qd, 3);
    wrv(&b, yb, 3);
    wrv(&b, mc.B, 3);
    wrv(&b, mc.K1, 3);
    wrv(&b, mc.K, 3);
    rec_call(PIL_GEN_MASTER, &b);
  }
}

/* ---- output --------------------------------------------------------------------------------------- */

static void write_files(const char* dir, const char* scenario_list) {
  char path[4096];
  snprintf(path, sizeof path, "%s/vectors.h", dir);
  FILE* h = fopen(path, "w");
  if (!h) {
    perror(path);
    exit(2);
  }
  const char* banner_fmt =
      "/*\n"
      " * %s -- PIL input vectors recorded from closed-loop runs of the float runtime.\n"
      " * Generated by firmware_c/pil/record.c (`make -C firmware_c pil-record`, host gcc %s,\n"
      " * float build, -ffp-contract=off, portable math); DO NOT EDIT BY HAND.\n"
      " * Scenarios: %s.\n"
      " * Layout: pil/pil_events.h (events: kind, n, n payload words; reals as float bits).\n"
      " */\n";
  fprintf(h, banner_fmt, "vectors.h", __VERSION__, scenario_list);
  fprintf(h,
          "#ifndef PIL_VECTORS_H\n#define PIL_VECTORS_H\n\n#include <stdint.h>\n\n"
          "#include \"pil_events.h\"\n\n"
          "extern const uint32_t pil_vectors[];\n"
          "extern const uint32_t pil_vectors_words;\n"
          "extern const uint32_t pil_vectors_events;\n"
          "extern const uint32_t pil_vectors_inputs;\n"
          "/** Category counts seen while recording (PIL_CAT_*). */\n"
          "extern const uint32_t pil_recorded_counts[PIL_CAT_COUNT];\n\n"
          "#endif /* PIL_VECTORS_H */\n");
  fclose(h);

  snprintf(path, sizeof path, "%s/vectors.c", dir);
  FILE* f = fopen(path, "w");
  if (!f) {
    perror(path);
    exit(2);
  }
  fprintf(f, banner_fmt, "vectors.c", __VERSION__, scenario_list);
  fprintf(f, "/*\n * %lu events (%lu input vectors), %lu words.  Events per kind:\n",
          (unsigned long)n_events, (unsigned long)n_inputs, (unsigned long)vec_len);
  for (uint32_t kd = 0; kd < PIL_EV_CALL + PIL_GEN_COUNT; kd++)
    if (n_kind[kd]) fprintf(f, " *   %-20s %lu\n", pil_event_name(kd), (unsigned long)n_kind[kd]);
  fprintf(f, " * Categories (onboard steps, or master feedbacks for pspm_projected):\n");
  for (int c = 0; c < PIL_CAT_COUNT; c++)
    fprintf(f, " *   %-20s %lu\n", pil_cat_names[c], (unsigned long)counts[c]);
  fprintf(f, " */\n#include \"vectors.h\"\n\n");
  fprintf(f, "const uint32_t pil_vectors_words = %luu;\n", (unsigned long)vec_len);
  fprintf(f, "const uint32_t pil_vectors_events = %luu;\n", (unsigned long)n_events);
  fprintf(f, "const uint32_t pil_vectors_inputs = %luu;\n", (unsigned long)n_inputs);
  fprintf(f, "const uint32_t pil_recorded_counts[PIL_CAT_COUNT] = {");
  for (int c = 0; c < PIL_CAT_COUNT; c++) fprintf(f, "%s%luu", c ? ", " : "", (unsigned long)counts[c]);
  fprintf(f, "};\n\nconst uint32_t pil_vectors[] = {\n");
  size_t i = 0;
  while (i < vec_len) {
    uint32_t n = vec[i + 1];
    size_t end = i + 2 + n;
    int col = 0;
    for (; i < end; i++) {
      fprintf(f, col == 0 ? "0x%08lx," : " 0x%08lx,", (unsigned long)vec[i]);
      if (++col == 8 && i + 1 < end) {
        fputc('\n', f);
        col = 0;
      }
    }
    fputc('\n', f);
  }
  fprintf(f, "};\n");
  fclose(f);
}

int main(int argc, char** argv) {
  const char* dir = argc > 1 ? argv[1] : ".";
  static scenario_t sc[5];
  trace = getenv("QS_RECORD_TRACE") != NULL;
  const char* too_big = pil_gen_check_capacity();
  if (too_big) {
    fprintf(stderr, "record: %s exceeds the buffers of pil_events.h (PIL_GEN_MAX_*)\n", too_big);
    return 2;
  }

  /* 1: the operator pushes the VP into a soft obstacle (G small: the VP settles ~2 cm from
        r_in) with a stiff one beside the path; heading hold towards 30 deg. */
  base_config(&sc[0].cfg, &sc[0].mcfg);
  sc[0].name = "approach";
  sc[0].duration = 4.0;
  set_obstacle(&sc[0].cfg, 0, 1.6, 0.0, -1.0, 0.5, 1.5, 0.0005);
  sc[0].cfg.vp_step_fraction = 0.1f; /* sub-steps while the VP closes in on r_in */
  sc[0].cfg.vp_max_substeps = 8;     /* opt-in sub-steps (below 200 Hz: docs/firmware.md) */
  set_obstacle(&sc[0].cfg, 1, 0.8, 1.3, -1.0, 0.4, 1.0, 1.0);
  sc[0].hand = hand_approach;
  sc[0].n_hand = (int)(sizeof hand_approach / sizeof hand_approach[0]);
  sc[0].gust_t0 = sc[0].gust_t1 = -1;
  sc[0].delay = 0.03;
  sc[0].jitter = 0.03;
  sc[0].loss = 0.05;
  sc[0].dup = 0.02;
  sc[0].outage_t0 = sc[0].outage_t1 = -1;

  /* 2: climb, an updraft gust (thrust to its floor), a fast descent; obstacle far away. */
  base_config(&sc[1].cfg, &sc[1].mcfg);
  sc[1].name = "gust";
  sc[1].duration = 3.6;
  sc[1].cfg.thrust_min = 1.5f;
  set_obstacle(&sc[1].cfg, 2, 5.0, 5.0, -1.0, 0.5, 1.5, 1.0);
  sc[1].hand = hand_gust;
  sc[1].n_hand = (int)(sizeof hand_gust / sizeof hand_gust[0]);
  sc[1].gust_t0 = 1.4;
  sc[1].gust_t1 = 1.8;
  sc[1].gust[2] = -9.0; /* N, upwards (NED) */
  sc[1].delay = 0.05;
  sc[1].jitter = 0.01;
  sc[1].loss = 0.02;
  sc[1].outage_t0 = sc[1].outage_t1 = -1;

  /* 3: lossy, jittery link with an outage (command timeout and ramp), duplicates and
        reordering (stale packets), external yaw rate, measurement faults, bad packets. */
  base_config(&sc[2].cfg, &sc[2].mcfg);
  sc[2].name = "link+faults";
  sc[2].duration = 3.5;
  sc[2].cfg.heading_mode = QS_HEADING_EXTERNAL;
  set_obstacle(&sc[2].cfg, 3, -1.5, 1.5, -1.2, 0.3, 1.2, 0.5);
  sc[2].hand = hand_link;
  sc[2].n_hand = (int)(sizeof hand_link / sizeof hand_link[0]);
  sc[2].gust_t0 = sc[2].gust_t1 = -1;
  sc[2].delay = 0.04;
  sc[2].jitter = 0.06;
  sc[2].loss = 0.10;
  sc[2].dup = 0.10;
  sc[2].outage_t0 = 0.8;
  sc[2].outage_t1 = 1.6;
  sc[2].faults = 1;
  sc[2].yaw_external = 1;

  /* 4: the approach with the default vp_max_substeps = 1: item 5 limits the VP step near
        r_in where scenario 1 splits it (the same vp_step_fraction). */
  sc[3] = sc[0];
  sc[3].name = "approach limited";
  sc[3].cfg.vp_max_substeps = 1;
  sc[3].hand = hand_approach_limited;
  sc[3].n_hand = (int)(sizeof hand_approach_limited / sizeof hand_approach_limited[0]);

  /* 5: the same with vp_step_fraction = 1 - 1e-5, which puts the whole influence region in
        item 5's rounding band: every limited move is cut and provisional, checked by the next
        step's evaluation. */
  sc[4] = sc[3];
  sc[4].name = "approach band";
  sc[4].hand = hand_approach;
  sc[4].n_hand = (int)(sizeof hand_approach / sizeof hand_approach[0]);
  sc[4].cfg.vp_step_fraction = 0.99999f;

  record_refused_configs();
  char list[512] = "";
  for (int i = 0; i < (int)(sizeof sc / sizeof sc[0]); i++) {
    run_scenario(&sc[i]);
    char item[128];
    snprintf(item, sizeof item, "%s%s (%.1f s)", i ? ", " : "", sc[i].name, sc[i].duration);
    strncat(list, item, sizeof list - strlen(list) - 1);
  }
  record_edge_calls();
  write_files(dir, list);

  printf("recorded %lu events, %lu input vectors, %lu words into %s/vectors.c\n",
         (unsigned long)n_events, (unsigned long)n_inputs, (unsigned long)vec_len, dir);
  int bad = 0;
  printf("categories:");
  for (int c = 0; c < PIL_CAT_COUNT; c++) {
    printf(" %s=%lu", pil_cat_names[c], (unsigned long)counts[c]);
    if (!counts[c]) bad = 1;
  }
  printf("\n");
  if (bad) {
    fprintf(stderr, "record: a category has no vectors: adjust the scenarios\n");
    return 1;
  }
  return 0;
}
