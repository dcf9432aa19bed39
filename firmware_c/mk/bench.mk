# bench.mk -- exact instruction counts per call on the emulated Cortex-M4F.
# Read by the sub-make of mk/targets.mk (QS_IMPL=1; inert when the Makefile includes it).
#
#   bench        build the TCG plugin bench/qs_icount.c (host gcc; QEMU plugin API v1,
#                declared in the source: Debian ships no qemu-plugin.h) and the bench image
#                (bench/bench_main.c on the recorded stream pil/vectors.c, -O2 like the
#                firmware), run it on QEMU with the plugin counting the instructions between
#                calls of bench_mark(), and print the table (tools/bench_report.py); fails if
#                a maximum exceeds budget.json
#   bench-build  build without running
#   bench-lto    the same bench with the runtime and generated code compiled with -flto and
#                the image linked with -flto (whole-program inlining across the generated
#                functions; the harness objects are the plain ones): the table is printed
#                against the goals, not budgeted (QS_BENCH_REPORT_ONLY=1); make bench, size
#                and pil measure the build without LTO that the budgets hold

ifeq ($(QS_IMPL),1)

QS_BENCH_DIR := $(QS_T)/bench
QS_BENCH_ELF := $(QS_BENCH_DIR)/bench.elf
QS_ICOUNT := $(QS_BENCH_DIR)/libqs_icount.so
QS_BENCH_SRCS = $(QS_FW_SRCS) pil/pil_events.c pil/vectors.c pil/startup.c bench/bench_main.c \
                bench/bench_mark.c

$(QS_ICOUNT): bench/qs_icount.c | $(QS_BENCH_DIR)/.dir
	$(HOST_CC) -shared -fPIC -O2 -Wall -Wextra $< -o $@

$(QS_BENCH_ELF): $(call qs_obj,$(QS_ARM_OBJ),$(QS_BENCH_SRCS)) pil/mps2_an386.ld | $(QS_BENCH_DIR)/.dir
	$(ARM_CC) $(QS_ARM_LDFLAGS) -Wl,-Map=$(QS_BENCH_DIR)/bench.map \
	  $(call qs_obj,$(QS_ARM_OBJ),$(QS_BENCH_SRCS)) -o $@

# $(call qs_bench_run,TARGET,ELF,SUFFIX): run ELF on QEMU with the counting plugin (marks at
# bench_mark) into $(QS_BENCH_DIR)/guest$(SUFFIX).out and icount$(SUFFIX).txt; fail naming
# TARGET if QEMU does
qs_bench_run = mark=$$($(ARM_NM) $(2) | awk '$$3 == "bench_mark" { print "0x" $$1 }'); \
	echo "== $(1): $(QS_QEMU_RUN) -kernel $(2) -plugin $(QS_ICOUNT),mark=$$mark,out=... </dev/null"; \
	rm -f $(QS_BENCH_DIR)/icount$(3).txt; \
	timeout 300 $(QS_QEMU_RUN) -kernel $(2) \
	  -plugin $(abspath $(QS_ICOUNT)),mark=$$mark,out=$(abspath $(QS_BENCH_DIR))/icount$(3).txt \
	  </dev/null > $(QS_BENCH_DIR)/guest$(3).out 2> $(QS_BENCH_DIR)/guest$(3).err; rc=$$?; \
	if [ $$rc -ne 0 ]; then echo "$(1): QEMU exit status $$rc"; cat $(QS_BENCH_DIR)/guest$(3).err; \
	  tail -n 5 $(QS_BENCH_DIR)/guest$(3).out; exit 1; fi

.PHONY: bench bench-build bench-lto
bench-build: $(QS_BENCH_ELF) $(QS_ICOUNT)

QS_ARM_LTO_OBJ := $(QS_T)/arm-lto
QS_ARM_LTO_FLAGS = $(QS_ARM_FLAGS) -flto
QS_BENCH_HARNESS = pil/pil_events.c pil/vectors.c pil/startup.c bench/bench_main.c \
                   bench/bench_mark.c
QS_BENCH_LTO_ELF := $(QS_BENCH_DIR)/bench_lto.elf
$(call qs_compile_rules,$(QS_ARM_LTO_OBJ),$(ARM_CC),QS_ARM_LTO_FLAGS,$(QS_FW_SRCS))
-include $(wildcard $(QS_ARM_LTO_OBJ)/*.d)

$(QS_BENCH_LTO_ELF): $(call qs_obj,$(QS_ARM_LTO_OBJ),$(QS_FW_SRCS)) \
                     $(call qs_obj,$(QS_ARM_OBJ),$(QS_BENCH_HARNESS)) pil/mps2_an386.ld | $(QS_BENCH_DIR)/.dir
	$(ARM_CC) $(QS_ARM_LDFLAGS) -flto -Wl,-Map=$(QS_BENCH_DIR)/bench_lto.map \
	  $(call qs_obj,$(QS_ARM_LTO_OBJ),$(QS_FW_SRCS)) $(call qs_obj,$(QS_ARM_OBJ),$(QS_BENCH_HARNESS)) -o $@

bench-lto: $(QS_BENCH_LTO_ELF) $(QS_ICOUNT)
	@$(call qs_bench_run,bench-lto,$(QS_BENCH_LTO_ELF),_lto)
	@echo "bench-lto: runtime and generated code compiled and linked with -flto"
	@QS_BENCH_REPORT_ONLY=1 $(PYTHON) tools/bench_report.py $(QS_BENCH_DIR)/guest_lto.out $(QS_BENCH_DIR)/icount_lto.txt budget.json

bench: bench-build
	@$(call qs_bench_run,bench,$(QS_BENCH_ELF),)
	@QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/bench_report.py $(QS_BENCH_DIR)/guest.out $(QS_BENCH_DIR)/icount.txt budget.json

endif
