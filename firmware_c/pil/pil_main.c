/*
 * pil_main.c -- processor-in-the-loop replay of the recorded input stream (pil/vectors.c).
 *
 * Built twice from the same sources: for the Cortex-M4F (QEMU mps2-an386, semihosting) and
 * for the host (gcc), both float, both -ffp-contract=off, both with firmware_c's portable
 * math (qs_math_f32.h).  Every event of the stream is fed to the float runtime
 * (qs_onboard_init/step/on_command/set_yaw_rate, qs_master_init/step/on_feedback) or, for
 * the direct-call events, to the generated qs_*_f32 function; every result is printed as
 * raw 32-bit hex words, one line per event.  `make pil` requires the two outputs to be
 * byte-identical.  NaNs are printed as 7fc00000 whatever their sign and payload: the
 * default NaN of x86 SSE (ffc00000) and of the ARM FPU (7fc00000) differ, the value does
 * not.  Integer words (status, flags, counters) are printed as they are.
 *
 * The last lines give the category counts of the replay (pil_events.h); the exit status is
 * 0 only if the stream has >= PIL_MIN_VECTORS input vectors, every category was hit, and
 * no onboard output contained a NaN (qs_runtime.h: "out ... never contains NaN").
 */
#include <stdio.h>
#include <string.h>

#include "pil_events.h"
#include "qs_runtime.h"
#include "vectors.h"

#define PIL_MIN_VECTORS 1000

/* ---- output: hex words, buffered ---------------------------------------------------- */

static char obuf[8192];
static size_t olen;

static void flush_out(void) {
  if (olen) fwrite(obuf, 1, olen, stdout);
  olen = 0;
}
static void put_char(char ch) {
  if (olen == sizeof obuf) flush_out();
  obuf[olen++] = ch;
}
static void put_str(const char* s) {
  while (*s) put_char(*s++);
}
static void put_dec(uint32_t v) {
  char t[11];
  int n = 0;
  do {
    t[n++] = (char)('0' + v % 10u);
    v /= 10u;
  } while (v);
  while (n) put_char(t[--n]);
}
static void put_word(uint32_t w) {
  static const char hex[] = "0123456789abcdef";
  put_char(' ');
  for (int s = 28; s >= 0; s -= 4) put_char(hex[(w >> s) & 0xFu]);
}
static uint32_t canon(uint32_t w) {
  return ((w & 0x7F800000u) == 0x7F800000u && (w & 0x007FFFFFu)) ? 0x7FC00000u : w;
}
static void put_real(qs_real v) { put_word(canon(pil_u((float)v))); }
static void put_reals(const qs_real* v, int n) {
  for (int i = 0; i < n; i++) put_real(v[i]);
}
static void put_int(int32_t v) { put_word((uint32_t)v); }
static void begin_line(uint32_t idx, const char* what) {
  put_dec(idx);
  put_char(' ');
  put_str(what);
}
static void end_line(void) { put_char('\n'); }

/* ---- replay -------------------------------------------------------------------------- */

static qs_onboard_t onboard;
static qs_onboard_config_t onboard_cfg;
static qs_master_t master;
static uint32_t counts[PIL_CAT_COUNT];
static uint32_t nan_outputs;

static void reals_from(const uint32_t* w, qs_real* v, int n) {
  for (int i = 0; i < n; i++) v[i] = (qs_real)pil_f(w[i]);
}

static int has_nan(const qs_real* v, int n) {
  for (int i = 0; i < n; i++)
    if (v[i] != v[i]) return 1;
  return 0;
}

static void print_onboard_state(void) {
  put_real(onboard.time);
  put_real(onboard.lam);
  put_reals(onboard.qbar, 3);
  put_reals(onboard.qbar_dot, 3);
  put_reals(onboard.p, 3);
  put_reals(onboard.q_used, 3);
  put_word(onboard.flags);
  put_word(onboard.steps);
  put_word(onboard.faults);
}

static void print_master_state(void) {
  put_real(master.time);
  put_real(master.E);
  put_reals(master.ybar, 3);
  put_reals(master.q_last, 3);
  put_reals(master.q_hi, 3);
  put_reals(master.q_lo, 3);
  put_real(master.t_last);
  put_real(master.Dmin_last);
  put_real(master.discarded);
  put_word(master.feedbacks);
  put_word(master.projections);
  put_word(master.flags);
}

static void ev_onboard_init(const uint32_t* p) {
  qs_real x0[3], xdot0[3], R0[9];
  pil_onboard_cfg_from_words(p, &onboard_cfg);
  reals_from(p + PIL_ONBOARD_CFG_WORDS, x0, 3);
  reals_from(p + PIL_ONBOARD_CFG_WORDS + 3, xdot0, 3);
  reals_from(p + PIL_ONBOARD_CFG_WORDS + 6, R0, 9);
  qs_status st = qs_onboard_init(&onboard, &onboard_cfg, x0, xdot0, R0);
  put_int(st);
  print_onboard_state();
}

static void ev_onboard_step(const uint32_t* p) {
  qs_real x[3], xdot[3], R[9], dt;
  qs_onboard_output_t out;
  reals_from(p, x, 3);
  reals_from(p + 3, xdot, 3);
  reals_from(p + 6, R, 9);
  dt = (qs_real)pil_f(p[15]);
  memset(&out, 0xA5, sizeof out); /* "always fully written" */
  qs_status st = qs_onboard_step(&onboard, x, xdot, R, dt, &out);
  put_int(st);
  put_real(out.lam);
  put_reals(out.w, 3);
  put_reals(out.y, 3);
  put_reals(out.v_e, 3);
  put_reals(out.p, 3);
  put_reals(out.pdot, 3);
  put_real(out.phi);
  put_word(out.flags);
  print_onboard_state();
  pil_count_onboard_step(&onboard_cfg, &onboard, &out, counts);
  if (has_nan(&out.lam, 1) || has_nan(out.w, 3) || has_nan(out.y, 3) || has_nan(out.v_e, 3) ||
      has_nan(out.p, 3) || has_nan(out.pdot, 3) || has_nan(&out.phi, 1))
    nan_outputs++;
}

static void ev_on_command(const uint32_t* p) {
  qs_real q[3];
  reals_from(p, q, 3);
  uint64_t seq = (uint64_t)p[3] | ((uint64_t)p[4] << 32);
  qs_status st = qs_onboard_on_command(&onboard, q, seq, (qs_real)pil_f(p[5]));
  put_int(st);
  put_word(onboard.mailbox.generation);
  for (int i = 0; i < 3; i++) put_real(onboard.mailbox.q[i]);
  put_real(onboard.mailbox.t);
  put_word((uint32_t)onboard.mailbox.seq);
  put_word((uint32_t)(onboard.mailbox.seq >> 32));
  put_word(onboard.mailbox.accepted);
  put_word(onboard.mailbox.ignored);
  put_int(onboard.mailbox.has_command);
}

static void ev_set_yaw_rate(const uint32_t* p) {
  qs_status st = qs_onboard_set_yaw_rate(&onboard, (qs_real)pil_f(p[0]));
  put_int(st);
  put_real(onboard.w3_external);
}

static void ev_master_init(const uint32_t* p) {
  qs_master_config_t cfg;
  pil_master_cfg_from_words(p, &cfg);
  qs_status st = qs_master_init(&master, &cfg);
  put_int(st);
  print_master_state();
}

static void ev_master_step(const uint32_t* p) {
  qs_real q[3], qdot[3], tau[3];
  reals_from(p, q, 3);
  reals_from(p + 3, qdot, 3);
  memset(tau, 0xA5, sizeof tau);
  qs_status st = qs_master_step(&master, q, qdot, (qs_real)pil_f(p[6]), tau);
  put_int(st);
  put_reals(tau, 3);
  put_real(master.time);
  put_reals(master.q_hi, 3);
  put_reals(master.q_lo, 3);
}

static void ev_master_feedback(const uint32_t* p) {
  qs_real y[3];
  reals_from(p, y, 3);
  qs_status st = qs_master_on_feedback(&master, y, (qs_real)pil_f(p[3]));
  put_int(st);
  print_master_state();
  if (st == QS_OK && (master.flags & QS_FLAG_PSPM_PROJECTED)) counts[PIL_CAT_PSPM_PROJECTED]++;
}

static void ev_call(int g, const uint32_t* p) {
  static float in[PIL_GEN_MAX_WORDS], out[PIL_GEN_MAX_WORDS];
  int k = pil_gen_in_words(g), m = pil_gen_out_words(g);
  for (int i = 0; i < k; i++) in[i] = pil_f(p[i]);
  for (int i = 0; i < m; i++) out[i] = pil_f(0xA5A5A5A5u);
  int rc = pil_gen_call(g, in, out);
  put_int(rc);
  for (int i = 0; i < m; i++) put_word(canon(pil_u(out[i])));
}

int main(void) {
  const uint32_t* v = pil_vectors;
  const uint32_t* end = pil_vectors + pil_vectors_words;
  uint32_t idx = 0, inputs = 0, bad = 0;

  const char* too_big = pil_gen_check_capacity();
  if (too_big) {
    printf("error: %s exceeds the replay's buffers (pil_events.h PIL_GEN_MAX_*)\n", too_big);
    return 2;
  }

  while (v < end) {
    uint32_t kind = v[0], n = v[1];
    const uint32_t* p = v + 2;
    int want = pil_event_words(kind);
    if (want < 0 || (uint32_t)want != n || p + n > end) {
      flush_out();
      printf("error: event %lu (kind %lu, %lu words, expected %d): vectors out of date with the "
             "runtime or the generated signatures; run `make -C firmware_c pil-record`\n",
             (unsigned long)idx, (unsigned long)kind, (unsigned long)n, want);
      return 2;
    }
    begin_line(idx, pil_event_name(kind));
    switch (kind) {
      case PIL_EV_INIT_ONBOARD: ev_onboard_init(p); break;
      case PIL_EV_INIT_MASTER: ev_master_init(p); break;
      case PIL_EV_ONBOARD_STEP: ev_onboard_step(p); inputs++; break;
      case PIL_EV_ON_COMMAND: ev_on_command(p); inputs++; break;
      case PIL_EV_SET_YAW_RATE: ev_set_yaw_rate(p); inputs++; break;
      case PIL_EV_MASTER_STEP: ev_master_step(p); inputs++; break;
      case PIL_EV_MASTER_FEEDBACK: ev_master_feedback(p); inputs++; break;
      default: ev_call((int)(kind - PIL_EV_CALL), p); inputs++; break;
    }
    end_line();
    v = p + n;
    idx++;
  }

  put_str("summary events ");
  put_dec(idx);
  put_str(" input_vectors ");
  put_dec(inputs);
  end_line();
  put_str("categories");
  for (int c = 0; c < PIL_CAT_COUNT; c++) {
    put_char(' ');
    put_str(pil_cat_names[c]);
    put_char('=');
    put_dec(counts[c]);
    if (counts[c] == 0) bad++;
  }
  end_line();
  put_str("recorded  ");
  for (int c = 0; c < PIL_CAT_COUNT; c++) {
    put_char(' ');
    put_str(pil_cat_names[c]);
    put_char('=');
    put_dec(pil_recorded_counts[c]);
  }
  end_line();
  put_str("nan_in_onboard_outputs ");
  put_dec(nan_outputs);
  end_line();
  flush_out();
  if (inputs < PIL_MIN_VECTORS) {
    printf("FAIL: only %lu input vectors (need >= %d)\n", (unsigned long)inputs, PIL_MIN_VECTORS);
    return 1;
  }
  if (bad) {
    printf("FAIL: %lu categories not hit by the replay\n", (unsigned long)bad);
    return 1;
  }
  if (nan_outputs) {
    printf("FAIL: %lu onboard outputs contained NaN\n", (unsigned long)nan_outputs);
    return 1;
  }
  printf("replay ok\n");
  fflush(stdout);
  return 0;
}
