/*
 * qs_sim.c -- quadstep software-in-the-loop simulation core; see qs_sim.h.
 *
 * Order of events in tick n (time t_n = n dt); a log row records the state at t_n and the
 * inputs applied over [t_n, t_n+1):
 *   1. motion capture: every mocap_div ticks the true state is sampled, noise added, and the
 *      sample queued; it becomes available at tick n + mocap_latency;
 *   2. onboard arrivals with arrival tick n -> qs_onboard_on_command(q, seq, s->time), the
 *      onboard's step clock read at reception (the runtime discards stale and duplicate
 *      packets itself);
 *   3. onboard step every control_div ticks with the newest available mocap sample;
 *      lambda and w are held (zero-order) until the next step; y(k) is sent (packet k);
 *      tracking mode: generated qs_controller on the reference, lambda by forward Euler;
 *   4. human force f_h at (q, qdot)(t_n) for the current segment;
 *   5. master: qs_master_step(q, qdot) gives tau (19) with the current ybar (or, PSPM off,
 *      qs_master(q, qdot, y(k))); saturation |tau_i| <= tau_max_i; then the feedback
 *      arrivals of tick n pass the receiver's sequence check and go to
 *      qs_master_on_feedback(y, s->time) (the master clock at reception; ybar takes effect
 *      from tick n+1: qs_master_step computes tau before the feedback of its tick); a q
 *      packet is sent every cmd_div ticks;
 *   6. log row;
 *   7. device and plant integrated over the tick with the held inputs; the passivity
 *      integral gains f_h' (q(t_n+1) - q(t_n)), the exact work of the held human force.
 */
#include "qs_sim.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

#if QS_REAL_IS_DOUBLE
#include "qs_controller.h"
#include "qs_master.h"
#define QS_SIM_GEN(name) name
#define QS_SIM_GENM(prefix, field) prefix##_##field
#else
#include "qs_controller_f32.h"
#include "qs_master_f32.h"
#define QS_SIM_GEN(name) name##_f32
#define QS_SIM_GENM(prefix, field) prefix##_F32_##field
#endif

#define QS_SIM_NZ(n) ((n) > 0 ? (n) : 1)

/* ---- log layout ------------------------------------------------------------------- */
#define QS_SIM_CHANNELS(CH)                                                                \
  CH(T, "t", 1)                                                                            \
  CH(X, "x", 3)                                                                            \
  CH(XDOT, "xdot", 3)                                                                      \
  CH(R, "R", 9)                                                                            \
  CH(W_ACT, "w_act", 3)                                                                    \
  CH(LAM, "lam", 1)                                                                        \
  CH(W, "w", 3)                                                                            \
  CH(V_E, "v_e", 3)                                                                        \
  CH(P, "p", 3)                                                                            \
  CH(PDOT, "pdot", 3)                                                                      \
  CH(PHI, "phi", 1)                                                                        \
  CH(VP_CLEAR, "vp_clear", 1)                                                              \
  CH(UAV_CLEAR, "uav_clear", 1)                                                            \
  CH(Y, "y", 3)                                                                            \
  CH(Q, "q", 3)                                                                            \
  CH(QDOT, "qdot", 3)                                                                      \
  CH(F_H, "f_h", 3)                                                                        \
  CH(TAU, "tau", 3)                                                                        \
  CH(YBAR, "ybar", 3)                                                                      \
  CH(Y_RECV, "y_recv", 3)                                                                  \
  CH(E, "E", 1)                                                                            \
  CH(WORK, "work", 1)                                                                      \
  CH(E_DEV, "E_dev", 1)                                                                    \
  CH(Q_INTENT, "q_intent", 3)                                                              \
  CH(DELTA, "delta", 3)                                                                    \
  CH(X_MEAS, "x_meas", 3)                                                                  \
  CH(XDOT_MEAS, "xdot_meas", 3)                                                            \
  CH(R_MEAS, "R_meas", 9)                                                                  \
  CH(MEAS_TICK, "meas_tick", 1)                                                            \
  CH(Q_USED, "q_used", 3)                                                                  \
  CH(QBAR, "qbar", 3)                                                                      \
  CH(OB_FLAGS, "ob_flags", 1)                                                              \
  CH(M_FLAGS, "m_flags", 1)                                                                \
  CH(HUMAN_MODE, "human_mode", 1)

enum {
#define QS_SIM_X_ENUM(id, name, width) QS_SIM_CH_##id,
  QS_SIM_CHANNELS(QS_SIM_X_ENUM) QS_SIM_N_CHANNELS
#undef QS_SIM_X_ENUM
};

static const char* const qs_sim_channel_names[] = {
#define QS_SIM_X_NAME(id, name, width) name,
    QS_SIM_CHANNELS(QS_SIM_X_NAME)
#undef QS_SIM_X_NAME
};

static const int qs_sim_channel_widths[] = {
#define QS_SIM_X_WIDTH(id, name, width) width,
    QS_SIM_CHANNELS(QS_SIM_X_WIDTH)
#undef QS_SIM_X_WIDTH
};

/* Column offsets as compile-time constants: O_<id> = sum of the widths before it. */
enum {
#define QS_SIM_X_OFF(id, name, width) O_##id, O_##id##_END = O_##id + (width) - 1,
  QS_SIM_CHANNELS(QS_SIM_X_OFF) QS_SIM_N_COLS
#undef QS_SIM_X_OFF
};

int qs_sim_log_ncols(void) { return QS_SIM_N_COLS; }
int qs_sim_log_nchannels(void) { return QS_SIM_N_CHANNELS; }

const char* qs_sim_log_channel_name(int i)
{
  return (i >= 0 && i < QS_SIM_N_CHANNELS) ? qs_sim_channel_names[i] : NULL;
}

int qs_sim_log_channel_width(int i)
{
  return (i >= 0 && i < QS_SIM_N_CHANNELS) ? qs_sim_channel_widths[i] : 0;
}

int qs_sim_log_channel_offset(int i)
{
  int k;
  int off = 0;
  if (i < 0 || i >= QS_SIM_N_CHANNELS) {
    return -1;
  }
  for (k = 0; k < i; ++k) {
    off += qs_sim_channel_widths[k];
  }
  return off;
}

/* ---- small vector helpers ---------------------------------------------------------- */
static double dot3(const double a[3], const double b[3])
{
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void copy3(double dst[3], const double src[3])
{
  dst[0] = src[0];
  dst[1] = src[1];
  dst[2] = src[2];
}

static int finite_n(const double* v, int n)
{
  int i;
  for (i = 0; i < n; ++i) {
    if (!(v[i] - v[i] == 0.0)) {
      return 0;
    }
  }
  return 1;
}

/* C = A B, 3x3 column-major. */
static void matmul3(const double A[9], const double B[9], double C[9])
{
  int i;
  int j;
  for (j = 0; j < 3; ++j) {
    for (i = 0; i < 3; ++i) {
      C[i + 3 * j] = A[i] * B[3 * j] + A[i + 3] * B[3 * j + 1] + A[i + 6] * B[3 * j + 2];
    }
  }
}

/* One Newton-Schulz step towards the polar factor: R <- R (3 I - R^T R) / 2. */
static void reorthonormalise(double R[9])
{
  double RtR[9];
  double Mx[9];
  double out[9];
  int i;
  int j;
  for (j = 0; j < 3; ++j) {
    for (i = 0; i < 3; ++i) {
      RtR[i + 3 * j] = dot3(&R[3 * i], &R[3 * j]);
    }
  }
  for (i = 0; i < 9; ++i) {
    Mx[i] = -0.5 * RtR[i];
  }
  Mx[0] += 1.5;
  Mx[4] += 1.5;
  Mx[8] += 1.5;
  matmul3(R, Mx, out);
  memcpy(R, out, sizeof out);
}

void qs_sim_rodrigues(const double th[3], double E[9])
{
  const double a2 = dot3(th, th);
  const double a = sqrt(a2);
  double A;
  double Bc;
  int i;
  int j;
  if (a < 1e-4) {
    A = 1.0 - a2 / 6.0 + a2 * a2 / 120.0;
    Bc = 0.5 - a2 / 24.0 + a2 * a2 / 720.0;
  } else {
    A = sin(a) / a;
    Bc = (1.0 - cos(a)) / a2;
  }
  /* E = I + A S(th) + Bc S(th)^2, S^2 = th th^T - |th|^2 I */
  for (j = 0; j < 3; ++j) {
    for (i = 0; i < 3; ++i) {
      E[i + 3 * j] = Bc * th[i] * th[j] + ((i == j) ? 1.0 - Bc * a2 : 0.0);
    }
  }
  /* S = [0 -t3 t2; t3 0 -t1; -t2 t1 0] (row i, column j) */
  E[1 + 3 * 0] += A * th[2];
  E[2 + 3 * 0] -= A * th[1];
  E[0 + 3 * 1] -= A * th[2];
  E[2 + 3 * 1] += A * th[0];
  E[0 + 3 * 2] += A * th[1];
  E[1 + 3 * 2] -= A * th[0];
}

/* ---- random numbers: xoshiro256** seeded by splitmix64, Box-Muller ---------------- */
typedef struct {
  uint64_t s[4];
  int has_spare;
  double spare;
} qs_sim_rng_t;

static uint64_t splitmix64(uint64_t* x)
{
  uint64_t z = (*x += UINT64_C(0x9E3779B97F4A7C15));
  z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
  z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
  return z ^ (z >> 31);
}

static uint64_t rotl64(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static void rng_seed(qs_sim_rng_t* r, uint64_t seed)
{
  int i;
  uint64_t x = seed;
  for (i = 0; i < 4; ++i) {
    r->s[i] = splitmix64(&x);
  }
  r->has_spare = 0;
  r->spare = 0.0;
}

static uint64_t rng_next(qs_sim_rng_t* r)
{
  uint64_t* s = r->s;
  const uint64_t result = rotl64(s[1] * 5, 7) * 9;
  const uint64_t t = s[1] << 17;
  s[2] ^= s[0];
  s[3] ^= s[1];
  s[1] ^= s[2];
  s[0] ^= s[3];
  s[2] ^= t;
  s[3] = rotl64(s[3], 45);
  return result;
}

/* Uniform in (0, 1). */
static double rng_uniform(qs_sim_rng_t* r)
{
  return ((double)(rng_next(r) >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}

static double rng_normal(qs_sim_rng_t* r)
{
  double u1;
  double u2;
  double rad;
  if (r->has_spare) {
    r->has_spare = 0;
    return r->spare;
  }
  u1 = rng_uniform(r);
  u2 = rng_uniform(r);
  rad = sqrt(-2.0 * log(u1));
  r->spare = rad * sin(6.283185307179586 * u2);
  r->has_spare = 1;
  return rad * cos(6.283185307179586 * u2);
}

void qs_sim_randn(uint64_t seed, double* out, int64_t n)
{
  qs_sim_rng_t r;
  int64_t i;
  rng_seed(&r, seed);
  for (i = 0; i < n; ++i) {
    out[i] = rng_normal(&r);
  }
}

/* ---- plant (1)-(2) ------------------------------------------------------------------ */
void qs_sim_disturbance(const qs_sim_plant_params_t* p, double t, double delta[3])
{
  int j;
  int i;
  copy3(delta, p->wind);
  for (j = 0; j < p->n_gusts && j < QS_SIM_MAX_GUSTS; ++j) {
    for (i = 0; i < 3; ++i) {
      delta[i] += p->gust_amp[3 * j + i] * sin(p->gust_omega[j] * t + p->gust_phase[3 * j + i]);
    }
  }
}

/* Acceleration of (1): xdd = -lam/m R e3 + g e3 + delta/m. */
static void plant_accel(const qs_sim_plant_params_t* p, double lam, const double R[9], double t,
                        double a[3])
{
  double delta[3];
  int i;
  qs_sim_disturbance(p, t, delta);
  for (i = 0; i < 3; ++i) {
    a[i] = -lam / p->m * R[6 + i] + delta[i] / p->m;
  }
  a[2] += p->g;
}

/* theta(s) = integral_0^s w_act: exact for the first-order lag with the held command. */
static void rate_integral(const double w0[3], const double wc[3], double tau, double s,
                          double th[3])
{
  int i;
  if (tau > 0.0) {
    const double f = -tau * expm1(-s / tau); /* tau (1 - e^(-s/tau)), no cancellation */
    for (i = 0; i < 3; ++i) {
      th[i] = wc[i] * s + (w0[i] - wc[i]) * f;
    }
  } else {
    for (i = 0; i < 3; ++i) {
      th[i] = wc[i] * s;
    }
  }
}

void qs_sim_plant_step(qs_sim_plant_t* s, const qs_sim_plant_params_t* p, double lam,
                       const double w_cmd[3], double t, double h)
{
  double w0[3];
  double th[3];
  double E[9];
  double R_half[9];
  double R_end[9];
  double a0[3];
  double a1[3];
  double a2[3];
  int i;

  if (p->rate_tau > 0.0) {
    copy3(w0, s->w_act);
  } else {
    copy3(w0, w_cmd);
  }
  rate_integral(w0, w_cmd, p->rate_tau, 0.5 * h, th);
  qs_sim_rodrigues(th, E);
  matmul3(s->R, E, R_half);
  rate_integral(w0, w_cmd, p->rate_tau, h, th);
  qs_sim_rodrigues(th, E);
  matmul3(s->R, E, R_end);

  /* RK4 on (x, v) with a(t) independent of (x, v): Simpson for v, its integral for x. */
  plant_accel(p, lam, s->R, t, a0);
  plant_accel(p, lam, R_half, t + 0.5 * h, a1);
  plant_accel(p, lam, R_end, t + h, a2);
  for (i = 0; i < 3; ++i) {
    s->x[i] += h * s->v[i] + h * h / 6.0 * (a0[i] + 2.0 * a1[i]);
    s->v[i] += h / 6.0 * (a0[i] + 4.0 * a1[i] + a2[i]);
  }
  reorthonormalise(R_end);
  memcpy(s->R, R_end, sizeof R_end);
  if (p->rate_tau > 0.0) {
    const double decay = exp(-h / p->rate_tau);
    for (i = 0; i < 3; ++i) {
      s->w_act[i] = w_cmd[i] + (w0[i] - w_cmd[i]) * decay;
    }
  } else {
    copy3(s->w_act, w_cmd);
  }
}

/* ---- master device ----------------------------------------------------------------- */
static double wall_force(const qs_sim_device_params_t* p, int i, double q, double qd,
                         int* contact)
{
  const double lim = p->q_lim[i];
  if (q > lim) {
    *contact = 1;
    return -p->wall_k * (q - lim) - p->wall_b * qd;
  }
  if (q < -lim) {
    *contact = 1;
    return -p->wall_k * (q + lim) - p->wall_b * qd;
  }
  return 0.0;
}

static double wall_energy(const qs_sim_device_params_t* p, const double q[3])
{
  double e = 0.0;
  int i;
  for (i = 0; i < 3; ++i) {
    double pen = 0.0;
    if (q[i] > p->q_lim[i]) {
      pen = q[i] - p->q_lim[i];
    } else if (q[i] < -p->q_lim[i]) {
      pen = q[i] + p->q_lim[i];
    }
    e += 0.5 * p->wall_k * pen * pen;
  }
  return e;
}

void qs_sim_device_step(qs_sim_device_t* s, const qs_sim_device_params_t* p,
                        const double force[3], double h)
{
  int i;
  int contact = 0;
  for (i = 0; i < 3; ++i) {
    /* axes are decoupled: RK4 per axis on (q, qd) */
    const double M = p->M[i];
    const double D = p->D[i];
    const double F = force[i];
    const double q = s->q[i];
    const double v = s->qd[i];
    double k1q;
    double k1v;
    double k2q;
    double k2v;
    double k3q;
    double k3v;
    double k4q;
    double k4v;
    k1q = v;
    k1v = (F - D * v + wall_force(p, i, q, v, &contact)) / M;
    k2q = v + 0.5 * h * k1v;
    k2v = (F - D * k2q + wall_force(p, i, q + 0.5 * h * k1q, k2q, &contact)) / M;
    k3q = v + 0.5 * h * k2v;
    k3v = (F - D * k3q + wall_force(p, i, q + 0.5 * h * k2q, k3q, &contact)) / M;
    k4q = v + h * k3v;
    k4v = (F - D * k4q + wall_force(p, i, q + h * k3q, k4q, &contact)) / M;
    s->q[i] = q + h / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
    s->qd[i] = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
  }
}

/* ---- tracking reference ------------------------------------------------------------ */
void qs_sim_reference(int32_t traj, const double c[3], double r, double w, double t, double xd[3],
                      double d1[3], double d2[3], double d3[3])
{
  const double s1 = sin(w * t);
  const double c1 = cos(w * t);
  int i;
  for (i = 0; i < 3; ++i) {
    xd[i] = c[i];
    d1[i] = d2[i] = d3[i] = 0.0;
  }
  if (traj == QS_SIM_TRAJ_FIGURE8) {
    const double s2 = sin(2.0 * w * t);
    const double c2 = cos(2.0 * w * t);
    xd[0] += r * s1;
    d1[0] = r * w * c1;
    d2[0] = -r * w * w * s1;
    d3[0] = -r * w * w * w * c1;
    xd[1] += 0.5 * r * s2;
    d1[1] = r * w * c2;
    d2[1] = -2.0 * r * w * w * s2;
    d3[1] = -4.0 * r * w * w * w * c2;
  } else {
    xd[0] += r * c1;
    xd[1] += r * s1;
    d1[0] = -r * w * s1;
    d1[1] = r * w * c1;
    d2[0] = -r * w * w * c1;
    d2[1] = -r * w * w * s1;
    d3[0] = r * w * w * w * s1;
    d3[1] = -r * w * w * w * c1;
  }
}

/* ---- helpers of the run ------------------------------------------------------------ */
typedef struct {
  int64_t sample_tick;
  int64_t ready_tick;
  double x[3];
  double v[3];
  double R[9];
} qs_sim_meas_t;

static void mocap_sample(const qs_sim_config_t* c, qs_sim_rng_t* rng, const qs_sim_plant_t* pl,
                         int64_t n, qs_sim_meas_t* m)
{
  double th[3];
  double E[9];
  int i;
  m->sample_tick = n;
  m->ready_tick = n + c->mocap_latency;
  for (i = 0; i < 3; ++i) {
    m->x[i] = pl->x[i] + c->mocap_sigma_x * rng_normal(rng);
  }
  for (i = 0; i < 3; ++i) {
    m->v[i] = pl->v[i] + c->mocap_sigma_v * rng_normal(rng);
  }
  for (i = 0; i < 3; ++i) {
    th[i] = c->mocap_sigma_att * rng_normal(rng);
  }
  qs_sim_rodrigues(th, E);
  matmul3(pl->R, E, m->R);
  reorthonormalise(m->R);
}

/* min_j (|p - p_o,j| - r_in,j) over the n configured obstacles, active or not (gain 0 still
 * has a surface the VP must not cross: quadstep.sim.claims.obstacle_levels).  HUGE_VAL if
 * none. */
static double clearance(const qs_onboard_config_t* ob, int32_t n, const double p[3])
{
  double best = HUGE_VAL;
  int j;
  for (j = 0; j < n; ++j) {
    const qs_obstacle_t* o = &ob->obstacles[j];
    double d[3];
    double dist;
    int i;
    for (i = 0; i < 3; ++i) {
      d[i] = p[i] - (double)o->position[i];
    }
    dist = sqrt(dot3(d, d)) - (double)o->r_in;
    if (dist < best) {
      best = dist;
    }
  }
  return best;
}

/* Stored energy of the device and the couplings of (19) with set-point ybar: kinetic,
 * walls, K1 spring, K spring. */
static double device_energy(const qs_sim_config_t* c, const qs_sim_device_t* d,
                            const double ybar[3])
{
  double e = wall_energy(&c->device, d->q);
  int i;
  for (i = 0; i < 3; ++i) {
    const double dq = d->q[i] - ybar[i];
    e += 0.5 * c->device.M[i] * d->qd[i] * d->qd[i];
    e += 0.5 * (double)c->master.K1[i] * d->q[i] * d->q[i];
    e += 0.5 * (double)c->master.K[i] * dq * dq;
  }
  return e;
}

static void to_real(qs_real* dst, const double* src, int n)
{
  int i;
  for (i = 0; i < n; ++i) {
    dst[i] = (qs_real)src[i];
  }
}

static void to_double(double* dst, const qs_real* src, int n)
{
  int i;
  for (i = 0; i < n; ++i) {
    dst[i] = (double)src[i];
  }
}

/* tau = qs_master(q, qdot, ybar, B, K1, K) of (19): the PSPM-off path. */
static int raw_master(const qs_master_config_t* m, const qs_real q[3], const qs_real qd[3],
                      const qs_real ybar[3], qs_real tau[3])
{
  const qs_real* arg[QS_SIM_NZ(QS_SIM_GENM(QS_MASTER, SZ_ARG))];
  qs_real* res[QS_SIM_NZ(QS_SIM_GENM(QS_MASTER, SZ_RES))];
  casadi_int iw[QS_SIM_NZ(QS_SIM_GENM(QS_MASTER, SZ_IW))];
  qs_real w[QS_SIM_NZ(QS_SIM_GENM(QS_MASTER, SZ_W))];
  memset((void*)arg, 0, sizeof arg);
  memset((void*)res, 0, sizeof res);
  arg[QS_SIM_GENM(QS_MASTER, ARG_Q)] = q;
  arg[QS_SIM_GENM(QS_MASTER, ARG_QDOT)] = qd;
  arg[QS_SIM_GENM(QS_MASTER, ARG_YBAR)] = ybar;
  arg[QS_SIM_GENM(QS_MASTER, ARG_B)] = m->B;
  arg[QS_SIM_GENM(QS_MASTER, ARG_K1)] = m->K1;
  arg[QS_SIM_GENM(QS_MASTER, ARG_K)] = m->K;
  res[QS_SIM_GENM(QS_MASTER, RES_TAU)] = tau;
  return QS_SIM_GEN(qs_master)(arg, res, iw, w, 0);
}

typedef struct {
  qs_real lamdot;
  qs_real w[3];
  qs_real v_e[3];
} qs_sim_ctrl_out_t;

static int controller(const qs_real x[3], const qs_real xd_[3], const qs_real R[9], qs_real lam,
                      const qs_real ref[12], const qs_real gains[7], qs_sim_ctrl_out_t* o)
{
  const qs_real* arg[QS_SIM_NZ(QS_SIM_GENM(QS_CONTROLLER, SZ_ARG))];
  qs_real* res[QS_SIM_NZ(QS_SIM_GENM(QS_CONTROLLER, SZ_RES))];
  casadi_int iw[QS_SIM_NZ(QS_SIM_GENM(QS_CONTROLLER, SZ_IW))];
  qs_real w[QS_SIM_NZ(QS_SIM_GENM(QS_CONTROLLER, SZ_W))];
  qs_real w3 = (qs_real)0;
  memset((void*)arg, 0, sizeof arg);
  memset((void*)res, 0, sizeof res);
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_X)] = x;
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_XDOT)] = xd_;
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_R)] = R;
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_LAM)] = &lam;
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_XD)] = &ref[0];
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_XD_DOT)] = &ref[3];
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_XD_DDOT)] = &ref[6];
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_XD_DDDOT)] = &ref[9];
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_W3)] = &w3;
  arg[QS_SIM_GENM(QS_CONTROLLER, ARG_GAINS)] = gains;
  res[QS_SIM_GENM(QS_CONTROLLER, RES_LAMDOT)] = &o->lamdot;
  res[QS_SIM_GENM(QS_CONTROLLER, RES_W)] = o->w;
  res[QS_SIM_GENM(QS_CONTROLLER, RES_V_E)] = o->v_e;
  return QS_SIM_GEN(qs_controller)(arg, res, iw, w, 0);
}

static void result_init(qs_sim_result_t* r)
{
  memset(r, 0, sizeof *r);
  r->vp_clear_min = HUGE_VAL;
  r->uav_clear_min = HUGE_VAL;
  r->lam_min = HUGE_VAL;
  r->lam_max = -HUGE_VAL;
  r->work_min = 0.0;
}

static int check_config(const qs_sim_config_t* c)
{
  int64_t s;
  if (!(c->dt > 0.0 && c->n_ticks >= 0 && c->control_div >= 1 && c->cmd_div >= 1 &&
        c->mocap_div >= 1 && c->mocap_latency >= 0 && c->log_div >= 1 &&
        c->n_obstacles >= 0 && c->n_obstacles <= QS_MAX_OBSTACLES)) {
    return 0;
  }
  if (c->mode != QS_SIM_MODE_TELEOP && c->mode != QS_SIM_MODE_TRACK) {
    return 0;
  }
  if ((int64_t)c->mocap_latency / c->mocap_div + 2 > QS_SIM_MOCAP_RING) {
    return 0;
  }
  if (!(c->plant.m > 0.0 && c->plant.rate_tau >= 0.0 && c->plant.n_gusts >= 0 &&
        c->plant.n_gusts <= QS_SIM_MAX_GUSTS)) {
    return 0;
  }
  if (c->log_rows < 0 || (c->log_rows > 0 && c->log == NULL)) {
    return 0;
  }
  if (c->mode == QS_SIM_MODE_TRACK) {
    return 1;
  }
  for (s = 0; s < 3; ++s) {
    if (!(c->device.M[s] > 0.0 && c->device.D[s] >= 0.0 && c->device.q_lim[s] > 0.0)) {
      return 0;
    }
  }
  if (!(c->move_time >= 0.0)) {
    return 0;
  }
  if (c->n_segments < 1 || c->seg_tick == NULL || c->seg_mode == NULL || c->seg_q == NULL ||
      c->seg_tick[0] != 0) {
    return 0;
  }
  for (s = 1; s < c->n_segments; ++s) {
    if (c->seg_tick[s] <= c->seg_tick[s - 1]) {
      return 0;
    }
  }
  if (c->n_cmd < (c->n_ticks + c->cmd_div - 1) / c->cmd_div || c->cmd_q == NULL) {
    return 0;
  }
  if (c->n_fb < (c->n_ticks + c->control_div - 1) / c->control_div || c->fb_y == NULL) {
    return 0;
  }
  if ((c->n_cmd_arr > 0 && (c->cmd_arr_packet == NULL || c->cmd_arr_tick == NULL)) ||
      (c->n_fb_arr > 0 && (c->fb_arr_packet == NULL || c->fb_arr_tick == NULL))) {
    return 0;
  }
  return 1;
}

/* An arrival of packet `pkt` at tick n: sent (index below the number sent) strictly before. */
static int arrival_ok(int64_t pkt, int64_t sent, int64_t div, int64_t n)
{
  return pkt >= 0 && pkt < sent && pkt * div < n;
}

int qs_sim_run(const qs_sim_config_t* c, qs_sim_result_t* res)
{
  qs_sim_result_t dummy;
  qs_sim_result_t* r = (res != NULL) ? res : &dummy;
  qs_onboard_t ob;
  qs_master_t ms;
  qs_onboard_output_t out;
  qs_sim_plant_t pl;
  qs_sim_device_t dev;
  qs_sim_rng_t rng;
  qs_sim_meas_t ring[QS_SIM_MOCAP_RING];
  int64_t ring_head = 0; /* next slot to write */
  int64_t ring_count = 0;
  qs_sim_meas_t meas;    /* newest available sample used by the onboard */
  const int64_t ring_n = QS_SIM_MOCAP_RING;
  const double dt = (c != NULL) ? c->dt : 0.0;
  const double dtc = (c != NULL) ? c->dt * (double)c->control_div : 0.0;
  int64_t n;
  int64_t cmd_i = 0;
  int64_t fb_i = 0;
  int64_t seg = 0;
  double intent_from[3] = {0.0, 0.0, 0.0}; /* intent at the start of the current segment */
  double intent_now[3] = {0.0, 0.0, 0.0};
  int64_t log_row = 0;
  uint64_t fb_last_seq = 0;
  int fb_have = 0;
  double lam_hold;
  double w_hold[3] = {0.0, 0.0, 0.0};
  double v_e_hold[3] = {0.0, 0.0, 0.0};
  double y_sent[3] = {0.0, 0.0, 0.0};
  double y_recv[3];
  double p_log[3];
  double qbar_log[3] = {0.0, 0.0, 0.0}; /* the filter state at t_n (before the step) */
  double pdot_log[3] = {0.0, 0.0, 0.0};
  double phi_log = 0.0;
  double work = 0.0;
  uint32_t ob_flags = 0;
  qs_real lam_track = (qs_real)0;
  qs_real gains_r[7];
  int i;

  result_init(r);
  if (c == NULL || !check_config(c)) {
    r->status = QS_SIM_ERR_ARG;
    return r->status;
  }

  /* plant */
  memset(&pl, 0, sizeof pl);
  copy3(pl.x, c->x0);
  copy3(pl.v, c->v0);
  memcpy(pl.R, c->R0, sizeof pl.R);
  rng_seed(&rng, c->seed);

  /* mocap: the sample of the (resting) initial state is available from tick 0 */
  mocap_sample(c, &rng, &pl, 0, &meas);
  meas.ready_tick = 0;
  meas.sample_tick = -(int64_t)c->mocap_latency;

  /* runtimes */
  memset(&dev, 0, sizeof dev);
  memset(&out, 0, sizeof out);
  to_real(gains_r, c->gains, 7);
  lam_hold = c->plant.m * c->plant.g;
  copy3(p_log, c->x0);
  if (c->mode == QS_SIM_MODE_TELEOP) {
    qs_real x0r[3];
    qs_real v0r[3];
    qs_real R0r[9];
    int st;
    to_real(x0r, c->x0, 3);
    to_real(v0r, c->v0, 3);
    to_real(R0r, c->R0, 9);
    st = qs_onboard_init(&ob, &c->onboard, x0r, v0r, R0r);
    if (st != QS_OK) {
      r->init_status = st;
      r->status = QS_SIM_ERR_ONBOARD_INIT;
      return r->status;
    }
    st = qs_master_init(&ms, &c->master);
    if (st != QS_OK) {
      r->init_status = st;
      r->status = QS_SIM_ERR_MASTER_INIT;
      return r->status;
    }
    lam_hold = (double)ob.lam;
    to_double(dev.q, c->master.q0, 3);
    to_double(y_recv, c->master.q0, 3);
  } else {
    /* tracking: lambda(0) = (R0 e3)^T v(0), v(0) = -m xd_ddot + m g e3 + b e_dot + k e (3) */
    double xd[3];
    double d1[3];
    double d2[3];
    double d3[3];
    double v0[3];
    memset(&ob, 0, sizeof ob);
    memset(&ms, 0, sizeof ms);
    qs_sim_reference(c->traj, c->traj_center, c->traj_radius, c->traj_omega, 0.0, xd, d1, d2, d3);
    for (i = 0; i < 3; ++i) {
      v0[i] = -c->gains[0] * d2[i] + c->gains[2] * (c->v0[i] - d1[i]) +
              c->gains[3] * (c->x0[i] - xd[i]);
    }
    v0[2] += c->gains[0] * c->gains[1];
    lam_track = (qs_real)(c->R0[6] * v0[0] + c->R0[7] * v0[1] + c->R0[8] * v0[2]);
    lam_hold = (double)lam_track;
    y_recv[0] = y_recv[1] = y_recv[2] = 0.0;
  }
  r->E_dev0 = (c->mode == QS_SIM_MODE_TELEOP) ? device_energy(c, &dev, y_recv) : 0.0;

  for (n = 0; n < c->n_ticks; ++n) {
    const double t = (double)n * dt;
    double f_h[3] = {0.0, 0.0, 0.0};
    double tau[3] = {0.0, 0.0, 0.0};
    double q_intent[3] = {0.0, 0.0, 0.0};
    double ybar_log[3] = {0.0, 0.0, 0.0};
    double E_log = 0.0; /* the reservoir with ybar_log: before this tick's feedback */
    double q_prev[3];
    int32_t hmode = QS_SIM_HUMAN_FREE;
    uint32_t m_flags = 0;

    /* 1. motion capture */
    if (n % c->mocap_div == 0) {
      mocap_sample(c, &rng, &pl, n, &ring[ring_head]);
      ring_head = (ring_head + 1) % ring_n;
      if (ring_count < ring_n) {
        ++ring_count;
      }
      ++r->mocap_samples;
    }

    if (c->mode == QS_SIM_MODE_TELEOP) {
      /* 2. onboard arrivals */
      while (cmd_i < c->n_cmd_arr && c->cmd_arr_tick[cmd_i] <= n) {
        const int64_t pkt = c->cmd_arr_packet[cmd_i];
        qs_real qr[3];
        int st;
        if (c->cmd_arr_tick[cmd_i] < n || !arrival_ok(pkt, r->cmd_sent, c->cmd_div, n)) {
          r->status = QS_SIM_ERR_SCHEDULE;
          r->ticks_run = n;
          return r->status;
        }
        to_real(qr, &c->cmd_q[3 * pkt], 3);
        /* stamped with the onboard's step clock read at reception (qs_runtime.h) */
        st = qs_onboard_on_command(&ob, qr, (uint64_t)(pkt + 1), ob.time);
        if (c->cmd_arr_status != NULL) {
          c->cmd_arr_status[cmd_i] = st;
        }
        ++r->cmd_delivered;
        if (st == QS_OK) {
          ++r->cmd_accepted;
        } else if (st == QS_ERR_STALE) {
          ++r->cmd_stale;
        }
        ++cmd_i;
      }
    }

    /* 3. onboard / controller step */
    if (n % c->control_div == 0) {
      int64_t k;
      /* newest sample available at tick n */
      for (k = 0; k < ring_count; ++k) {
        const qs_sim_meas_t* m = &ring[(ring_head - 1 - k + 2 * ring_n) % ring_n];
        if (m->ready_tick <= n) {
          if (m->sample_tick > meas.sample_tick) {
            meas = *m;
          }
          break;
        }
      }
      if (c->mode == QS_SIM_MODE_TELEOP) {
        qs_real xr[3];
        qs_real vr[3];
        qs_real Rr[9];
        int st;
        to_real(xr, meas.x, 3);
        to_real(vr, meas.v, 3);
        to_real(Rr, meas.R, 9);
        to_double(qbar_log, ob.qbar, 3); /* row values are at t_n, as p, pdot, phi */
        st = qs_onboard_step(&ob, xr, vr, Rr, (qs_real)dtc, &out);
        ++r->onboard_steps;
        if (st != QS_OK) {
          ++r->onboard_faults;
        }
        ob_flags = out.flags;
        if (out.flags & QS_FLAG_LAW_INVALID) {
          ++r->law_invalid_steps;
        }
        if (out.flags & QS_FLAG_VP_STEP_LIMITED) {
          ++r->vp_limited_steps;
        }
        if (out.flags & QS_FLAG_LINK_TIMEOUT) {
          ++r->timeout_steps;
        }
        lam_hold = (double)out.lam;
        to_double(w_hold, out.w, 3);
        to_double(v_e_hold, out.v_e, 3);
        to_double(y_sent, out.y, 3);
        to_double(p_log, out.p, 3);
        to_double(pdot_log, out.pdot, 3);
        phi_log = (double)out.phi;
        k = n / c->control_div; /* packet index of this y(k) */
        copy3(&c->fb_y[3 * k], y_sent);
        if (c->fb_send_tick != NULL) {
          c->fb_send_tick[k] = n;
        }
        r->fb_sent = k + 1;
      } else {
        double ref[12];
        qs_real refr[12];
        qs_real xr[3];
        qs_real vr[3];
        qs_real Rr[9];
        qs_sim_ctrl_out_t co;
        qs_sim_reference(c->traj, c->traj_center, c->traj_radius, c->traj_omega, t, &ref[0],
                         &ref[3], &ref[6], &ref[9]);
        to_real(refr, ref, 12);
        to_real(xr, meas.x, 3);
        to_real(vr, meas.v, 3);
        to_real(Rr, meas.R, 9);
        controller(xr, vr, Rr, lam_track, refr, gains_r, &co);
        ++r->onboard_steps;
        lam_hold = (double)lam_track; /* the thrust the rates were computed for */
        to_double(w_hold, co.w, 3);
        to_double(v_e_hold, co.v_e, 3);
        copy3(p_log, &ref[0]);
        copy3(pdot_log, &ref[3]);
        lam_track = (qs_real)(lam_track + co.lamdot * (qs_real)dtc); /* forward Euler */
        if (!(finite_n(w_hold, 3) && lam_hold - lam_hold == 0.0)) {
          ++r->onboard_faults;
        }
      }
    }

    if (c->mode == QS_SIM_MODE_TELEOP) {
      qs_real qr[3];
      qs_real qdr[3];
      qs_real taur[3];
      /* 4. human */
      while (seg + 1 < c->n_segments && c->seg_tick[seg + 1] <= n) {
        ++seg;
        copy3(intent_from, intent_now);
      }
      if (c->seg_mode[seg] != QS_SIM_HUMAN_IMPEDANCE) {
        /* no intent of its own: a later impedance segment starts from where the hand is */
        copy3(intent_from, dev.q);
      }
      hmode = c->seg_mode[seg];
      {
        /* minimum-jerk move of the intent: s = 10 u^3 - 15 u^4 + 6 u^5 */
        const double u = (c->move_time > 0.0)
                             ? ((double)(n - c->seg_tick[seg]) * dt) / c->move_time
                             : 1.0;
        const double sh = (u >= 1.0) ? 1.0 : u * u * u * (10.0 + u * (-15.0 + 6.0 * u));
        for (i = 0; i < 3; ++i) {
          intent_now[i] = intent_from[i] + (c->seg_q[3 * seg + i] - intent_from[i]) * sh;
        }
        if (c->seg_mode[seg] != QS_SIM_HUMAN_IMPEDANCE) {
          copy3(intent_now, dev.q);
        } else if (n == 0 && seg == 0) {
          copy3(intent_now, &c->seg_q[0]); /* the first segment holds from the start */
          copy3(intent_from, intent_now);
        }
      }
      copy3(q_intent, intent_now);
      for (i = 0; i < 3; ++i) {
        if (hmode == QS_SIM_HUMAN_IMPEDANCE) {
          f_h[i] = c->K_h[i] * (q_intent[i] - dev.q[i]) - c->B_h[i] * dev.qd[i];
        } else if (hmode == QS_SIM_HUMAN_DAMPER) {
          f_h[i] = -c->B_adv[i] * dev.qd[i];
        } else {
          f_h[i] = 0.0;
        }
      }

      /* 5. master: tau of (19), then this tick's feedback */
      to_real(qr, dev.q, 3);
      to_real(qdr, dev.qd, 3);
      qs_master_step(&ms, qr, qdr, (qs_real)dt, taur);
      if (c->pspm_off) {
        qs_real yr[3];
        to_real(yr, y_recv, 3);
        if (raw_master(&c->master, qr, qdr, yr, taur) != 0) {
          taur[0] = taur[1] = taur[2] = (qs_real)0;
        }
      }
      to_double(tau, taur, 3);
      {
        int sat = 0;
        for (i = 0; i < 3; ++i) {
          if (tau[i] > c->tau_max[i]) {
            tau[i] = c->tau_max[i];
            sat = 1;
          } else if (tau[i] < -c->tau_max[i]) {
            tau[i] = -c->tau_max[i];
            sat = 1;
          }
        }
        r->tau_saturated_ticks += sat;
      }
      if (c->pspm_off) {
        copy3(ybar_log, y_recv); /* the set-position tau used */
      } else {
        to_double(ybar_log, ms.ybar, 3);
      }
      E_log = (double)ms.E;
      while (fb_i < c->n_fb_arr && c->fb_arr_tick[fb_i] <= n) {
        const int64_t pkt = c->fb_arr_packet[fb_i];
        const uint64_t seq = (uint64_t)(pkt + 1);
        int32_t status;
        if (c->fb_arr_tick[fb_i] < n || !arrival_ok(pkt, r->fb_sent, c->control_div, n)) {
          r->status = QS_SIM_ERR_SCHEDULE;
          r->ticks_run = n;
          return r->status;
        }
        ++r->fb_delivered;
        if (fb_have && seq <= fb_last_seq) {
          status = QS_SIM_FB_STALE;
          ++r->fb_stale;
        } else {
          qs_real yr[3];
          int st;
          to_real(yr, &c->fb_y[3 * pkt], 3);
          st = qs_master_on_feedback(&ms, yr, ms.time); /* master clock at reception */
          if (st == QS_OK) {
            status = QS_SIM_FB_ACCEPTED;
            fb_have = 1;
            fb_last_seq = seq;
            copy3(y_recv, &c->fb_y[3 * pkt]);
            ++r->fb_accepted;
          } else {
            status = st;
            ++r->fb_errors;
          }
        }
        if (c->fb_arr_status != NULL) {
          c->fb_arr_status[fb_i] = status;
        }
        ++fb_i;
      }
      m_flags = ms.flags;
      /* q packet */
      if (n % c->cmd_div == 0) {
        const int64_t k = n / c->cmd_div;
        copy3(&c->cmd_q[3 * k], dev.q);
        if (c->cmd_send_tick != NULL) {
          c->cmd_send_tick[k] = n;
        }
        r->cmd_sent = k + 1;
      }
    }

    /* bookkeeping and log at t_n */
    {
      const double vpc = clearance(&c->onboard, c->n_obstacles, p_log);
      const double uavc = clearance(&c->onboard, c->n_obstacles, pl.x);
      if (c->mode == QS_SIM_MODE_TELEOP) {
        if (vpc < r->vp_clear_min) {
          r->vp_clear_min = vpc;
        }
        if (uavc < r->uav_clear_min) {
          r->uav_clear_min = uavc;
        }
      }
      if (lam_hold < r->lam_min) {
        r->lam_min = lam_hold;
      }
      if (lam_hold > r->lam_max) {
        r->lam_max = lam_hold;
      }
      if (log_row < c->log_rows && n % c->log_div == 0) {
        double* row = &c->log[log_row * QS_SIM_N_COLS];
        double delta[3];
        qs_sim_disturbance(&c->plant, t, delta);
        row[O_T] = t;
        copy3(&row[O_X], pl.x);
        copy3(&row[O_XDOT], pl.v);
        memcpy(&row[O_R], pl.R, sizeof pl.R);
        copy3(&row[O_W_ACT], pl.w_act);
        row[O_LAM] = lam_hold;
        copy3(&row[O_W], w_hold);
        copy3(&row[O_V_E], v_e_hold);
        copy3(&row[O_P], p_log);
        copy3(&row[O_PDOT], pdot_log);
        row[O_PHI] = phi_log;
        row[O_VP_CLEAR] = vpc;
        row[O_UAV_CLEAR] = uavc;
        copy3(&row[O_Y], y_sent);
        copy3(&row[O_Q], dev.q);
        copy3(&row[O_QDOT], dev.qd);
        copy3(&row[O_F_H], f_h);
        copy3(&row[O_TAU], tau);
        copy3(&row[O_YBAR], ybar_log);
        copy3(&row[O_Y_RECV], y_recv);
        row[O_E] = (c->mode == QS_SIM_MODE_TELEOP) ? E_log : 0.0;
        row[O_WORK] = work;
        row[O_E_DEV] = (c->mode == QS_SIM_MODE_TELEOP) ? device_energy(c, &dev, ybar_log) : 0.0;
        copy3(&row[O_Q_INTENT], q_intent);
        copy3(&row[O_DELTA], delta);
        copy3(&row[O_X_MEAS], meas.x);
        copy3(&row[O_XDOT_MEAS], meas.v);
        memcpy(&row[O_R_MEAS], meas.R, sizeof meas.R);
        row[O_MEAS_TICK] = (double)meas.sample_tick;
        if (c->mode == QS_SIM_MODE_TELEOP) {
          to_double(&row[O_Q_USED], ob.q_used, 3);
          copy3(&row[O_QBAR], qbar_log);
        } else {
          row[O_Q_USED] = row[O_Q_USED + 1] = row[O_Q_USED + 2] = 0.0;
          row[O_QBAR] = row[O_QBAR + 1] = row[O_QBAR + 2] = 0.0;
        }
        row[O_OB_FLAGS] = (double)ob_flags;
        row[O_M_FLAGS] = (double)m_flags;
        row[O_HUMAN_MODE] = (double)hmode;
        ++log_row;
        r->log_rows_written = log_row;
      }
    }

    /* 7. integrate device and plant over the tick */
    if (c->mode == QS_SIM_MODE_TELEOP) {
      double force[3];
      int wall = 0;
      copy3(q_prev, dev.q);
      for (i = 0; i < 3; ++i) {
        force[i] = tau[i] + f_h[i];
        if (dev.q[i] > c->device.q_lim[i] || dev.q[i] < -c->device.q_lim[i]) {
          wall = 1;
        }
      }
      r->wall_ticks += wall;
      qs_sim_device_step(&dev, &c->device, force, dt);
      work += f_h[0] * (dev.q[0] - q_prev[0]) + f_h[1] * (dev.q[1] - q_prev[1]) +
              f_h[2] * (dev.q[2] - q_prev[2]);
      if (work < r->work_min) {
        r->work_min = work;
      }
      if (!(finite_n(dev.q, 3) && finite_n(dev.qd, 3))) {
        r->status = QS_SIM_ERR_DIVERGED;
        r->ticks_run = n + 1;
        return r->status;
      }
    }
    qs_sim_plant_step(&pl, &c->plant, lam_hold, w_hold, t, dt);
    if (!(finite_n(pl.x, 3) && finite_n(pl.v, 3) && finite_n(pl.R, 9))) {
      r->status = QS_SIM_ERR_DIVERGED;
      r->ticks_run = n + 1;
      return r->status;
    }
  }
  r->ticks_run = c->n_ticks;
  r->work_final = work;
  if (c->mode == QS_SIM_MODE_TELEOP) {
    r->pspm_feedbacks = ms.feedbacks;
    r->pspm_projections = ms.projections;
    r->pspm_discarded = (double)ms.discarded;
    r->E_final = (double)ms.E;
  }
  r->status = QS_SIM_OK;
  return r->status;
}
