# bench.mk -- exact instruction counts per call on the emulated Cortex-M4F.
# Read by the sub-make of mk/targets.mk (QS_IMPL=1; inert when the Makefile includes it).
#
#   bench        build the TCG plugin bench/qs_icount.c (host gcc; QEMU plugin API v1,
#                declared in the source: Debian ships no qemu-plugin.h) and two bench images
#                (bench/bench_main.c on the recorded stream pil/vectors.c, -O2 like the
#                firmware): the flight build (runtime and generated code compiled and linked
#                with -flto, qs_common.mk) and the same sources compiled separately and
#                linked without -flto; run each on QEMU with the plugin counting the
#                instructions between calls of bench_mark(), and print a table per build
#                (tools/bench_report.py); fails if a maximum exceeds budget.json
#                ("instructions_max_lto" for the flight build, "instructions_max" for the
#                separate one) or if a measured path of the step is in neither the goals
#                nor the opt-in paths ("goals"; reported, not enforced: docs/firmware.md
#                "Goals and their scope")
#   bench-build  build without running
#   bench-lto    the flight build's half of bench alone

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

# $(call qs_bench_run,ELF,SUFFIX): run ELF on QEMU with the counting plugin (marks at
# bench_mark) into $(QS_BENCH_DIR)/guest$(SUFFIX).out and icount$(SUFFIX).txt; fail if QEMU
# does
qs_bench_run = mark=$$($(ARM_NM) $(1) | awk '$$3 == "bench_mark" { print "0x" $$1 }'); \
	echo "== bench: $(QS_QEMU_RUN) -kernel $(1) -plugin $(QS_ICOUNT),mark=$$mark,out=... </dev/null"; \
	rm -f $(QS_BENCH_DIR)/icount$(2).txt; \
	timeout 300 $(QS_QEMU_RUN) -kernel $(1) \
	  -plugin $(abspath $(QS_ICOUNT)),mark=$$mark,out=$(abspath $(QS_BENCH_DIR))/icount$(2).txt \
	  </dev/null > $(QS_BENCH_DIR)/guest$(2).out 2> $(QS_BENCH_DIR)/guest$(2).err; rc=$$?; \
	if [ $$rc -ne 0 ]; then echo "bench: QEMU exit status $$rc"; cat $(QS_BENCH_DIR)/guest$(2).err; \
	  tail -n 5 $(QS_BENCH_DIR)/guest$(2).out; exit 1; fi

.PHONY: bench bench-build bench-lto

QS_BENCH_HARNESS = pil/pil_events.c pil/vectors.c pil/startup.c bench/bench_main.c \
                   bench/bench_mark.c
QS_BENCH_LTO_ELF := $(QS_BENCH_DIR)/bench_lto.elf

$(QS_BENCH_LTO_ELF): $(QS_LTO_FW_OBJS) $(call qs_obj,$(QS_ARM_OBJ),$(QS_BENCH_HARNESS)) \
                     pil/mps2_an386.ld | $(QS_BENCH_DIR)/.dir
	$(ARM_CC) $(QS_ARM_LTO_LDFLAGS) -Wl,-Map=$(QS_BENCH_DIR)/bench_lto.map \
	  $(QS_LTO_FW_OBJS) $(call qs_obj,$(QS_ARM_OBJ),$(QS_BENCH_HARNESS)) -o $@

bench-build: $(QS_BENCH_LTO_ELF) $(QS_BENCH_ELF) $(QS_ICOUNT)

# $(call qs_bench_report,SUFFIX,BUDGET-KEY,TITLE)
qs_bench_report = QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/bench_report.py \
	$(QS_BENCH_DIR)/guest$(1).out $(QS_BENCH_DIR)/icount$(1).txt budget.json \
	--budget-key $(2) --build "$(3)"

QS_BENCH_TITLE_LTO = flight build: runtime and generated code compiled and linked with -flto
QS_BENCH_TITLE_SEPARATE = separate compilation: the same objects linked without -flto

# Each run is a file target (the counts are deterministic: a run is repeated only when its
# image or the plugin changes), so bench and bench-lto given together run it once.
.DELETE_ON_ERROR:
$(QS_BENCH_DIR)/icount_lto.txt: $(QS_BENCH_LTO_ELF) $(QS_ICOUNT)
	@$(call qs_bench_run,$(QS_BENCH_LTO_ELF),_lto)
$(QS_BENCH_DIR)/icount.txt: $(QS_BENCH_ELF) $(QS_ICOUNT)
	@$(call qs_bench_run,$(QS_BENCH_ELF),)

bench-lto: $(QS_BENCH_DIR)/icount_lto.txt
	@$(call qs_bench_report,_lto,instructions_max_lto,$(QS_BENCH_TITLE_LTO))

bench: $(QS_BENCH_DIR)/icount_lto.txt $(QS_BENCH_DIR)/icount.txt
	@rc=0; $(call qs_bench_report,_lto,instructions_max_lto,$(QS_BENCH_TITLE_LTO)) || rc=1; \
	echo; $(call qs_bench_report,,instructions_max,$(QS_BENCH_TITLE_SEPARATE)) || rc=1; \
	exit $$rc

endif
