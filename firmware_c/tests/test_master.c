/* test_master.c -- qs_master_init / step / on_feedback: (19) and PSPM. */
#include "qs_test.h"

#include <stdint.h>

static qs_master_config_t default_mcfg(void)
{
  qs_master_config_t c;
  int i;
  memset(&c, 0, sizeof c);
  for (i = 0; i < 3; ++i) {
    c.B[i] = QS_R(1.0);
    c.K1[i] = QS_R(10.0);
    c.K[i] = QS_R(30.0);
  }
  c.K[2] = QS_R(20.0); /* anisotropic */
  c.E0 = QS_R(0.05);
  c.E_max = QS_R(0.2);
  c.q0[0] = QS_R(0.01);
  c.q0[1] = QS_R(-0.02);
  c.q0[2] = QS_R(0.0);
  return c;
}

static uint64_t lcg(uint64_t* s)
{
  *s = *s * 6364136223846793005ull + 1442695040888963407ull;
  return *s >> 32;
}

/* Uniform in [-1, 1). */
static double urand(uint64_t* s)
{
  return (double)lcg(s) / 2147483648.0 - 1.0;
}

static void test_master_init_and_config_checks(void)
{
  qs_master_config_t c = default_mcfg();
  qs_master_t s;
  int which;
  QS_CHECK(qs_master_init(&s, &c) == QS_OK);
  QS_CHECK(s.E == c.E0 && s.time == 0 && s.t_last == 0);
  QS_CHECK(s.ybar[0] == c.q0[0] && s.q_last[1] == c.q0[1] && s.q_hi[0] == c.q0[0] &&
           s.q_lo[1] == c.q0[1]);
  QS_CHECK(s.feedbacks == 0u && s.projections == 0u && s.flags == 0u && s.discarded == 0);
  QS_CHECK(qs_master_init(NULL, &c) == QS_ERR_NULL);
  QS_CHECK(qs_master_init(&s, NULL) == QS_ERR_NULL);
  for (which = 0; which < 11; ++which) {
    const char* expect = NULL;
    const char* got;
    c = default_mcfg();
    switch (which) {
    case 0: c.B[1] = 0; expect = "B[i]: finite and > 0"; break;
    case 1: c.B[0] = (qs_real)NAN; expect = "B[i]: finite and > 0"; break;
    case 2: c.K1[2] = QS_R(-1.0); expect = "K1[i]: finite and > 0"; break;
    case 3: c.K1[0] = (qs_real)INFINITY; expect = "K1[i]: finite and > 0"; break;
    case 4: c.K[0] = 0; expect = "K[i]: finite and > 0"; break;
    case 5: c.E0 = QS_R(-0.01); expect = "E0: finite and >= 0"; break;
    case 6: c.E0 = (qs_real)NAN; expect = "E0: finite and >= 0"; break;
    case 7: c.E_max = QS_R(0.01); expect = "E_max: finite and >= E0"; break;
    case 8: c.E_max = (qs_real)INFINITY; expect = "E_max: finite and >= E0"; break;
    case 9: c.q0[2] = (qs_real)NAN; expect = "q0: finite"; break;
    default: c.E_max = c.E0; expect = NULL; break; /* E_max = E0 is valid */
    }
    got = qs_master_config_problem(&c);
    if (expect == NULL) {
      QS_CHECK(got == NULL);
      QS_CHECK(qs_master_init(&s, &c) == QS_OK);
    } else {
      QS_CHECK(got != NULL && strcmp(got, expect) == 0);
      QS_CHECK(qs_master_init(&s, &c) == QS_ERR_CONFIG);
      QS_CHECK(s.E == 0 && s.cfg.B[0] == 0);
    }
  }
  QS_CHECK(strcmp(qs_master_config_problem(NULL), "cfg is NULL") == 0);
}

static void test_master_step_tau_and_extremes(void)
{
  qs_master_config_t c = default_mcfg();
  qs_master_t s;
  qs_real tau[3];
  const qs_real q1[3] = {QS_R(0.05), QS_R(-0.03), QS_R(0.01)};
  const qs_real q2[3] = {QS_R(-0.02), QS_R(0.04), QS_R(0.00)};
  const qs_real qd[3] = {QS_R(0.1), QS_R(-0.2), QS_R(0.3)};
  qs_real bad[3] = {0, 0, 0};
  int i;
  QS_CHECK(qs_master_init(&s, &c) == QS_OK);
  QS_CHECK(qs_master_step(&s, q1, qd, QS_R(0.001), tau) == QS_OK);
  for (i = 0; i < 3; ++i) {
    const double ref = -(double)c.B[i] * (double)qd[i] - (double)c.K1[i] * (double)q1[i] -
                       (double)c.K[i] * ((double)q1[i] - (double)c.q0[i]);
    QS_CHECK_NEAR(tau[i], ref, 1e-5);
  }
  QS_CHECK(qs_master_step(&s, q2, qd, QS_R(0.001), tau) == QS_OK);
  for (i = 0; i < 3; ++i) {
    qs_real hi = c.q0[i], lo = c.q0[i];
    if (q1[i] > hi) hi = q1[i];
    if (q2[i] > hi) hi = q2[i];
    if (q1[i] < lo) lo = q1[i];
    if (q2[i] < lo) lo = q2[i];
    QS_CHECK(s.q_hi[i] == hi && s.q_lo[i] == lo);
    QS_CHECK(s.q_last[i] == q2[i]);
  }
  QS_CHECK_NEAR(s.time, 0.002, 1e-9);
  /* Bad inputs: tau = 0, state unchanged. */
  {
    const qs_master_t before = s;
    bad[1] = (qs_real)NAN;
    tau[0] = QS_R(1.0);
    QS_CHECK(qs_master_step(&s, bad, qd, QS_R(0.001), tau) == QS_ERR_INPUT);
    QS_CHECK(tau[0] == 0 && tau[1] == 0 && tau[2] == 0);
    QS_CHECK(qs_master_step(&s, q1, bad, QS_R(0.001), tau) == QS_ERR_INPUT);
    QS_CHECK(qs_master_step(&s, q1, qd, 0, tau) == QS_ERR_INPUT);
    QS_CHECK(qs_master_step(&s, q1, qd, (qs_real)NAN, tau) == QS_ERR_INPUT);
    /* finite but no haptic period: refused (two of 3e38 made the clock NaN for good) */
    QS_CHECK(qs_master_step(&s, q1, qd, QS_R(QS_DT_MAX) * QS_R(1.001), tau) == QS_ERR_INPUT);
    QS_CHECK(qs_master_step(&s, q1, qd, QS_R(3e38), tau) == QS_ERR_INPUT);
    QS_CHECK(memcmp(&before, &s, sizeof s) == 0);
    QS_CHECK(qs_master_step(NULL, q1, qd, QS_R(0.001), tau) == QS_ERR_NULL);
    QS_CHECK(qs_master_step(&s, q1, qd, QS_R(0.001), NULL) == QS_ERR_NULL);
  }
}

/* D_min of the closed interval is sum B_i (q_hi - q_lo)^2 / T, T = t_k - t_last. */
static void test_master_dmin_interval(void)
{
  qs_master_config_t c = default_mcfg();
  qs_master_t s;
  qs_real tau[3];
  const qs_real qd[3] = {0, 0, 0};
  const qs_real y[3] = {QS_R(0.01), QS_R(-0.02), 0}; /* = q0: no energy needed */
  double ref = 0.0;
  int n;
  int i;
  c.E_max = QS_R(100.0);
  QS_CHECK(qs_master_init(&s, &c) == QS_OK);
  QS_CHECK(qs_master_on_feedback(&s, y, 0) == QS_OK); /* T = 0: Dmin = 0 */
  QS_CHECK(s.Dmin_last == 0);
  for (n = 0; n < 100; ++n) {
    qs_real q[3];
    q[0] = (qs_real)(0.01 + 0.02 * sin(0.1 * n));
    q[1] = (qs_real)(-0.02 + 0.01 * cos(0.07 * n));
    q[2] = (qs_real)(0.001 * n);
    QS_CHECK(qs_master_step(&s, q, qd, QS_R(0.001), tau) == QS_OK);
  }
  for (i = 0; i < 3; ++i) {
    const double d = (double)s.q_hi[i] - (double)s.q_lo[i];
    ref += (double)c.B[i] * d * d;
  }
  ref /= 0.1;
  QS_CHECK(qs_master_on_feedback(&s, y, QS_R(0.1)) == QS_OK);
  QS_CHECK_NEAR(s.Dmin_last, ref, 1e-5 * ref + 1e-9);
  QS_CHECK(s.t_last == QS_R(0.1));
  for (i = 0; i < 3; ++i) {
    QS_CHECK(s.q_hi[i] == s.q_last[i] && s.q_lo[i] == s.q_last[i]);
  }
  /* Out-of-order or invalid feedback: ignored. */
  {
    const qs_master_t before = s;
    qs_real yn[3] = {0, (qs_real)NAN, 0};
    QS_CHECK(qs_master_on_feedback(&s, y, QS_R(0.05)) == QS_ERR_INPUT);
    QS_CHECK(qs_master_on_feedback(&s, yn, QS_R(0.2)) == QS_ERR_INPUT);
    QS_CHECK(qs_master_on_feedback(&s, y, (qs_real)NAN) == QS_ERR_INPUT);
    QS_CHECK(qs_master_on_feedback(NULL, y, QS_R(0.2)) == QS_ERR_NULL);
    QS_CHECK(qs_master_on_feedback(&s, NULL, QS_R(0.2)) == QS_ERR_NULL);
    QS_CHECK(memcmp(&before, &s, sizeof s) == 0);
  }
  /* A stamp far ahead of the clock is taken at the clock (counted): it does not make every
   * later feedback "older" than t_last. */
  QS_CHECK(s.stamps_ahead == 0u);
  QS_CHECK(qs_master_step(&s, s.q_last, qd, QS_R(0.001), tau) == QS_OK);
  QS_CHECK(qs_master_on_feedback(&s, y, QS_R(1e30)) == QS_OK);
  QS_CHECK(s.t_last == s.time && s.stamps_ahead == 1u && s.feedbacks == 3u);
  QS_CHECK(qs_master_step(&s, s.q_last, qd, QS_R(0.001), tau) == QS_OK);
  QS_CHECK(qs_master_on_feedback(&s, y, s.time) == QS_OK);
  QS_CHECK(s.t_last == s.time && s.stamps_ahead == 1u && s.feedbacks == 4u);
}

/* Random teleoperation with wild feedback: E stays in [0, E_max], the books balance, and
 * modulation happens exactly when y would overdraw the reservoir. */
static void test_master_pspm_invariants(void)
{
  qs_master_config_t c = default_mcfg();
  qs_master_t s;
  uint64_t seed = 4242u;
  double q[3] = {0.01, -0.02, 0.0};
  double discarded_sum = 0.0;
  uint32_t projections = 0;
  qs_real t = 0;
  int k;
  int i;
  const double rel = QS_REAL_IS_DOUBLE ? 1e-9 : 2e-4;
  QS_CHECK(qs_master_init(&s, &c) == QS_OK);
  for (k = 0; k < 3000; ++k) {
    const int steps = 1 + (int)(lcg(&seed) % 40u);
    qs_real y[3];
    qs_real tau[3];
    double E_prev = (double)s.E;
    double ybar_prev[3];
    double qk[3];
    double beta;
    double after;
    double dP;
    int n;
    for (n = 0; n < steps; ++n) {
      qs_real qr[3];
      qs_real qdr[3];
      for (i = 0; i < 3; ++i) {
        const double qd = 0.3 * urand(&seed);
        q[i] += qd * 0.001;
        qr[i] = (qs_real)q[i];
        qdr[i] = (qs_real)qd;
      }
      QS_CHECK(qs_master_step(&s, qr, qdr, QS_R(0.001), tau) == QS_OK);
    }
    t = t + (qs_real)steps * QS_R(0.001);
    for (i = 0; i < 3; ++i) {
      /* Mostly near the device, sometimes a large jump (delayed / corrupted feedback). */
      const double spread = (lcg(&seed) % 8u == 0u) ? 0.5 : 0.01;
      y[i] = (qs_real)((double)s.q_last[i] + spread * urand(&seed));
      ybar_prev[i] = (double)s.ybar[i];
      qk[i] = (double)s.q_last[i];
    }
    E_prev = (double)s.E;
    QS_CHECK(qs_master_on_feedback(&s, y, t) == QS_OK);
    QS_CHECK(s.E >= 0);
    QS_CHECK(s.E <= c.E_max);
    /* Reservoir books: E + discarded_k = E_prev + Dmin - DeltaP at the chosen ybar. */
    dP = 0.0;
    beta = 0.0;
    for (i = 0; i < 3; ++i) {
      const double a = qk[i] - (double)s.ybar[i];
      const double b = qk[i] - ybar_prev[i];
      dP += 0.5 * (double)c.K[i] * (a * a - b * b);
      beta += (double)c.K[i] * b * b;
    }
    beta = E_prev + (double)s.Dmin_last + 0.5 * beta; /* energy available for ||q - ybar||_K^2/2 */
    after = E_prev + (double)s.Dmin_last - dP;
    if (s.flags & QS_FLAG_PSPM_PROJECTED) {
      ++projections;
      QS_CHECK(s.E == 0);                        /* the constraint is active */
      QS_CHECK_NEAR(after, 0.0, rel * (beta + 1e-3) + 1e-7); /* on the ellipsoid */
      {
        /* ybar is on the segment-like KKT path: closer to q than y is. */
        double dy = 0.0, db = 0.0;
        for (i = 0; i < 3; ++i) {
          dy += ((double)y[i] - qk[i]) * ((double)y[i] - qk[i]);
          db += ((double)s.ybar[i] - qk[i]) * ((double)s.ybar[i] - qk[i]);
        }
        QS_CHECK(db <= dy * (1.0 + 1e-6));
      }
    } else {
      double disc;
      for (i = 0; i < 3; ++i) {
        QS_CHECK(s.ybar[i] == y[i]); /* feasible: passed through */
      }
      disc = after > (double)c.E_max ? after - (double)c.E_max : 0.0;
      QS_CHECK_NEAR((double)s.E + disc, after, rel * (fabs(after) + 1e-3) + 1e-7);
    }
    discarded_sum = (double)s.discarded;
  }
  printf("  PSPM: %u of 3000 feedbacks modulated, %.4g J discarded by the ceiling\n",
         (unsigned)projections, discarded_sum);
  QS_CHECK(s.feedbacks == 3000u);
  QS_CHECK(s.projections == projections);
  QS_CHECK(projections > 50u && projections < 2950u);
  QS_CHECK(discarded_sum > 0.0);
}

/* The discarded total is the sum of the per-feedback cuts of the ceiling. */
static void test_master_ceiling_bookkeeping(void)
{
  qs_master_config_t c = default_mcfg();
  qs_master_t s;
  qs_real tau[3];
  const qs_real qd[3] = {0, 0, 0};
  qs_real q[3];
  qs_real y[3];
  double before;
  int i;
  c.E0 = QS_R(0.2);
  c.E_max = QS_R(0.2); /* full reservoir: any harvested energy is cut */
  QS_CHECK(qs_master_init(&s, &c) == QS_OK);
  /* Device moves by 0.02 m per axis in 10 ms: D_min = sum B (0.02)^2 / 0.01 = 0.12 J. */
  for (i = 0; i < 3; ++i) {
    q[i] = c.q0[i] + QS_R(0.02);
  }
  QS_CHECK(qs_master_step(&s, q, qd, QS_R(0.01), tau) == QS_OK);
  for (i = 0; i < 3; ++i) {
    y[i] = s.ybar[i]; /* ybar unchanged: Delta P = 0 */
  }
  before = (double)s.discarded;
  QS_CHECK(qs_master_on_feedback(&s, y, QS_R(0.01)) == QS_OK);
  QS_CHECK(!(s.flags & QS_FLAG_PSPM_PROJECTED));
  QS_CHECK_NEAR(s.Dmin_last, 0.12, 1e-6);
  QS_CHECK(s.E == c.E_max);
  QS_CHECK_NEAR((double)s.discarded - before, 0.12, 1e-6);
  QS_CHECK(s.projections == 0u && s.feedbacks == 1u);
  /* A feedback far away: modulated, E = 0, flag, count. */
  for (i = 0; i < 3; ++i) {
    y[i] = s.q_last[i] + QS_R(1.0);
  }
  QS_CHECK(qs_master_on_feedback(&s, y, QS_R(0.02)) == QS_OK);
  QS_CHECK(s.flags & QS_FLAG_PSPM_PROJECTED);
  QS_CHECK(s.E == 0 && s.projections == 1u && s.feedbacks == 2u);
  /* Then an unmodulated one clears the flag. */
  for (i = 0; i < 3; ++i) {
    y[i] = s.ybar[i];
  }
  QS_CHECK(qs_master_on_feedback(&s, y, QS_R(0.03)) == QS_OK);
  QS_CHECK(s.flags == 0u);
}

/* docs/firmware.md "Clock": the master clock is compensated too; from 48 h (where a plain
 * float sum no longer moves by 1 ms) 1 s of 1 ms steps advances it by 1 s. */
static void test_master_clock_after_48h(void)
{
  qs_master_config_t c = default_mcfg();
  qs_master_t s;
  qs_real tau[3];
  const qs_real dt = QS_R(0.001);
  const double start = 48.0 * 3600.0;
  qs_real naive = (qs_real)start;
  double clock;
  int n;
  QS_CHECK(qs_master_init(&s, &c) == QS_OK);
  QS_CHECK(s.time == 0 && s.time_lo == 0);
  s.time = (qs_real)start; /* exactly representable */
  for (n = 0; n < 1000; ++n) {
    QS_CHECK(qs_master_step(&s, c.q0, c.q0, dt, tau) == QS_OK);
    naive = naive + dt;
  }
  clock = (double)s.time + (double)s.time_lo;
  /* Float: the clock's bound, 2 u^2 (time + dt) per step with u = 2^-24, 1.2e-6 s here
   * (measured 5.7e-8 s: two floats resolve 172801 s only to 2^-31 s).  Double: both sides
   * are rounded to one double here (ulp(172801) / 2 = 1.5e-11 s). */
  QS_CHECK_NEAR(clock, start + 1000.0 * (double)dt,
                QS_REAL_IS_DOUBLE ? 1e-10 : 1000.0 * 0x1p-47 * (start + 1.0));
#if !QS_REAL_IS_DOUBLE
  QS_CHECK(naive == (qs_real)start); /* plain float: 1 ms < ulp(172800) / 2 */
#endif
}

void qs_suite_master(void)
{
  QS_RUN(test_master_init_and_config_checks);
  QS_RUN(test_master_step_tau_and_extremes);
  QS_RUN(test_master_dmin_interval);
  QS_RUN(test_master_pspm_invariants);
  QS_RUN(test_master_ceiling_bookkeeping);
  QS_RUN(test_master_clock_after_48h);
}
