/*
 * qs_runtime_internal.h -- helpers shared by the runtime's sources (the .c files of src/).
 *
 * Not part of the public API.  Include after qs_runtime.h (which fixes qs_real).
 */
#ifndef QS_RUNTIME_INTERNAL_H
#define QS_RUNTIME_INTERNAL_H

#include "qs_runtime.h"

/* One source for both precisions: QS_GEN_DIRECT(qs_vp_free) is the generated function's
 * pointer-per-argument entry point, qs_vp_free_f32_direct in the float build and
 * qs_vp_free_direct in the double build; QS_GENM(QS_VP_FREE, N_IN) the matching header
 * macro. */
#if QS_REAL_IS_DOUBLE
#define QS_GEN_DIRECT(name) name##_direct
#define QS_GENM(prefix, field) prefix##_##field
#else
#define QS_GEN_DIRECT(name) name##_f32_direct
#define QS_GENM(prefix, field) prefix##_F32_##field
#endif

#define QS_R(x) ((qs_real)(x))

/* The unit roundoff of qs_real times 2 (FLT_EPSILON / DBL_EPSILON, without float.h's
 * dependence on the target's headers). */
#if QS_REAL_IS_DOUBLE
#define QS_REAL_EPSILON 2.220446049250313e-16
#define QS_REAL_MAX 1.7976931348623157e308 /* DBL_MAX: x <= it is "finite" for x > -inf */
#else
#define QS_REAL_EPSILON 1.1920929e-7f
#define QS_REAL_MAX 3.40282347e38f /* FLT_MAX */
#endif

/* docs/firmware.md item 5: a VP move keeps a computed clearance D > 0 as long as the part
 * (1 - vp_step_fraction) D it may not use exceeds B = QS_VP_ROUNDING_FACTOR *
 * QS_REAL_EPSILON * (2 D + 3 S), S = max over used slots of ||p_o||_1 + r_in, a bound on the
 * rounding of p + Delta and of the distances (about 10 epsilon (||p||_1 + S) with ||p||_1 <=
 * sqrt(3) (D + S); 16 for margin).  Below that the move is checked. */
#define QS_VP_ROUNDING_FACTOR 16
/* F epsilon, the unit of B (a power of two times epsilon: its multiples are exact). */
#define QS_VP_ROUNDING_UNIT (QS_R(QS_VP_ROUNDING_FACTOR) * QS_R(QS_REAL_EPSILON))

/* Init, the configuration checks and the fault path run once or rarely: GCC and Clang
 * optimise functions marked cold for size (and keep them out of line), so the flash they
 * take shrinks without slowing the step.  Empty elsewhere. */
#if defined(__GNUC__)
#define QS_COLD __attribute__((cold, noinline))
#else
#define QS_COLD
#endif

/* GCC: inline every call in the function's body (across units in an -flto link).  Empty
 * elsewhere. */
#if defined(__GNUC__)
#define QS_FLATTEN __attribute__((flatten))
#else
#define QS_FLATTEN
#endif

/* For the text units (qs_runtime_status.c, qs_gain_condition_text.c): the number of entries
 * of a generated per-condition table (QS_GAIN_MARGIN_KEYS, _LABELS), and the index i of
 * QS_ERR_GAIN(i) = -100 - i, or -1 if code is not a gain code (QS_GAIN_INDEX). */
#define QS_GAIN_COUNT_OF(table) ((int)(sizeof(table) / sizeof((table)[0])))
#define QS_GAIN_INDEX(code) (QS_ERR_IS_GAIN(code) ? (-100 - (code)) : -1)

/* Finite (not NaN, not +-inf): x - x is 0 exactly for finite x and NaN otherwise.  (No
 * math.h isfinite: the float build must not depend on libm, and this is type-generic.) */
static inline int qs_finite(qs_real x)
{
  return (x - x) == QS_R(0);
}

/* The sum of v[0..n), in index order: finite only if every v[i] is finite (a sum with a NaN
 * in it is NaN, one with an infinity infinite or NaN).  Finite values whose sum overflows
 * make it infinite too, so qs_finite of the sum may also refuse finite values of magnitude
 * near FLT_MAX / n (DBL_MAX / n) -- some 1e36 in the float build, far outside any quantity
 * of the model -- and never passes a non-finite one.  Sums of several arrays, tested once,
 * replace a test per element (one addition per value, where x - x per value takes two
 * instructions; some 50 values are checked per onboard step). */
static inline qs_real qs_sum_n(const qs_real* v, int n)
{
  qs_real acc = v[0];
  int i;
  for (i = 1; i < n; ++i) {
    acc = acc + v[i];
  }
  return acc;
}

/* v[0..n) all finite (n >= 1), tested as their sum (qs_sum_n). */
static inline int qs_finite_n(const qs_real* v, int n)
{
  return qs_finite(qs_sum_n(v, n));
}

/* v[0..3) finite (as their sum) and > 0: the range of a per-axis gain or limit. */
static inline int qs_positive3(const qs_real v[3])
{
  return qs_finite_n(v, 3) && v[0] > QS_R(0) && v[1] > QS_R(0) && v[2] > QS_R(0);
}

/* docs/firmware.md "Clock": (*hi, *lo) += dt, compensated (two-sum of hi and dt, the error
 * added to lo, then fast two-sum); *hi + *lo follows the exact sum of the dt with relative
 * error <= 2u^2 per call.  Written in evaluation order (no FMA, no reassociation). */
static inline void qs_clock_advance(qs_real* hi, qs_real* lo, qs_real dt)
{
  const qs_real h = *hi;
  const qs_real s = h + dt;
  const qs_real b = s - h;
  const qs_real e = (h - (s - b)) + (dt - b);
  const qs_real l = *lo + e;
  const qs_real t = s + l;
  *lo = l - (t - s);
  *hi = t;
}

/* ---- configuration rules ------------------------------------------------------------------
 * X(name, text) per range check of qs_onboard_config_problem / qs_master_config_problem, in
 * the order the checks run.  The runtime (qs_*_config_check) returns the enumerator of the
 * first rule a configuration breaks (QS_CFG_OK: none); only qs_onboard_config_text.c and
 * qs_master_config_text.c expand the texts, so init and step do not link them. */
#define QS_CFG_OK 0
#define QS_ONBOARD_CONFIG_RULES(X) \
  X(QS_ONBOARD_CFG_NULL, "cfg is NULL") \
  X(QS_ONBOARD_CFG_MODEL_FINITE,                                                                \
    "m, g, b, k, gamma, alpha, eps, eta, bp, epsbar: finite (tested as their sum)")            \
  X(QS_ONBOARD_CFG_OBSTACLE_FINITE,                                                             \
    "obstacles[]: position, r_in, r_out, gain finite (tested as their sum)")                   \
  X(QS_ONBOARD_CFG_OBSTACLE_GAIN, "obstacles[].gain >= 0 (0: unused slot)") \
  X(QS_ONBOARD_CFG_OBSTACLE_R_IN, "obstacles[].r_in > 0 (active obstacle)") \
  X(QS_ONBOARD_CFG_OBSTACLE_R_OUT, "obstacles[].r_out > r_in (active obstacle)") \
  X(QS_ONBOARD_CFG_THRUST_MIN, "thrust_min: finite and > 0") \
  X(QS_ONBOARD_CFG_COMMAND_TIMEOUT, "command_timeout: finite and >= 0") \
  X(QS_ONBOARD_CFG_COMMAND_RAMP, "command_ramp: finite and > 0") \
  X(QS_ONBOARD_CFG_COMMAND_NORM_MAX, "command_norm_max (Prop. 1's q_max) in [1e-3, QS_COMMAND_MAX]") \
  X(QS_ONBOARD_CFG_HEADING_GAIN, "heading_gain: finite and >= 0") \
  X(QS_ONBOARD_CFG_ORTHONORMALITY_TOL, "orthonormality_tol in (0, 0.1]") \
  X(QS_ONBOARD_CFG_VP_STEP_FRACTION, "vp_step_fraction in (0, 1)") \
  X(QS_ONBOARD_CFG_THRUST_MAX, "thrust_max: finite and > max(thrust_min, m*g)") \
  X(QS_ONBOARD_CFG_RATE_MAX, "rate_max[i]: finite and > 0") \
  X(QS_ONBOARD_CFG_HEADING_MODE, "heading_mode: QS_HEADING_HOLD or QS_HEADING_EXTERNAL") \
  X(QS_ONBOARD_CFG_HEADING_REF,                                                                 \
    "heading_ref_cos, heading_ref_sin: a unit vector (|c^2 + s^2 - 1| <= 1e-3)")                 \
  X(QS_ONBOARD_CFG_VP_MAX_SUBSTEPS, "vp_max_substeps in [1, QS_VP_MAX_SUBSTEPS]")
#define QS_MASTER_CONFIG_RULES(X) \
  X(QS_MASTER_CFG_NULL, "cfg is NULL") \
  X(QS_MASTER_CFG_B, "B[i]: finite and > 0") \
  X(QS_MASTER_CFG_K1, "K1[i]: finite and > 0") \
  X(QS_MASTER_CFG_K, "K[i]: finite and > 0") \
  X(QS_MASTER_CFG_E0, "E0: finite and >= 0") \
  X(QS_MASTER_CFG_E_MAX, "E_max: finite and >= E0") \
  X(QS_MASTER_CFG_Q0, "q0: finite")
#define QS_CFG_ENUMERATOR(name, text) name,
enum {
  QS_ONBOARD_CFG_FIRST_ = QS_CFG_OK,
  QS_ONBOARD_CONFIG_RULES(QS_CFG_ENUMERATOR) QS_ONBOARD_CFG_END_
};
enum {
  QS_MASTER_CFG_FIRST_ = QS_CFG_OK,
  QS_MASTER_CONFIG_RULES(QS_CFG_ENUMERATOR) QS_MASTER_CFG_END_
};

/* The first broken rule of c (an enumerator above) or QS_CFG_OK; c may be NULL. */
int qs_onboard_config_check(const qs_onboard_config_t* c);
int qs_master_config_check(const qs_master_config_t* c);

#endif /* QS_RUNTIME_INTERNAL_H */
