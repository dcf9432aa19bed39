/*
 * qs_runtime_internal.h -- helpers shared by qs_runtime_onboard.c and qs_runtime_master.c.
 *
 * Not part of the public API.  Include after qs_runtime.h (which fixes qs_real).
 */
#ifndef QS_RUNTIME_INTERNAL_H
#define QS_RUNTIME_INTERNAL_H

#include "qs_runtime.h"

/* One source for both precisions: QS_GEN(qs_vp) is qs_vp_f32 in the float build and qs_vp in
 * the double build, QS_GEN_DIRECT(qs_vp_free) its pointer-per-argument entry point
 * qs_vp_free_f32_direct / qs_vp_free_direct; QS_GENM(QS_VP, SZ_W) the matching header
 * macro. */
#if QS_REAL_IS_DOUBLE
#define QS_GEN(name) name
#define QS_GEN_DIRECT(name) name##_direct
#define QS_GENM(prefix, field) prefix##_##field
#else
#define QS_GEN(name) name##_f32
#define QS_GEN_DIRECT(name) name##_f32_direct
#define QS_GENM(prefix, field) prefix##_F32_##field
#endif

#define QS_R(x) ((qs_real)(x))

/* Finite (not NaN, not +-inf): x - x is 0 exactly for finite x and NaN otherwise.  (No
 * math.h isfinite: the float build must not depend on libm, and this is type-generic.) */
static inline int qs_finite(qs_real x)
{
  return (x - x) == QS_R(0);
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

#endif /* QS_RUNTIME_INTERNAL_H */
