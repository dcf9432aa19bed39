/*
 * pil_events.h -- the recorded input stream shared by the recorder (pil/record.c), the
 * processor-in-the-loop replay (pil/pil_main.c) and the instruction bench
 * (bench/bench_main.c).
 *
 * The stream (pil_vectors[] in pil/vectors.c) is a flat array of 32-bit words; each event
 * is   kind, n, payload[n]   where every real is the IEEE-754 bit pattern of a float and
 * n is checked against the layout below (a mismatch means the vectors are out of date with
 * respect to qs_runtime.h or the generated signatures: run `make -C firmware_c pil-record`).
 */
#ifndef PIL_EVENTS_H
#define PIL_EVENTS_H

#include <stddef.h>
#include <stdint.h>

#include "qs_controller_f32.h" /* casadi_int */
#include "qs_runtime.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Event kinds.  Runtime events first, then one direct call per generated function. */
enum {
  PIL_EV_INIT_ONBOARD = 1,   /* onboard cfg (PIL_ONBOARD_CFG_WORDS), x0[3], xdot0[3], R0[9] */
  PIL_EV_INIT_MASTER = 2,    /* master cfg (PIL_MASTER_CFG_WORDS) */
  PIL_EV_ONBOARD_STEP = 3,   /* x[3], xdot[3], R[9], dt */
  PIL_EV_ON_COMMAND = 4,     /* q[3], seq low word, seq high word, t */
  PIL_EV_SET_YAW_RATE = 5,   /* w3 */
  PIL_EV_MASTER_STEP = 6,    /* q[3], qdot[3], dt */
  PIL_EV_MASTER_FEEDBACK = 7, /* y[3], t_k */
  PIL_EV_CALL = 16           /* PIL_EV_CALL + i: generated function i of pil_gen[], its inputs
                                concatenated in argument order (numel words each) */
};

#define PIL_ONBOARD_CFG_WORDS 49
#define PIL_MASTER_CFG_WORDS 14
#define PIL_INIT_ONBOARD_WORDS (PIL_ONBOARD_CFG_WORDS + 15)
#define PIL_ONBOARD_STEP_WORDS 16
#define PIL_ON_COMMAND_WORDS 6
#define PIL_MASTER_STEP_WORDS 7
#define PIL_MASTER_FEEDBACK_WORDS 4

/* The generated float functions, in a fixed order (the call event kinds). */
typedef int (*pil_gen_fn)(const float** arg, float** res, casadi_int* iw, float* w, int mem);
typedef struct {
  const char* name;
  pil_gen_fn fn;
  casadi_int (*n_in)(void);
  casadi_int (*n_out)(void);
  const casadi_int* (*sparsity_in)(casadi_int i);
  const casadi_int* (*sparsity_out)(casadi_int i);
  int (*work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
} pil_gen_t;

enum {
  PIL_GEN_CONTROLLER = 0,
  PIL_GEN_VP,
  PIL_GEN_FILTER_STEP,
  PIL_GEN_HAPTIC,
  PIL_GEN_MASTER,
  PIL_GEN_DMIN,
  PIL_GEN_PSPM,
  PIL_GEN_GAIN_MARGINS,
  PIL_GEN_COUNT
};
/* Capacities of the callers' buffers: arg[] / res[] pointers (SZ_ARG / SZ_RES, which may
 * exceed the number of inputs / outputs), iw[], w[], and input / output reals. */
#define PIL_GEN_MAX_ARGS 64
#define PIL_GEN_MAX_IW 64
#define PIL_GEN_MAX_W 2048
#define PIL_GEN_MAX_WORDS 128

extern const pil_gen_t pil_gen[PIL_GEN_COUNT];

/** Number of reals of input (out = 0) or output (out = 1) i of generated function g. */
int pil_gen_numel(int g, int out, int i);
/** Total input words of generated function g. */
int pil_gen_in_words(int g);
/** Total output words of generated function g. */
int pil_gen_out_words(int g);
/** NULL if every generated function fits the capacities above, else the name of one that
 *  does not. */
const char* pil_gen_check_capacity(void);

/** Work arrays large enough for every generated function (single-threaded callers). */
extern casadi_int pil_gen_iw[PIL_GEN_MAX_IW];
extern float pil_gen_w[PIL_GEN_MAX_W];

/** Calls generated function g on inputs in[] (its arguments concatenated) writing its
 *  outputs concatenated into out[]; returns the function's return value. */
int pil_gen_call(int g, const float* in, float* out);

/* Bit casts. */
static inline float pil_f(uint32_t w) {
  union {
    uint32_t u;
    float f;
  } c;
  c.u = w;
  return c.f;
}
static inline uint32_t pil_u(float f) {
  union {
    uint32_t u;
    float f;
  } c;
  c.f = f;
  return c.u;
}

/* Configuration (de)serialisation: every real as its bit pattern, ints as two's complement. */
void pil_onboard_cfg_to_words(const qs_onboard_config_t* cfg, uint32_t w[PIL_ONBOARD_CFG_WORDS]);
void pil_onboard_cfg_from_words(const uint32_t w[PIL_ONBOARD_CFG_WORDS], qs_onboard_config_t* cfg);
void pil_master_cfg_to_words(const qs_master_config_t* cfg, uint32_t w[PIL_MASTER_CFG_WORDS]);
void pil_master_cfg_from_words(const uint32_t w[PIL_MASTER_CFG_WORDS], qs_master_config_t* cfg);

/* Categories the recorded stream must cover (counted by the recorder and again by the replay,
   both with pil_count_onboard_step / PIL_CAT_PSPM_PROJECTED). */
enum {
  PIL_CAT_NEAR_RIN = 0,   /* onboard step with the VP within 5% of an obstacle's r_in
                             (||p - p_o|| - r_in < 0.05 r_in) */
  PIL_CAT_PSPM_PROJECTED, /* master feedback with QS_FLAG_PSPM_PROJECTED */
  PIL_CAT_LAMBDA_FLOOR,   /* onboard step with QS_FLAG_LAMBDA_FLOOR */
  PIL_CAT_FAULT,          /* onboard step with a QS_FLAG_FAULT bit (safe command) */
  PIL_CAT_COMMAND_LIMITED, /* onboard step with QS_FLAG_COMMAND_LIMITED (||q|| above
                              command_norm_max, scaled to it) */
  PIL_CAT_VP_LIMITED,     /* onboard step with QS_FLAG_VP_STEP_LIMITED and not split: item 5's
                             limit, the path of the default configuration (vp_max_substeps = 1)
                             near an obstacle */
  PIL_CAT_VP_SUBSTEPPED,  /* onboard step with QS_FLAG_VP_SUBSTEPPED (opt-in sub-steps) */
  PIL_CAT_VP_PROVISIONAL, /* onboard step that leaves a provisional move pending (item 5's
                             rounding guard; the next step checks it) */
  PIL_CAT_COUNT
};
extern const char* const pil_cat_names[PIL_CAT_COUNT];

/** Whether an onboard step output is in the near-r_in category for configuration cfg. */
int pil_is_near_rin(const qs_onboard_config_t* cfg, const qs_onboard_output_t* out);

/** Adds an onboard step to the onboard categories of counts (all but PIL_CAT_PSPM_PROJECTED):
    cfg the configuration, s the state after the step, out its output. */
void pil_count_onboard_step(const qs_onboard_config_t* cfg, const qs_onboard_t* s,
                            const qs_onboard_output_t* out, uint32_t counts[PIL_CAT_COUNT]);

/** Expected payload length of an event kind (-1: unknown kind). */
int pil_event_words(uint32_t kind);
/** A short name of an event kind. */
const char* pil_event_name(uint32_t kind);

#ifdef __cplusplus
}
#endif

#endif /* PIL_EVENTS_H */
