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
 *
 * Errors: every function validates its pointers (QS_ERR_NULL) and inputs; no function
 * aborts, loops unboundedly, allocates or touches global state.  Functions on different
 * qs_onboard_t / qs_master_t objects are independent (reentrant).
 *
 * "Finite", for inputs, configurations and computed values alike, is tested on a group of
 * values at once as their sum (docs/firmware.md "Finiteness"): no NaN or infinity passes,
 * and finite values whose sum overflows (each near FLT_MAX / n, DBL_MAX / n in the double
 * build: far outside any quantity of the model) are refused as not finite too.
 *
 * Stack (float build, arm-none-eabi-gcc 12.2 -O2 Cortex-M4F, -fstack-usage summed along the
 * deepest call chain; `make size` reports current figures for both builds; linked with
 * -flto, the flight build, qs_onboard_step 280 B, qs_onboard_init 192 B, qs_master_on_feedback
 * 120 B): every public function <= 512 B, separately compiled:
 * qs_onboard_step 376 B (its own frame + qs_eval_vp + qs_vp_obstacle_support_f32_direct +
 * qs_sqrtf),
 * qs_onboard_init 272 B, qs_master_on_feedback 272 B (168 B of it inside qs_pspm_f32_direct),
 * qs_master_step 60 B, qs_onboard_on_command 32 B, the string functions <= 24 B.  The
 * runtime calls the generated functions through their _direct entry points (one pointer per
 * argument: no pointer or work arrays); the obstacle sums, the VP evaluation and the step's
 * working copy of the state are not on the stack: they live in the caller-owned qs_onboard_t
 * (its `work` member: scratch without meaning between calls, 304 B of the 936 B of
 * qs_onboard_t on the Cortex-M4F).
 *
 * Include path: include/ for this header; the runtime's sources also need generated/, as
 * does a caller that names a gain condition by its index macro (QS_GAIN_MARGIN_*, in the
 * generated qs_gain_margins_f32.h or qs_gain_margins.h).
 */
#ifndef QS_RUNTIME_H
#define QS_RUNTIME_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- precision --------------------------------------------------------------------- */
#if defined(QS_REAL_DOUBLE) && QS_REAL_DOUBLE
typedef double qs_real;
#define QS_REAL_IS_DOUBLE 1 /* 1 in the double build, 0 in the float (flight) build */
#else
typedef float qs_real;
#define QS_REAL_IS_DOUBLE 0
#endif

/* ---- sizes ------------------------------------------------------------------------- */
/** Obstacle slots (the step sums the generated per-obstacle terms over the active ones; the
 *  generated qs_vp of the default generation has the same number of columns). */
#define QS_MAX_OBSTACLES 4
/** Upper bound on VP sub-steps per qs_onboard_step (see vp_max_substeps). */
#define QS_VP_MAX_SUBSTEPS 16
/** Attempts of the reader of the command mailbox's sequence lock (docs/firmware.md). */
#define QS_MAILBOX_READ_ATTEMPTS 4
/** Longest step accepted by qs_onboard_step and qs_master_step, s.  No control or haptic
 *  period is longer, and a master whose measured dt reports a longer stall has long lost
 *  its session (the link re-handshakes after about a second without feedback).  It keeps a
 *  finite but absurd dt out of the clock: two steps of 3e38 s overflowed it to NaN for good,
 *  after which no command aged and no feedback was accepted.  (30 is a single-instruction
 *  float constant on the Cortex-M4F.) */
#define QS_DT_MAX 30
/** Upper bound of command_norm_max, m.  q(k) is a master device position (a haptic workspace
 *  is well under a metre) and eta q the VP's velocity: qs_onboard_on_command scales every q
 *  to ||q|| <= command_norm_max, so a finite but absurd q (a buggy master) moves the VP at
 *  no more than eta command_norm_max; a review's probe had such a q drive the VP where the
 *  float derivatives overflowed near an obstacle, faulting every later step (docs/firmware.md
 *  item 5, which is no proof for every configuration).  (16 is a single-instruction float
 *  constant on the Cortex-M4F.) */
#define QS_COMMAND_MAX 16
/** Lower bound of command_norm_max, in mm (1 mm = 1e-3 m; an integer, as the header's
 *  other constants): bound * bound must stay a normal number (the limit compares squares). */
#define QS_COMMAND_NORM_MIN_MM 1

/* ---- status codes ------------------------------------------------------------------ */
typedef int qs_status;
#define QS_OK 0
#define QS_ERR_NULL (-1)          /* a required pointer was NULL */
#define QS_ERR_CONFIG (-2)        /* a configuration value is out of range (see qs_status_string) */
#define QS_ERR_INPUT (-3)         /* an input out of range (not finite, dt outside (0,
                                     QS_DT_MAX], R not orthonormal): safe command output
                                     from qs_onboard_step, init refused (s zeroed), the
                                     others ignore it (see each function) */
#define QS_ERR_NUMERIC (-4)       /* a computed value was not finite: safe command output
                                     from qs_onboard_step, init refused, tau = 0 from
                                     qs_master_step, feedback ignored by
                                     qs_master_on_feedback (see each function) */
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
#define QS_FLAG_LAW_INVALID       (1u << 5)  /* w1 or w2 (RATE_SATURATED on those axes) or
                                               the thrust (THRUST_SATURATED, LAMBDA_FLOOR)
                                               was clamped this step: (7) does not hold
                                               (w3 does not enter (7)-(9)) */
#define QS_FLAG_VP_SUBSTEPPED     (1u << 6)  /* the VP step was split near an obstacle */
#define QS_FLAG_VP_STEP_LIMITED   (1u << 7)  /* a VP (sub-)step was longer than
                                               vp_step_fraction times the clearance to the
                                               nearest r_in: its displacement was limited; or
                                               the move was made within rounding of r_in
                                               (provisional, or held; refused: see
                                               QS_FLAG_VP_MOVE_REFUSED; docs/firmware.md item
                                               5: with vp_step_fraction near 1, on every
                                               step) */
#define QS_FLAG_FAULT_INPUT       (1u << 8)  /* non-finite x, xdot, R or dt, or dt not in
                                               (0, QS_DT_MAX]; a NULL pointer or a state
                                               never initialised */
#define QS_FLAG_FAULT_ATTITUDE    (1u << 9)  /* R not orthonormal within orthonormality_tol */
#define QS_FLAG_FAULT_NUMERIC     (1u << 10) /* a computed value was not finite */
#define QS_FLAG_MAILBOX_BUSY      (1u << 11) /* command mailbox kept changing: previous command
                                               used this step */
#define QS_FLAG_PSPM_PROJECTED    (1u << 12) /* master: last y(k) was modulated (constraint
                                               active) */
#define QS_FLAG_COMMAND_LIMITED   (1u << 13) /* the command in use had ||q|| > command_norm_max
                                               (Prop. 1's q_max): scaled to that norm */
#define QS_FLAG_VP_MOVE_REFUSED   (1u << 14) /* the VP move within rounding of r_in of the last
                                               completed step failed this step's evaluation
                                               at its end (not finite, or a clearance below
                                               min(D, B)): the VP is back where the move
                                               started, this step's reference is the
                                               evaluation made there by that step, and the
                                               VP holds; QS_FLAG_VP_STEP_LIMITED is set too
                                               (docs/firmware.md item 5) */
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
  qs_real command_norm_max; /* m, in [QS_COMMAND_NORM_MIN_MM / 1000, QS_COMMAND_MAX]: the
                               bound q_max on ||q(k)|| that Prop. 1 (17) assumes; an
                               accepted q above it is scaled along its direction to that
                               norm (QS_FLAG_COMMAND_LIMITED) */
  /* Heading. */
  int heading_mode;        /* QS_HEADING_HOLD or QS_HEADING_EXTERNAL */
  qs_real heading_gain;    /* 1/s, >= 0 */
  qs_real heading_ref_cos; /* cos(psi_ref) } a unit vector: no trigonometry on board */
  qs_real heading_ref_sin; /* sin(psi_ref) } */
  /* Numerical safeguards. */
  qs_real orthonormality_tol; /* in (0, 0.1]: R is accepted if the upper triangle of
                                 R^T R - I (6 values) has Euclidean length <= it (so each
                                 |(R^T R - I)_ij| <= it) and det R > 0 */
  qs_real vp_step_fraction;   /* (0, 1): max VP displacement per sub-step as a fraction of the
                                 distance to the nearest active r_in */
  int vp_max_substeps;        /* 1 .. QS_VP_MAX_SUBSTEPS */
} qs_onboard_config_t;

/** Single-writer (qs_onboard_on_command) / single-reader (qs_onboard_step) mailbox.
 *  The writer owns every field; the reader only reads q, t, seq and has_command, under a
 *  sequence lock: the writer makes generation odd, QS_BARRIER(), writes, QS_BARRIER(),
 *  makes it even; the reader reads generation, QS_BARRIER(), copies, QS_BARRIER(), reads
 *  generation again, and reads again on an odd or changed value (at most
 *  QS_MAILBOX_READ_ATTEMPTS reads in all).  QS_BARRIER() is GCC's __sync_synchronize() (a full compiler and
 *  hardware barrier: dmb on the Cortex-M4, mfence on x86), overridable with -DQS_BARRIER=...
 *  On a single core where the writer is an interrupt handler, volatile alone would suffice
 *  (volatile accesses are emitted in program order, and one core observes its own memory
 *  operations in order); the barrier is needed for a writer on another core or thread. */
typedef struct {
  volatile uint32_t generation; /* odd while a write is in progress */
  volatile qs_real q[3];        /* last accepted q(k) */
  volatile qs_real t;           /* its reception time, in the step clock */
  volatile uint64_t seq;        /* its sequence number */
  volatile uint32_t accepted;   /* packets accepted */
  volatile uint32_t ignored;    /* older or duplicate packets ignored */
  volatile int has_command;     /* 0 until a command is accepted; then 1, with the bit
                                   QS_FLAG_COMMAND_LIMITED set if that q was scaled to
                                   command_norm_max */
} qs_command_mailbox_t;

/** The outputs of one qs_vp evaluation that the onboard loop uses (docs/firmware.md item 2),
 *  and the clearance to the nearest obstacle that the VP step limit uses (item 5). */
typedef struct {
  qs_real pdot[3];     /* m/s (11) */
  qs_real pddot[3];    /* m/s^2 (13) */
  qs_real pdddot[3];   /* m/s^3 (14) */
  qs_real grad_phi[3]; /* m/s */
  qs_real phi;         /* m^2/s */
  qs_real clearance;   /* m, min over obstacles with gain > 0 of ||p - p_o|| - r_in */
  int has_obstacle;    /* 1 if any obstacle has gain > 0 (else clearance is 0, unused) */
} qs_vp_eval_t;

/** Length of one obstacle's Hessian-rate coefficients (n, k_nn, k): qs_vp_obstacle_support's
 *  rate_radial output (checked against the generated header). */
#define QS_RATE_RADIAL_NUMEL 5

/** Length of the summed Hessian as qs_vp_obstacle_support and qs_vp_derivatives take it:
 *  symmetric, its lower triangle H00, H10, H20, H11, H21, H22 (checked against the generated
 *  headers). */
#define QS_HESS_PACKED_NUMEL 6

/** Running sums of the obstacle terms of (11), (13) (qs_vp_obstacle_support's accumulators). */
typedef struct {
  qs_real phi;                        /* m^2/s */
  qs_real grad_phi[3];                /* m/s */
  qs_real hess[QS_HESS_PACKED_NUMEL]; /* 1/s, the lower triangle (QS_HESS_PACKED_NUMEL) */
} qs_vp_term_sums_t;

/** The sums of one VP evaluation over the active obstacles, in two buffers each: every
 *  active obstacle reads the sums so far from one and writes the new sums to the other (the
 *  generated functions take no aliased arguments), and the per-obstacle coefficients of the
 *  Hessian rate. */
typedef struct {
  qs_vp_term_sums_t terms[2];
  qs_real hess_dot_pdot[2 * 3]; /* m/s^3, (dH/dt) pdot of (14), buffer i at [3 i] */
  qs_real rate_radial[QS_RATE_RADIAL_NUMEL * QS_MAX_OBSTACLES]; /* of the active ones */
} qs_vp_sums_t;

/** Scratch of qs_onboard_init and qs_onboard_step (kept out of the stack): the qs_vp
 *  evaluation of the current (sub-)step with its obstacle sums and the step's working copy
 *  of the state (committed only without fault).  No meaning between calls; written only by
 *  the control loop (init and step), so it is outside the mailbox's concurrency contract. */
typedef struct {
  qs_vp_eval_t vp;                         /* (11)-(14) at the current (sub-)step start */
  qs_vp_sums_t vp_sums;                    /* the obstacle sums behind vp */
  qs_real p[3];                            /* VP position, filter state being advanced */
  qs_real qbar[3];
  qs_real qbar_dot[3];
  qs_real move_start[3]; /* m, the start of this step's provisional move (item 5), */
  qs_real move_floor;    /* m, the clearance its end must leave, */
  int provisional;       /* 1 if the step made one */
  int vp_holds;          /* 1 once the VP holds for the rest of the step (item 5) */
} qs_onboard_work_t;

typedef struct {
  qs_onboard_config_t cfg;
  qs_real time;      /* s, the step clock rounded to qs_real (stamp packets with it); the
                        clock is time + time_lo, advanced by every qs_onboard_step
                        (compensated, docs/firmware.md "Clock") */
  qs_real time_lo;   /* s, its low part: |time_lo| <= ulp(time)/2 */
  qs_real lam;       /* N, thrust integrator state */
  qs_real qbar[3];   /* filter (12) output */
  qs_real qbar_dot[3];
  qs_real p[3];      /* VP position (11) */
  qs_real q_used[3]; /* q(k) fed to the filter in the last step (after the timeout ramp) */
  qs_real w3_external; /* rad/s, yaw rate of qs_onboard_set_yaw_rate (QS_HEADING_EXTERNAL) */
  uint32_t flags;    /* flags of the last step (after init: LAMBDA_FLOOR / THRUST_SATURATED
                        if lambda(0) was clamped) */
  uint32_t steps;    /* qs_onboard_step calls that completed without fault */
  uint32_t faults;   /* qs_onboard_step calls that took the fault path (item 8; a NULL
                        pointer or a state never initialised leaves s untouched) */
  qs_command_mailbox_t mailbox;
  /* Reader's copy of the last command read consistently from the mailbox (control loop
   * only); used again when the mailbox is busy (QS_FLAG_MAILBOX_BUSY). */
  qs_real cmd_q[3];  /* q(k) */
  qs_real cmd_t;     /* s, its reception time (the step's clock if it was stamped ahead) */
  uint64_t cmd_seq;  /* its sequence number (a new one is read once) */
  int cmd_valid;     /* 0 until a command was read */
  uint32_t stamps_ahead; /* commands read with t > s->time (stamped ahead of the clock: each
                            aged from the step that read it, cmd_t = s->time) */
  /* cfg as the generated functions take it, packed by init (cfg must not change after). */
  qs_real obstacle_table[6 * QS_MAX_OBSTACLES]; /* columns (p_o, r_in, r_out, gain) */
  qs_real gain_vector[7];                       /* (m, g, b, k, gamma, alpha, eps) */
  qs_real vp_check_slope;  /* a VP move of clearance D is provisional unless slope D >
                              offset (within rounding of r_in) */
  qs_real vp_check_offset; /* m, 3 F eps S with S = max over used slots of ||p_o||_1 + r_in
                              (docs/firmware.md item 5) */
  /* Item 5's provisional move within rounding of r_in (docs/firmware.md): p is the move's
   * end, not yet evaluated; the next step's evaluation of item 2 at p checks it, and a
   * refused move returns the VP to vp_move_start (control loop only; init: none). */
  int vp_pending;                  /* 1 while p is such a move */
  qs_real vp_pending_floor;        /* m, the clearance its end must leave: min(D, B) */
  qs_real vp_move_start[3];        /* m, where it started (evaluated) */
  qs_vp_eval_t vp_move_start_eval; /* item 2's evaluation there, by the step that moved */
  /* exp(A h) of the filter (12) for the last (sub-)step length h, so that the exponential is
   * evaluated only when h changes (control loop only). */
  qs_real filter_h;             /* s, valid if filter_valid */
  qs_real filter_transition[4]; /* column-major 2 x 2 (qs_filter_transition) */
  int filter_valid;             /* 0 until a finite transition is kept (init: 0) */
  /* QS_FLAG_COMMAND_LIMITED if the reader's copy cmd_q was scaled to the bound by
   * qs_onboard_on_command, else 0: reported by every step that uses cmd_q. */
  uint32_t cmd_limited;
  /* All zero (init's memset), never written: the sums the first active obstacle of a VP
   * evaluation starts from (a constant in flash would cost its 40 bytes there). */
  qs_vp_term_sums_t zero_terms;
  qs_onboard_work_t work; /* scratch of init and step (no meaning between calls) */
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

/** The first range check of cfg that fails, as a static string naming it (e.g.
 *  "thrust_max: finite and > max(thrust_min, m*g)"), or NULL if every range check passes
 *  (the gains' sign and stability conditions are qs_gain_margins' job, see init).
 *  The checks, in order (each also requires the values to be finite):
 *    m, g, b, k, gamma, alpha, eps, eta, bp, epsbar finite;
 *    every obstacle slot: all fields finite, gain >= 0, and if gain > 0: r_in > 0,
 *      r_out > r_in;
 *    thrust_min > 0;  command_timeout >= 0;  command_ramp > 0;
 *    1e-3 <= command_norm_max <= QS_COMMAND_MAX;  heading_gain >= 0;
 *    0 < orthonormality_tol <= 0.1;  0 < vp_step_fraction < 1;
 *    thrust_max > thrust_min and thrust_max > m*g;  rate_max[i] > 0;
 *    heading_mode is QS_HEADING_HOLD or QS_HEADING_EXTERNAL;
 *    |heading_ref_cos^2 + heading_ref_sin^2 - 1| <= 1e-3 (checked in both modes);
 *    1 <= vp_max_substeps <= QS_VP_MAX_SUBSTEPS.
 *  cfg NULL: returns "cfg is NULL".  Pure, reentrant. */
const char* qs_onboard_config_problem(const qs_onboard_config_t* cfg);

/** Validate cfg (ranges, then gains with the generated qs_gain_margins) and start
 *  consistently (docs/firmware.md "Init"): e(0) = 0, e_dot(0) = 0, v_e(0) = 0 for any
 *  attitude and velocity.  p(0) = x0; lambda(0) = m g (e3 . R0 e3) clamped to
 *  [thrust_min, thrust_max] (s->flags records QS_FLAG_LAMBDA_FLOOR, tilted past
 *  acos(thrust_min / (m g)), or QS_FLAG_THRUST_SATURATED: thrust_max > m g, so only where
 *  e3 . R0 e3 > 1, an R0 orthonormal only within orthonormality_tol); the filter state
 *  qbar(0) = (xdot0 + grad phi(x0)) / eta (pdot(0) = xdot0 by (11)) and
 *  qbar_dot(0) = (pddot(0) + H(x0) xdot0) / eta with m pddot(0) = m g e3 - lambda(0) R0 e3
 *  (v(0) = lambda(0) R0 e3 by (13), (3)); at rest and level outside every obstacle's
 *  influence: lambda(0) = m g, the filter at rest.  Mailbox empty, time = 0.
 *  Returns QS_OK; QS_ERR_NULL (a NULL pointer); QS_ERR_CONFIG (qs_onboard_config_problem
 *  names the check); QS_ERR_GAIN(i) (the first margin i of qs_gain_margins that is not > 0,
 *  NaN included); QS_ERR_INPUT (x0, xdot0 or R0 not finite, or R0 not orthonormal within
 *  orthonormality_tol with det > 0); QS_ERR_NUMERIC (qs_vp or lambda(0) not finite, e.g.
 *  x0 on or inside an active obstacle's r_in).
 *  On error *s is left zeroed (if s is not NULL).  Not reentrant; call before any other
 *  onboard function on s.  Uses s->work as scratch.  cfg, x0, xdot0 and R0 must not point
 *  into *s (init zeroes *s first): to re-initialise from the current state, copy them out. */
qs_status qs_onboard_init(qs_onboard_t* s, const qs_onboard_config_t* cfg, const qs_real x0[3],
                          const qs_real xdot0[3], const qs_real R0[9]);

/** A master packet q(k) (q units, as y) with sequence number seq arrived at time t (s, in
 *  the step clock: normally s->time read at reception; in the float build a single float
 *  resolves the clock to 2^-24 t, e.g. 3.9 ms at 18-36 h: the link timeout fires to within
 *  that, docs/firmware.md "Clock").  Accepted (QS_OK, mailbox.accepted counted) only if it
 *  is the first or seq is greater than every accepted one; else QS_ERR_STALE (older or duplicate,
 *  mailbox.ignored counted).  Non-finite t or q (or q . q overflowing, ||q|| above about
 *  1.8e19 in the float build): QS_ERR_INPUT, ignored and counted in mailbox.ignored.  An
 *  accepted q with ||q|| > cfg.command_norm_max (q_max, the bound Prop. 1 (17) assumes) is
 *  stored scaled along its direction to that norm, q * (command_norm_max / ||q||) (to
 *  within rounding: ||stored q|| <= command_norm_max (1 + 3 epsilon)), and
 *  QS_FLAG_COMMAND_LIMITED is set in mailbox.has_command; every step that uses that
 *  command (read from the mailbox, or kept as the reader's copy while the mailbox is busy,
 *  QS_FLAG_MAILBOX_BUSY) and does not fault (a fault's flags are the fault flag alone)
 *  reports QS_FLAG_COMMAND_LIMITED.
 *  NULL s or q: QS_ERR_NULL.  A state init has not accepted (zeroed: init refused or not
 *  run): QS_ERR_CONFIG, nothing stored or counted (as qs_onboard_step and
 *  qs_onboard_set_period).  Sequence numbers only grow for the life of an init: a master
 *  that restarts its numbering is refused (QS_ERR_STALE) until the onboard re-initialises,
 *  so a writer whose link numbers per session passes its own increasing count of newest
 *  commands across sessions (as `quadstep teleop onboard` does, docs/protocol.md).
 *  Concurrency: the single writer of the mailbox.  May run in an interrupt or another thread
 *  concurrently with qs_onboard_step; it is wait-free (no loop), writes only s->mailbox (and
 *  reads s->cfg, constant after init) and
 *  publishes the command under the mailbox's sequence lock (generation odd while writing,
 *  a QS_BARRIER() memory barrier around the writes; without GCC builtins, define QS_BARRIER()
 *  or QS_SINGLE_CORE_ISR_WRITER).  Must not run concurrently with itself or with
 *  qs_onboard_init.  Reading s->time for t from the writer is a plain read of a qs_real the
 *  control loop writes: single-copy atomic for float on 32-bit MCUs, not for double there;
 *  a writer that cannot rely on that should stamp t from its own clock in the same timebase. */
qs_status qs_onboard_on_command(qs_onboard_t* s, const qs_real q[3], uint64_t seq, qs_real t);

/** Yaw-rate command w3 (rad/s) used when heading_mode == QS_HEADING_EXTERNAL (kept, unused,
 *  in QS_HEADING_HOLD); it is clamped to +-rate_max[2] like the other rates.  QS_OK,
 *  QS_ERR_NULL, or QS_ERR_INPUT for a non-finite w3 (previous value kept).  Control loop
 *  only (not concurrently with qs_onboard_step). */
qs_status qs_onboard_set_yaw_rate(qs_onboard_t* s, qs_real w3);

/** Optional, for a fixed-rate loop: computes and keeps the filter's transition exp(A dt) of
 *  (12) for steps of length dt (s, in (0, QS_DT_MAX]; the same qs_real the loop passes to
 *  qs_onboard_step: the cache compares with ==), so that the loop's first step does not
 *  evaluate the exponential (without the call it does; docs/firmware.md item 5).  A step of
 *  another length, or a sub-stepped step, computes and keeps its own, as always; the next
 *  step of length dt then evaluates it again.  Call after qs_onboard_init, from the control
 *  loop (not concurrently with qs_onboard_step).  QS_OK; QS_ERR_NULL; QS_ERR_CONFIG for a
 *  zeroed state (its init failed, or zero-initialised and never initialised); QS_ERR_INPUT
 *  for dt outside (0, QS_DT_MAX] or NaN; QS_ERR_NUMERIC if the transition is not finite
 *  (nothing kept; a step of that dt would fault the same way).  Results of later steps are
 *  bit for bit those without the call. */
qs_status qs_onboard_set_period(qs_onboard_t* s, qs_real dt);

/** One control period of length dt (s, in (0, QS_DT_MAX]), as specified in docs/firmware.md:
 *  command from the mailbox (with the link-timeout ramp), reference p and derivatives from
 *  qs_vp (11), (13), (14), controller (8)-(10) with heading law and rate limits, haptic
 *  feedback (18), VP Taylor step with obstacle-aware sub-steps and the exact filter step
 *  (12), forward-Euler lambda with thrust limits.  Measured x (m, NED), xdot (m/s),
 *  R (column-major, body to inertial).  Returns QS_OK.
 *  Within rounding of an obstacle's r_in a VP move is provisional: the next step's
 *  evaluation at its end checks it, and a move refused there returns the VP to the move's
 *  start, with the reference of that start one step old (QS_FLAG_VP_MOVE_REFUSED;
 *  docs/firmware.md item 5); one VP evaluation per step either way (sub-steps aside).
 *  Fault path (docs/firmware.md item 8): on non-finite dt, x, xdot or R, or dt not in
 *  (0, QS_DT_MAX] (QS_FLAG_FAULT_INPUT; finiteness is tested on sums, so finite values whose sum
 *  overflows, |value| near FLT_MAX / 16 or DBL_MAX / 16, are refused too: docs/firmware.md
 *  "Finiteness"), or R not orthonormal (QS_FLAG_FAULT_ATTITUDE), returns
 *  QS_ERR_INPUT; if a computed value is not finite (QS_FLAG_FAULT_NUMERIC), QS_ERR_NUMERIC.
 *  Both output the safe command: lam = m g clamped to [thrust_min, thrust_max], w = y =
 *  v_e = pdot = 0, phi = 0, p = the unchanged VP position (or a pending provisional move's
 *  start), flags = that one fault flag; the
 *  state (lambda, filter, p, q_used) is not advanced, s->faults is counted, and the clock
 *  (s->time, s->time_lo) advances by dt only if dt is in (0, QS_DT_MAX].
 *  Command age: (s->time - t) + s->time_lo (compensated clock, docs/firmware.md "Clock");
 *  a command stamped ahead of the clock (t > s->time when the step reads it) would not age,
 *  so it is aged from that step instead (counted in s->stamps_ahead).
 *  Uses s->work as scratch.
 *  NULL s, x, xdot or R: QS_ERR_NULL; out (if not NULL) gets the safe command (all zeros if
 *  s is NULL) with flags = QS_FLAG_FAULT_INPUT, and s is not touched.  NULL out: QS_ERR_NULL, nothing done (the clock does
 *  not advance).  A zeroed state (its init failed, or a zero-initialised s never initialised;
 *  recognised by m = 0, which init refuses): QS_ERR_CONFIG, out gets all zeros with
 *  flags = QS_FLAG_FAULT_INPUT, s is not touched.  Otherwise out is always
 *  fully written and never contains NaN.
 *  Concurrency: control loop only; may run concurrently with qs_onboard_on_command. */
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
  qs_real time;          /* s, the master clock rounded to qs_real; the clock is time +
                            time_lo, advanced by qs_master_step (compensated, as onboard) */
  qs_real time_lo;       /* s, its low part: |time_lo| <= ulp(time)/2 */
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
  uint32_t stamps_ahead; /* feedbacks with t_k > time (stamped ahead of the clock: taken
                            at t_k = time) */
} qs_master_t;

/** The first range check of cfg that fails, as a static string, or NULL when cfg is valid.
 *  Checks in order: B[i] finite and > 0; K1[i] finite and > 0; K[i] finite and > 0;
 *  E0 finite and >= 0; E_max finite and >= E0; q0 finite.  cfg NULL: "cfg is NULL". */
const char* qs_master_config_problem(const qs_master_config_t* cfg);

/** Validate cfg and start: E = E0, ybar = q_last = q_hi = q_lo = q0, time = time_lo =
 *  t_last = 0,
 *  counters 0.  QS_OK, QS_ERR_NULL or QS_ERR_CONFIG (qs_master_config_problem names the
 *  check; *s is then zeroed). */
qs_status qs_master_init(qs_master_t* s, const qs_master_config_t* cfg);

/** Feedback y(k) (q units) received at t_k (master clock, s, >= the previous one; normally
 *  s->time read at reception: in the float build an interval t_k - t_last of two float
 *  timestamps is known to ulp(t_k), docs/firmware.md "Clock"; a t_k ahead of s->time, which
 *  as t_last would refuse every later feedback, is taken as s->time and counted in
 *  stamps_ahead): closes
 *  the interval [t_last, t_k): Dmin = qs_dmin(B, q_hi, q_lo, t_k - t_last) (0 if the
 *  interval is empty), then qs_pspm(E, Dmin, q_last, y, ybar, K, E_max) updates ybar and E
 *  (0 <= E <= E_max); Dmin_last = Dmin, discarded += the energy cut by the ceiling,
 *  feedbacks += 1, projections += 1 and flags = QS_FLAG_PSPM_PROJECTED if y was modulated
 *  (else flags = 0); t_last = t_k and q_hi = q_lo = q_last.
 *  Non-finite y or t_k, or t_k < t_last: QS_ERR_INPUT, ignored (state unchanged).  A
 *  non-finite PSPM result: QS_ERR_NUMERIC, state unchanged.  NULL: QS_ERR_NULL.
 *  Not reentrant: call from the haptic loop, between qs_master_step calls. */
qs_status qs_master_on_feedback(qs_master_t* s, const qs_real y[3], qs_real t_k);

/** Haptic-rate step of length dt (s, in (0, QS_DT_MAX]) with the device position q (m) and velocity
 *  qdot (m/s): q_hi = max(q_hi, q), q_lo = min(q_lo, q), q_last = q, the clock (time,
 *  time_lo) advances by dt (compensated, docs/firmware.md "Clock"), and
 *  tau = qs_master(q, qdot, ybar, B, K1, K) (N) of (19) with the current ybar.
 *  Non-finite q, qdot or dt, or dt not in (0, QS_DT_MAX]: QS_ERR_INPUT, tau = 0, state
 *  unchanged; a
 *  non-finite tau (overflow): QS_ERR_NUMERIC, tau = 0 (q is recorded and the clock
 *  advances, as on success).  NULL s, q, qdot:
 *  QS_ERR_NULL (tau = 0 if tau is not NULL); NULL tau: QS_ERR_NULL, nothing done. */
qs_status qs_master_step(qs_master_t* s, const qs_real q[3], const qs_real qdot[3], qs_real dt,
                         qs_real tau[3]);

/* ---- diagnostics ------------------------------------------------------------------- */

/** A static description of a status code (never NULL).  For QS_ERR_GAIN(i) it is the key of
 *  the condition, e.g. "QS_GAIN_MARGIN_Q_MINOR1" (from the generated QS_GAIN_MARGIN_KEYS;
 *  a static string that also carried the label would need a table of composed strings the
 *  generated header does not provide: use qs_status_format for the full sentence);
 *  "unknown gain condition" for an index >= QS_GAIN_MARGIN_COUNT; "unknown status" for
 *  other unknown codes.  Pure, reentrant. */
const char* qs_status_string(qs_status code);

/** The label of derived gain condition i (QS_GAIN_MARGIN_*), e.g. "Q > 0 (V1_dot < 0):
 *  b - eps*m > 0" (from QS_GAIN_MARGIN_LABELS), or NULL if i is out of range. */
const char* qs_gain_condition_label(int i);

/** Writes a full description of code into buf (size bytes, always NUL-terminated when
 *  size > 0, truncated if needed), e.g. for QS_ERR_GAIN(QS_GAIN_MARGIN_Q_MINOR1):
 *  "gain condition QS_GAIN_MARGIN_Q_MINOR1 fails: Q > 0 (V1_dot < 0): b - eps*m > 0";
 *  otherwise qs_status_string(code).  Returns the length of the full description
 *  (excluding the NUL; >= size means truncated).  buf may be NULL if size is 0.
 *  No stdio; reentrant. */
size_t qs_status_format(qs_status code, char* buf, size_t size);

#ifdef __cplusplus
}
#endif

#endif /* QS_RUNTIME_H */
