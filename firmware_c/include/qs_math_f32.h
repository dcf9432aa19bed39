/*
 * qs_math_f32.h -- portable, bit-reproducible float math for quadstep.
 *
 * The generated single-precision code (generated/qs_*_f32.c) calls its float math through
 * the macros QS_EXPF, QS_SQRTF, QS_FMINF and QS_FMAXF and includes this header when it is
 * compiled with -DQS_MATH_F32_HEADER='"qs_math_f32.h"'.  The functions below use only IEEE
 * single-precision +, -, *, conversions and integer bit manipulation, so a host build
 * (x86-64 SSE) and a Cortex-M4F build (FPv4-SP) compute the same bits, which host libm and
 * newlib do not (they differ by an ulp on expf for about 1 input in 10).
 *
 * Requirements for bit-identical results on every target:
 *   - compile with -ffp-contract=off (no fused multiply-add), without -ffast-math, and
 *     with -fno-math-errno (so __builtin_sqrtf is the bare vsqrt.f32 / sqrtss);
 *   - FLT_EVAL_METHOD == 0 (no excess precision: true on x86-64 SSE and on the M4F FPU);
 *   - the FPU in its reset state: round to nearest even, no flush-to-zero (FPSCR.FZ = 0 on
 *     the M4F, MXCSR.FTZ = DAZ = 0 on x86).
 * NaN results are NaN on every target, but the sign and payload of a NaN *created* by an
 * invalid operation (e.g. sqrt(-1)) are target-specific (x86 makes 0xffc00000, ARM the
 * default NaN 0x7fc00000); a NaN input is returned unchanged by every function here.
 *
 * All functions are pure, reentrant and interrupt-safe (no state, no errno).
 * Stack: none (register-only leaf functions: 0 B each on the Cortex-M4F, separately compiled,
 * as `make -C firmware_c size` reports; linked with -flto they are inlined into their callers,
 * whose figures include them).
 */
#ifndef QS_MATH_F32_H
#define QS_MATH_F32_H

#ifdef __cplusplus
extern "C" {
#endif

/** e^x, for every float x.  Max error <= 1 ulp (measured against a double reference
 *  over every float input; see tests/test_math.c and `make expf-exhaustive`).
 *  Special values: NaN -> the same NaN; +inf -> +inf; -inf -> +0; x > 88.7228317
 *  (largest float with e^x < FLT_MAX) -> +inf; x < -103.972076 -> +0; results below
 *  FLT_MIN are correctly scaled subnormals (gradual underflow). */
float qs_expf(float x);

/** IEEE-754 correctly rounded square root (x < 0 -> NaN, sqrt(-0) = -0, sqrt(+inf) = +inf). */
float qs_sqrtf(float x);

/** C99 fminf: the smaller argument; a NaN argument is ignored (both NaN: returns y).
 *  Zeros of either sign compare equal in C, so the choice is made explicit:
 *  qs_fminf(-0, +0) = qs_fminf(+0, -0) = -0. */
float qs_fminf(float x, float y);

/** C99 fmaxf: the larger argument; a NaN argument is ignored (both NaN: returns y).
 *  qs_fmaxf(-0, +0) = qs_fmaxf(+0, -0) = +0. */
float qs_fmaxf(float x, float y);

/* Routing of the generated code's float math (see generated/qs_*_f32.c). */
#define QS_EXPF qs_expf
#define QS_SQRTF qs_sqrtf
#define QS_FMINF qs_fminf
#define QS_FMAXF qs_fmaxf

#ifdef __cplusplus
}
#endif

#endif /* QS_MATH_F32_H */
