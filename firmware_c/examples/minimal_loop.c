/*
 * minimal_loop.c -- the smallest flight loop around firmware_c (see README "Flight code").
 *
 * The three hooks at the top stand for the flight stack's own drivers; here they are tiny
 * stand-ins so that the example compiles and runs on the host (tests/firmware_make_test.py
 * builds and runs it).  Build it like the flight code: the sources firmware_c/src and the
 * generated float files generated/qs_NAME_f32.c, include dirs firmware_c/include and
 * generated, -DQS_MATH_F32_HEADER='"qs_math_f32.h"' -ffp-contract=off -fno-math-errno.
 */
#include <stdio.h>
#include <string.h>

#include "qs_runtime.h"

/* ---- stand-ins for the flight stack ------------------------------------------------- */
static void read_mocap(qs_real x[3], qs_real xdot[3], qs_real R[9])
{
  static const qs_real level[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  x[0] = 0; x[1] = 0; x[2] = -1; /* 1 m above the origin (NED) */
  xdot[0] = 0; xdot[1] = 0; xdot[2] = 0;
  memcpy(R, level, sizeof level);
}
static void send_to_autopilot(qs_real lam, const qs_real w[3]) { (void)lam; (void)w; }
static void send_to_master(const qs_real y[3]) { (void)y; }

int main(void)
{
  static qs_onboard_t uav; /* caller-owned state: static, or in your task's memory */
  qs_onboard_config_t cfg;
  qs_onboard_output_t out;
  qs_real x[3], xdot[3], R[9];
  const qs_real dt = (qs_real)0.005; /* 200 Hz */
  const qs_real q_cmd[3] = {(qs_real)0.02, 0, 0};
  qs_status st;
  int n;

  memset(&cfg, 0, sizeof cfg);
  cfg.m = (qs_real)0.5; cfg.g = (qs_real)9.81; /* examples/hummingbird.toml */
  cfg.b = 2; cfg.k = 2; cfg.gamma = 10; cfg.alpha = 6; cfg.eps = 2;
  cfg.eta = 10; cfg.bp = 4; cfg.epsbar = 3;
  cfg.obstacles[0].position[0] = 3; cfg.obstacles[0].position[2] = -1;
  cfg.obstacles[0].r_in = (qs_real)0.5; cfg.obstacles[0].r_out = (qs_real)1.5;
  cfg.obstacles[0].gain = 1;
  cfg.thrust_min = (qs_real)0.49; cfg.thrust_max = (qs_real)12.3;
  cfg.rate_max[0] = cfg.rate_max[1] = cfg.rate_max[2] = 3;
  cfg.command_timeout = (qs_real)0.5; cfg.command_ramp = 1;
  cfg.command_norm_max = (qs_real)0.12; /* [teleop] q_max: the bound Prop. 1 was checked with */
  cfg.heading_mode = QS_HEADING_HOLD; cfg.heading_gain = 1;
  cfg.heading_ref_cos = 1; cfg.heading_ref_sin = 0;
  cfg.orthonormality_tol = (qs_real)1e-3; cfg.vp_step_fraction = (qs_real)0.25;
  cfg.vp_max_substeps = 1; /* limit the VP step near r_in, never split it: one VP evaluation
                            * per step; below 200 Hz 8 follows the exact VP (docs/firmware.md
                            * item 5) */

  read_mocap(x, xdot, R);
  st = qs_onboard_init(&uav, &cfg, x, xdot, R); /* validates the gains (qs_gain_margins) */
  if (st != QS_OK) {
    fprintf(stderr, "init refused: %s\n", qs_status_string(st));
    return 1;
  }
  (void)qs_onboard_set_period(&uav, dt); /* fixed rate: no step evaluates an exponential */
  for (n = 0; n < 400; ++n) {                   /* the fixed-rate loop: 2 s */
    if (n % 2 == 0) {                           /* a master packet (normally from the radio ISR) */
      qs_onboard_on_command(&uav, q_cmd, (uint64_t)n, uav.time);
    }
    read_mocap(x, xdot, R);
    st = qs_onboard_step(&uav, x, xdot, R, dt, &out); /* out never holds NaN */
    send_to_autopilot(out.lam, out.w);           /* safe command on faults */
    send_to_master(out.y);
    if (st != QS_OK) {
      fprintf(stderr, "step %d: %s (flags 0x%lx)\n", n, qs_status_string(st),
              (unsigned long)out.flags);
    }
  }
  printf("lambda %.3f N, VP x %.3f m\n", (double)out.lam, (double)out.p[0]);
  return 0;
}
