/*
 * qs_icount.c -- a tiny QEMU TCG plugin (plugin API v1, QEMU 7.2) that counts the guest
 * instructions executed between marker addresses.
 *
 * Debian's qemu-system-arm loads plugins but ships no qemu-plugin.h, so the few API
 * functions used here are declared below (their signatures are those of QEMU 7.2's
 * include/qemu/qemu-plugin.h, API version 1).  Nothing else is needed to build:
 *   gcc -shared -fPIC -O2 -o libqs_icount.so qs_icount.c
 *
 * Arguments (-plugin libqs_icount.so,mark=0xADDR,out=FILE):
 *   mark  address of the marker function bench_mark() (bit 0, the Thumb bit, is ignored)
 *   out   file to write to (default: stderr)
 * Every executed guest instruction adds 1 to a counter (inline, per instruction, so the
 * count is exact even when a translation block is left early).  Each time the first
 * instruction of the marker executes, the current count is appended to a list; at exit
 * the plugin writes "total N" and one "mark C" line per marker hit, in order.  The bench
 * program labels the intervals between consecutive marks (tools/bench_report.py).
 */
#include <inttypes.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- the subset of qemu-plugin.h (API v1) used here ------------------------------- */
#define QEMU_PLUGIN_EXPORT __attribute__((visibility("default")))
typedef uint64_t qemu_plugin_id_t;
typedef struct qemu_info_t qemu_info_t; /* only passed through */
struct qemu_plugin_tb;
struct qemu_plugin_insn;
enum qemu_plugin_cb_flags { QEMU_PLUGIN_CB_NO_REGS, QEMU_PLUGIN_CB_R_REGS, QEMU_PLUGIN_CB_RW_REGS };
enum qemu_plugin_op { QEMU_PLUGIN_INLINE_ADD_U64 };
typedef void (*qemu_plugin_simple_cb_t)(qemu_plugin_id_t id);
typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t id, void* userdata);
typedef void (*qemu_plugin_vcpu_udata_cb_t)(unsigned int vcpu_index, void* userdata);
typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t id, struct qemu_plugin_tb* tb);

void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id, qemu_plugin_vcpu_tb_trans_cb_t cb);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb* tb);
struct qemu_plugin_insn* qemu_plugin_tb_get_insn(const struct qemu_plugin_tb* tb, size_t idx);
uint64_t qemu_plugin_insn_vaddr(const struct qemu_plugin_insn* insn);
void qemu_plugin_register_vcpu_insn_exec_inline(struct qemu_plugin_insn* insn,
                                                enum qemu_plugin_op op, void* ptr, uint64_t imm);
void qemu_plugin_register_vcpu_insn_exec_cb(struct qemu_plugin_insn* insn,
                                            qemu_plugin_vcpu_udata_cb_t cb,
                                            enum qemu_plugin_cb_flags flags, void* userdata);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, qemu_plugin_udata_cb_t cb,
                                    void* userdata);

QEMU_PLUGIN_EXPORT int qemu_plugin_version = 1;
QEMU_PLUGIN_EXPORT int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t* info,
                                           int argc, char** argv);

/* ---- the plugin ------------------------------------------------------------------- */
static uint64_t insn_count; /* single vCPU (mps2-an386 has one core) */
static uint64_t mark_addr = UINT64_MAX;
static uint64_t* marks;
static size_t n_marks, cap_marks;
static char out_path[4096];

static void on_mark(unsigned int vcpu_index, void* userdata) {
  (void)vcpu_index;
  (void)userdata;
  if (n_marks == cap_marks) {
    cap_marks = cap_marks ? 2 * cap_marks : 4096;
    marks = realloc(marks, cap_marks * sizeof *marks);
    if (!marks) abort();
  }
  marks[n_marks++] = insn_count;
}

static void on_tb_trans(qemu_plugin_id_t id, struct qemu_plugin_tb* tb) {
  (void)id;
  size_t n = qemu_plugin_tb_n_insns(tb);
  for (size_t i = 0; i < n; i++) {
    struct qemu_plugin_insn* insn = qemu_plugin_tb_get_insn(tb, i);
    if ((qemu_plugin_insn_vaddr(insn) & ~(uint64_t)1) == mark_addr)
      qemu_plugin_register_vcpu_insn_exec_cb(insn, on_mark, QEMU_PLUGIN_CB_NO_REGS, NULL);
    qemu_plugin_register_vcpu_insn_exec_inline(insn, QEMU_PLUGIN_INLINE_ADD_U64, &insn_count, 1);
  }
}

static void on_exit_cb(qemu_plugin_id_t id, void* userdata) {
  (void)id;
  (void)userdata;
  FILE* f = out_path[0] ? fopen(out_path, "w") : stderr;
  if (!f) f = stderr;
  fprintf(f, "total %" PRIu64 "\n", insn_count);
  for (size_t i = 0; i < n_marks; i++) fprintf(f, "mark %" PRIu64 "\n", marks[i]);
  if (f != stderr) fclose(f);
}

QEMU_PLUGIN_EXPORT int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t* info,
                                           int argc, char** argv) {
  (void)info;
  for (int i = 0; i < argc; i++) {
    const char* a = argv[i];
    if (strncmp(a, "mark=", 5) == 0) {
      mark_addr = strtoull(a + 5, NULL, 0) & ~(uint64_t)1;
    } else if (strncmp(a, "out=", 4) == 0) {
      snprintf(out_path, sizeof out_path, "%s", a + 4);
    } else {
      fprintf(stderr, "qs_icount: unknown argument '%s'\n", a);
      return -1;
    }
  }
  qemu_plugin_register_vcpu_tb_trans_cb(id, on_tb_trans);
  qemu_plugin_register_atexit_cb(id, on_exit_cb, NULL);
  return 0;
}
