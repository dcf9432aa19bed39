/*
 * qs_sim.h -- quadstep software-in-the-loop simulation core (C99).
 *
 * One call, qs_sim_run(), simulates N ticks of the plant period dt (e.g. 1 ms) of the
 * paper's closed loop ("Backstepping Control of Quadrotor-Type UAVs and Its Application to
 * Teleoperation over the Internet", Sec. 4, Fig. 1):
 *
 *   human (impedance / adversarial)  ->  master device  M qdd + D qd = tau + f_h
 *   master runtime (firmware_c: (19) + PSPM), haptic loop every tick
 *   network both ways: arrival schedules drawn in Python (sim/network.py), replayed here
 *   onboard runtime (firmware_c: (11)-(14), (8)-(10), (18)) every control_div ticks
 *   motion capture (rate, latency, Gaussian noise)  <-  plant (1)-(2) every tick
 *
 * or, in tracking mode, the generated qs_controller on a smooth reference (Theorem 1).
 *
 * The simulation models (plant, device, human, mocap, network replay) are double; the
 * firmware runtime is called in its own precision (qs_real: float in the flight build).
 * Nothing is allocated: every buffer is provided by the caller (Python, numpy).
 * All state lives on the stack of qs_sim_run; the functions are reentrant.
 */
#ifndef QS_SIM_H
#define QS_SIM_H

#include <stdint.h>

#include "qs_runtime.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ---- sizes ------------------------------------------------------------------------- */
#define QS_SIM_MAX_GUSTS 16    /* sinusoidal gust components of delta(t) */
#define QS_SIM_MOCAP_RING 64   /* motion-capture samples in flight (latency buffer) */

/* ---- modes ------------------------------------------------------------------------- */
#define QS_SIM_MODE_TELEOP 0   /* onboard + master runtimes, network, device, human */
#define QS_SIM_MODE_TRACK 1    /* generated qs_controller on an analytic reference */

#define QS_SIM_HUMAN_IMPEDANCE 0 /* f_h = K_h (q_intent - q) - B_h qdot */
#define QS_SIM_HUMAN_DAMPER 1    /* f_h = -B_adv qdot (absorbs energy: adversarial) */
#define QS_SIM_HUMAN_FREE 2      /* f_h = 0 (hands off) */

#define QS_SIM_TRAJ_CIRCLE 0     /* c + r (cos wt, sin wt, 0) */
#define QS_SIM_TRAJ_FIGURE8 1    /* c + r (sin wt, sin(2wt)/2, 0) */

/* ---- status ------------------------------------------------------------------------ */
#define QS_SIM_OK 0
#define QS_SIM_ERR_ARG (-1)          /* a configuration value or buffer is invalid */
#define QS_SIM_ERR_ONBOARD_INIT (-2) /* qs_onboard_init refused (init_status has its code) */
#define QS_SIM_ERR_MASTER_INIT (-3)  /* qs_master_init refused (init_status has its code) */
#define QS_SIM_ERR_SCHEDULE (-4)     /* an arrival before its send, out of order or out of range */
#define QS_SIM_ERR_DIVERGED (-5)     /* the plant or device state became non-finite */

/* Status of one arrival at the master (fb_arr_status); the onboard side records the
 * qs_onboard_on_command status (QS_OK, QS_ERR_STALE, ...). */
#define QS_SIM_FB_ACCEPTED 0
#define QS_SIM_FB_STALE 1            /* seq not newer than the last accepted: dropped */

/* ---- plant (1)-(2) ------------------------------------------------------------------- */
typedef struct {
  double x[3];     /* m, position (NED) */
  double v[3];     /* m/s, velocity */
  double R[9];     /* body -> inertial, column-major, on SO(3) */
  double w_act[3]; /* rad/s, actual body rate (the lagged command; = command if rate_tau 0) */
} qs_sim_plant_t;

typedef struct {
  double m;        /* kg */
  double g;        /* m/s^2 */
  double rate_tau; /* s, first-order lag of the inner rate loop (0: w_act = w command) */
  double wind[3];  /* N, constant part of delta in (1) */
  int32_t n_gusts; /* 0..QS_SIM_MAX_GUSTS */
  double gust_omega[QS_SIM_MAX_GUSTS];     /* rad/s */
  double gust_amp[3 * QS_SIM_MAX_GUSTS];   /* N, [3 j + i]: axis i of component j */
  double gust_phase[3 * QS_SIM_MAX_GUSTS]; /* rad */
} qs_sim_plant_params_t;

/* ---- master device ---------------------------------------------------------------- */
typedef struct {
  double q[3];  /* m */
  double qd[3]; /* m/s */
} qs_sim_device_t;

typedef struct {
  double M[3];     /* kg, apparent mass per axis */
  double D[3];     /* N s/m, physical damping (D_device) */
  double q_lim[3]; /* m, workspace half-width: a passive wall beyond |q_i| > q_lim_i */
  double wall_k;   /* N/m, wall spring */
  double wall_b;   /* N s/m, wall damper (only while in contact) */
} qs_sim_device_params_t;

/* ---- one run ----------------------------------------------------------------------- */
typedef struct {
  /* timing: tick dt; onboard every control_div ticks, a master packet every cmd_div,
   * a mocap sample every mocap_div, available mocap_latency ticks later; a log row every
   * log_div ticks (row r is tick r*log_div) */
  double dt;
  int64_t n_ticks;
  int32_t control_div;
  int32_t cmd_div;
  int32_t mocap_div;
  int32_t mocap_latency;
  int32_t log_div;
  int32_t mode;     /* QS_SIM_MODE_* */
  int32_t pspm_off; /* 1: tau from qs_master(q, qdot, y(k) raw) (the firmware master still runs) */
  uint64_t seed;    /* mocap noise */

  /* plant and initial state */
  qs_sim_plant_params_t plant;
  double x0[3];
  double v0[3];
  double R0[9]; /* column-major */

  /* motion capture noise (standard deviations) */
  double mocap_sigma_x;   /* m */
  double mocap_sigma_v;   /* m/s */
  double mocap_sigma_att; /* rad, per axis of a small body-frame rotation */

  /* firmware runtimes (qs_real) */
  qs_onboard_config_t onboard;
  qs_master_config_t master;
  /* the obstacles of the configuration: onboard.obstacles[0 .. n_obstacles - 1], active
   * (gain > 0) or not; the clearances vp_clear / uav_clear are measured to all of them */
  int32_t n_obstacles; /* 0 .. QS_MAX_OBSTACLES */

  /* master device, force saturation of tau */
  qs_sim_device_params_t device;
  double tau_max[3]; /* N, |tau_i| <= tau_max_i */

  /* human: segment s starts at tick seg_tick[s] (seg_tick[0] = 0, increasing) */
  double K_h[3];   /* N/m */
  double B_h[3];   /* N s/m */
  double B_adv[3]; /* N s/m, QS_SIM_HUMAN_DAMPER */
  double move_time; /* s, >= 0: the intent moves from its value at a segment start to the
                       segment's q along a minimum-jerk profile of this duration (0: a step) */
  int64_t n_segments;
  const int64_t* seg_tick;
  const int32_t* seg_mode; /* QS_SIM_HUMAN_* */
  const double* seg_q;     /* m, [3 s + i]: intended position of segment s */

  /* tracking mode: reference and controller gains (m, g, b, k, gamma, alpha, eps) */
  int32_t traj;        /* QS_SIM_TRAJ_* */
  double traj_center[3];
  double traj_radius;  /* m */
  double traj_omega;   /* rad/s */
  double gains[7];

  /* network, master -> onboard: packet i is q(t) at tick i*cmd_div with seq i+1; C writes
   * cmd_q[3 i..] (and cmd_send_tick[i]) when it is sent.  Arrivals sorted by tick (ties in schedule order). */
  int64_t n_cmd;
  double* cmd_q;
  int64_t* cmd_send_tick; /* may be NULL: C writes the send tick of packet i (seq = i + 1) */
  int64_t n_cmd_arr;
  const int64_t* cmd_arr_packet;
  const int64_t* cmd_arr_tick;
  int32_t* cmd_arr_status; /* may be NULL */

  /* network, onboard -> master: packet k is y of onboard step k (tick k*control_div), seq
   * k+1; C writes fb_y[3 k..] */
  int64_t n_fb;
  double* fb_y;
  int64_t* fb_send_tick; /* may be NULL: C writes the send tick of packet k (seq = k + 1) */
  int64_t n_fb_arr;
  const int64_t* fb_arr_packet;
  const int64_t* fb_arr_tick;
  int32_t* fb_arr_status; /* may be NULL */

  /* log: log_rows x qs_sim_log_ncols() doubles, row-major (may be NULL with log_rows 0) */
  int64_t log_rows;
  double* log;
} qs_sim_config_t;

typedef struct {
  int32_t status;      /* QS_SIM_* */
  int32_t init_status; /* qs_onboard_init / qs_master_init status when they refused */
  int64_t ticks_run;
  int64_t log_rows_written;
  int64_t onboard_steps;
  int64_t onboard_faults;   /* steps that returned a safe command */
  int64_t law_invalid_steps; /* steps with QS_FLAG_LAW_INVALID */
  int64_t vp_limited_steps;  /* steps with QS_FLAG_VP_STEP_LIMITED */
  int64_t timeout_steps;     /* steps with QS_FLAG_LINK_TIMEOUT */
  int64_t mocap_samples;
  int64_t cmd_sent;
  int64_t cmd_delivered; /* arrivals handed to qs_onboard_on_command */
  int64_t cmd_accepted;  /* ... that returned QS_OK */
  int64_t cmd_stale;     /* ... QS_ERR_STALE */
  int64_t fb_sent;
  int64_t fb_delivered;
  int64_t fb_accepted;   /* passed the receiver's seq check and qs_master_on_feedback */
  int64_t fb_stale;      /* dropped by the receiver (seq not newer) */
  int64_t fb_errors;     /* qs_master_on_feedback refused */
  int64_t tau_saturated_ticks;
  int64_t wall_ticks;    /* ticks with the device beyond a workspace limit */
  double vp_clear_min;   /* m, min over ticks of min_j (|p - p_o,j| - r_in,j) (HUGE_VAL: none) */
  double uav_clear_min;  /* m, the same for the true UAV position x */
  double lam_min;        /* N, applied thrust */
  double lam_max;
  double work_min;       /* J, min over T of int_0^T f_h' qdot dt */
  double work_final;     /* J */
  double E_dev0;         /* J, initial stored energy of device and couplings */
  int64_t pspm_feedbacks;   /* qs_master_t counters at the end of the run */
  int64_t pspm_projections;
  double pspm_discarded;    /* J, energy cut by the reservoir ceiling */
  double E_final;           /* J, reservoir at the end */
} qs_sim_result_t;

/** Simulate cfg->n_ticks ticks (see the file comment).  Returns QS_SIM_OK or an error
 *  (also in res->status); res is always fully written. */
int qs_sim_run(const qs_sim_config_t* cfg, qs_sim_result_t* res);

/** One plant tick of length h from time t with the held thrust lam (N) and body-rate
 *  command w_cmd (rad/s): translation (1) by RK4 with R(s) = R exp(S(theta(s))) at the
 *  stages (theta = integral of the lagged rate), attitude (2) by that exponential, then one
 *  Newton-Schulz re-orthonormalisation.  The exponential is exact while the rate keeps its
 *  direction over the tick (no lag, rate_tau = 0); with the lag the rate turns within a
 *  tick and the attitude step is second order in h (measured: halving h quarters the
 *  error).  delta(t) from the plant parameters. */
void qs_sim_plant_step(qs_sim_plant_t* s, const qs_sim_plant_params_t* p, double lam,
                       const double w_cmd[3], double t, double h);

/** Disturbance delta(t) of (1): wind + sum_j amp_j sin(omega_j t + phase_j) (N). */
void qs_sim_disturbance(const qs_sim_plant_params_t* p, double t, double delta[3]);

/** exp(S(theta)) (Rodrigues), column-major. */
void qs_sim_rodrigues(const double theta[3], double E[9]);

/** One device tick of length h with the held external force (tau + f_h) by RK4, the
 *  workspace walls evaluated at every stage. */
void qs_sim_device_step(qs_sim_device_t* s, const qs_sim_device_params_t* p,
                        const double force[3], double h);

/** Reference of the tracking mode and its first three derivatives at t. */
void qs_sim_reference(int32_t traj, const double center[3], double radius, double omega,
                      double t, double xd[3], double xd1[3], double xd2[3], double xd3[3]);

/** n standard normal draws of the simulator's generator (xoshiro256** seeded by splitmix64,
 *  Box-Muller), as the mocap noise uses them. */
void qs_sim_randn(uint64_t seed, double* out, int64_t n);

/* ---- log layout: channels of 1, 3 or 9 consecutive columns ------------------------- */
int qs_sim_log_ncols(void);
int qs_sim_log_nchannels(void);
const char* qs_sim_log_channel_name(int i); /* NULL when out of range */
int qs_sim_log_channel_offset(int i);
int qs_sim_log_channel_width(int i);

#ifdef __cplusplus
}
#endif

#endif /* QS_SIM_H */
