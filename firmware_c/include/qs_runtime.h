/*
 * qs_runtime.h -- quadstep onboard (slave) and master runtime around the generated code.
 *
 * Hand-written C99.  No malloc, no recursion, no mutable globals: all state lives in the
 * caller-owned qs_onboard_t / qs_master_t.  One source builds in float (default, the
 * flight build: links the generated qs_*_f32 functions) or in double (define
 * QS_REAL_DOUBLE=1: links qs_*).
 *
 * Units are SI; vectors are NED (z down); a rotation R (body NED -> inertial NED) is 9
 * numbers in column-major order, as in the generated code.
 *
 * Equations refer to the paper ("Backstepping Control of Quadrotor-Type UAVs and Its
 * Application to Teleoperation over the Internet"); see docs/firmware.md for the
 * discretisation, its error orders and the concurrency contract.
 */
#ifndef QS_RUNTIME_H
#define QS_RUNTIME_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- precision --------------------------------------------------------------------- */
#if defined(QS_REAL_DOUBLE) && QS_REAL_DOUBLE
typedef double qs_real;
#else
typedef float qs_real;
#endif

/* ---- sizes ------------------------------------------------------------------------- */
/** Obstacle slots; equals the obstacle columns of the generated qs_vp (checked at build). */
#define QS_MAX_OBSTACLES 4
/** Upper bound on VP sub-steps per qs_onboard_step (see vp_max_substeps). */
#define QS_VP_MAX_SUBSTEPS 16

/* ---- status codes ------------------------------------------------------------------ */
typedef int qs_status;
#define QS_OK 0
#define QS_ERR_NULL (-1)          /* a required pointer was NULL */
#define QS_ERR_CONFIG (-2)        /* a configuration value is out of range (see qs_status_string) */
#define QS_ERR_INPUT (-3)         /* non-finite input or R not orthonormal: safe command output */
#define QS_ERR_NUMERIC (-4)       /* a computed value was not finite: safe command output */
#define QS_ERR_STALE (-5)         /* on_command: sequence number not newer (ignored, counted) */
/** Gains refused by the derived condition with index i of qs_gain_margins (QS_GAIN_MARGIN_*):
 *  QS_ERR_GAIN(i) = -100 - i.  qs_status_string() names the condition. */
#define QS_ERR_GAIN(i) (-100 - (i))
#define QS_ERR_IS_GAIN(code) ((code) <= -100)

/* ---- flags (qs_onboard_output_t.flags, qs_master_t.flags) ---------------------------- */
#define QS_FLAG_NO_COMMAND        (1u << 0)  /* no master packet accepted yet: q(k) = 0 */
#define QS_FLAG_LINK_TIMEOUT      (1u << 1)  /* link silent > command_timeout: q(k) ramping to 0 */
#define QS_FLAG_THRUST_SATURATED  (1u << 2)  /* lambda clamped at thrust_max (anti-windup) */
#define QS_FLAG_LAMBDA_FLOOR      (1u << 3)  /* lambda clamped at thrust_min = eps_lambda > 0 */
#define QS_FLAG_RATE_SATURATED    (1u << 4)  /* a body rate clamped at rate_max */
#define QS_FLAG_LAW_INVALID       (1u << 5)  /* any saturation: (7) does not hold this step */
#define QS_FLAG_VP_SUBSTEPPED     (1u << 6)  /* the VP step was split near an obstacle */
#define QS_FLAG_VP_STEP_LIMITED   (1u << 7)  /* even sub-stepped the VP would have reached r_in:
                                               the displacement was limited */
#define QS_FLAG_FAULT_INPUT       (1u << 8)  /* non-finite x, xdot, R or dt */
#define QS_FLAG_FAULT_ATTITUDE    (1u << 9)  /* R not orthonormal within orthonormality_tol */
#define QS_FLAG_FAULT_NUMERIC     (1u << 10) /* a computed value was not finite */
#define QS_FLAG_MAILBOX_BUSY      (1u << 11) /* command mailbox kept changing: previous command
                                               used this step */
#define QS_FLAG_PSPM_PROJECTED    (1u << 12) /* master: last y(k) was modulated (constraint active) */
#define QS_FLAG_FAULT (QS_FLAG_FAULT_INPUT | QS_FLAG_FAULT_ATTITUDE | QS_FLAG_FAULT_NUMERIC)

/* ---- onboard (slave) side ---------------------------------------------------------- */

/** Heading law for w3 (not needed for position control, Sec. 3). */
#define QS_HEADING_HOLD 0      /* w3 = -heading_gain * sin(psi - psi_ref) */
#define QS_HEADING_EXTERNAL 1  /* w3 as set by qs_onboard_set_yaw_rate() */

typedef struct {
  qs_real position[3]; /* m, obstacle centre p_o (NED) */
  qs_real r_in;        /* m, > 0: obstacle radius (phi_o unbounded there) */
  qs_real r_out;       /* m, > r_in: influence radius (phi_o = 0 beyond) */
  qs_real gain;        /* m^2/s, >= 0: 0 marks an unused slot */
} qs_obstacle_t;

typedef struct {
  /* Controller gains of (3), (5), (7), validated at init by the generated qs_gain_margins. */
  qs_real m;     /* kg */
  qs_real g;     /* m/s^2 */
  qs_real b;     /* N s/m */
  qs_real k;     /* N/m */
  qs_real gamma; /* (7) */
  qs_real alpha; /* 1/s */
  qs_real eps;   /* 1/s, (6) */
  /* Teleoperation, (11)-(16). */
  qs_real eta;    /* VP velocity per unit of q, > 0 */
  qs_real bp;     /* 1/s, filter (12) b' > 0; k' = b'^2 (critical damping) */
  qs_real epsbar; /* 1/s, V_p weight (validated by qs_gain_margins) */
  qs_obstacle_t obstacles[QS_MAX_OBSTACLES];
  /* Actuator limits. */
  qs_real thrust_min;  /* N, > 0: floor eps_lambda of Theorem 1 */
  qs_real thrust_max;  /* N, > max(thrust_min, m g) */
  qs_real rate_max[3]; /* rad/s, > 0 per body axis */
  /* Link supervision. */
  qs_real command_timeout; /* s, >= 0: silence after which q(k) ramps to zero */
  qs_real command_ramp;    /* s, > 0: duration of that ramp */
  /* Heading. */
  int heading_mode;        /* QS_HEADING_HOLD or QS_HEADING_EXTERNAL */
  qs_real heading_gain;    /* 1/s, >= 0 */
  qs_real heading_ref_cos; /* cos(psi_ref) } a unit vector: no trigonometry on board */
  qs_real heading_ref_sin; /* sin(psi_ref) } */
  /* Numerical safeguards. */
  qs_real orthonormality_tol; /* max |(R^T R - I)_ij| accepted, in (0, 0.1] */
  qs_real vp_step_fraction;   /* (0, 1): max VP displacement per sub-step as a fraction of the
                                 distance to the nearest active r_in */
  int vp_max_substeps;        /* 1 .. QS_VP_MAX_SUBSTEPS */
} qs_onboard_config_t;

/** Single-writer (qs_onboard_on_command) / single-reader (qs_onboard_step) mailbox.
 *  The writer owns every field; the reader only reads, under a sequence lock. */
typedef struct {
  volatile uint32_t generation; /* odd while a write is in progress */
  volatile qs_real q[3];        /* last accepted q(k) */
  volatile qs_real t;           /* its reception time, in the step clock */
  volatile uint64_t seq;        /* its sequence number */
  volatile uint32_t accepted;   /* packets accepted */
  volatile uint32_t ignored;    /* older or duplicate packets ignored */
  volatile int has_command;
} qs_command_mailbox_t;

typedef struct {
  qs_onboard_config_t cfg;
  qs_real time;      /* s, advanced by every qs_onboard_step */
  qs_real lam;       /* N, thrust integrator state */
  qs_real qbar[3];   /* filter (12) output */
  qs_real qbar_dot[3];
  qs_real p[3];      /* VP position (11) */
  qs_real q_used[3]; /* q(k) fed to the filter in the last step (after the timeout ramp) */
  qs_real w3_external;
  uint32_t flags;    /* flags of the last step */
  uint32_t steps;    /* qs_onboard_step calls that completed without fault */
  uint32_t faults;   /* qs_onboard_step calls that returned a safe command */
  qs_command_mailbox_t mailbox;
} qs_onboard_t;

typedef struct {
  qs_real lam;     /* N, thrust command (after limits) */
  qs_real w[3];    /* rad/s, body-rate command (after limits) */
  qs_real y[3];    /* haptic feedback (18) to send to the master */
  qs_real v_e[3];  /* N, control generation error (3) (diagnostic) */
  qs_real p[3];    /* m, VP position used as x_d this step */
  qs_real pdot[3]; /* m/s, its velocity (11) */
  qs_real phi;     /* m^2/s, obstacle potential at p */
  uint32_t flags;  /* QS_FLAG_* */
} qs_onboard_output_t;

/** Validate cfg (ranges, then gains with the generated qs_gain_margins) and start:
 *  p(0) = x0, filter at rest (qbar = qbar_dot = 0), lambda(0) = (R0 e3)^T v(0), the value
 *  that zeroes the component of v_e(0) along R0 e3 (all of v_e(0) when R0 e3 is parallel to
 *  v(0), e.g. level hover).  Returns QS_OK, QS_ERR_NULL, QS_ERR_CONFIG or QS_ERR_GAIN(i).
 *  On error *s is left zeroed.  Not reentrant; call before any other onboard function. */
qs_status qs_onboard_init(qs_onboard_t* s, const qs_onboard_config_t* cfg, const qs_real x0[3],
                          const qs_real xdot0[3], const qs_real R0[9]);

/** A master packet q(k) with sequence number seq arrived at time t (step clock, s).
 *  Accepted only if seq is newer than every accepted one (else QS_ERR_STALE, counted).
 *  Non-finite q or t: QS_ERR_INPUT, ignored and counted.  Concurrency: may run in an
 *  interrupt or another thread concurrently with qs_onboard_step (one writer only); it is
 *  wait-free and touches only s->mailbox. */
qs_status qs_onboard_on_command(qs_onboard_t* s, const qs_real q[3], uint64_t seq, qs_real t);

/** Yaw-rate command used when heading_mode == QS_HEADING_EXTERNAL (rad/s). */
qs_status qs_onboard_set_yaw_rate(qs_onboard_t* s, qs_real w3);

/** One control period of length dt (s, > 0): exact filter step (12), VP integration (11),
 *  controller (8)-(10), lambda integration, limits, haptic feedback (18).  Measured x (m),
 *  xdot (m/s), R (column-major).  On non-finite input or non-orthonormal R, returns
 *  QS_ERR_INPUT and a safe command (lambda = m g clamped to the limits, w = 0, y = 0)
 *  without advancing the state; QS_ERR_NUMERIC likewise if a computed value is not finite.
 *  out is always fully written and never contains NaN. */
qs_status qs_onboard_step(qs_onboard_t* s, const qs_real x[3], const qs_real xdot[3],
                          const qs_real R[9], qs_real dt, qs_onboard_output_t* out);

/* ---- master side ------------------------------------------------------------------- */

typedef struct {
  qs_real B[3];   /* N s/m, > 0: damping of (19) (also D_min of PSPM) */
  qs_real K1[3];  /* N/m, > 0 */
  qs_real K[3];   /* N/m, > 0 */
  qs_real E0;     /* J, >= 0: initial reservoir */
  qs_real E_max;  /* J, >= E0: reservoir ceiling E_bar */
  qs_real q0[3];  /* m: device position at init; ybar(0) = q0 */
} qs_master_config_t;

typedef struct {
  qs_master_config_t cfg;
  qs_real time;          /* s, advanced by qs_master_step */
  qs_real E;             /* J, reservoir E(k) */
  qs_real ybar[3];       /* m, modulated set-position ybar(k) */
  qs_real q_last[3];     /* m, q at the last step (q(t_k) for the next feedback) */
  qs_real q_hi[3];       /* m, running max of q since the last feedback */
  qs_real q_lo[3];       /* m, running min */
  qs_real t_last;        /* s, time of the last feedback (0 before the first) */
  qs_real Dmin_last;     /* J, D_min of the last closed interval */
  qs_real discarded;     /* J, total energy cut by the ceiling */
  uint32_t feedbacks;    /* feedback packets processed */
  uint32_t projections;  /* of which modulated (constraint active) */
  uint32_t flags;        /* QS_FLAG_PSPM_PROJECTED of the last feedback */
} qs_master_t;

/** Validate cfg and start with E = E0, ybar = q0.  QS_OK, QS_ERR_NULL or QS_ERR_CONFIG. */
qs_status qs_master_init(qs_master_t* s, const qs_master_config_t* cfg);

/** Feedback y(k) received at t_k (master clock, s, >= the previous one): closes the interval
 *  [t_{k-1}, t_k), computes D_min(k-1) (qs_dmin) and PSPM (qs_pspm) with q(t_k) = the last
 *  stepped q.  Non-finite y or t_k, or t_k earlier than the last: QS_ERR_INPUT, ignored.
 *  Not reentrant: call from the haptic loop, between qs_master_step calls. */
qs_status qs_master_on_feedback(qs_master_t* s, const qs_real y[3], qs_real t_k);

/** Haptic-rate step: records q for D_min and returns tau (N) of (19) with the current ybar.
 *  Non-finite q or qdot: QS_ERR_INPUT and tau = 0. */
qs_status qs_master_step(qs_master_t* s, const qs_real q[3], const qs_real qdot[3], qs_real dt,
                         qs_real tau[3]);

/* ---- diagnostics ------------------------------------------------------------------- */

/** A static, human-readable description of a status code (never NULL); for QS_ERR_GAIN(i)
 *  it names the derived condition, e.g. "gain condition QS_GAIN_MARGIN_Q_MINOR1 fails:
 *  Q > 0 (V1_dot < 0): b - eps*m > 0". */
const char* qs_status_string(qs_status code);

#ifdef __cplusplus
}
#endif

#endif /* QS_RUNTIME_H */
