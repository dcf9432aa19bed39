# targets.mk -- entry points of the processor-in-the-loop, instruction-bench and size
# targets of firmware_c (included by firmware_c/Makefile through `-include mk/*.mk`):
#
#   make -C firmware_c pil          PIL: replay pil/vectors.c on QEMU mps2-an386 (Cortex-M4F),
#                                   flight build (-flto) and separately compiled, and on the
#                                   host; pass iff every board output is bit-identical to it
#   make -C firmware_c pil-record   re-record pil/vectors.c (+ .h) with pil/record.c
#   make -C firmware_c pil-record-check
#                                   fail unless pil/vectors.c (+ .h) is what it records now
#   make -C firmware_c bench        instructions per call on the emulated Cortex-M4 (TCG
#                                   plugin bench/qs_icount.c), the flight build (-flto) and
#                                   separate compilation; fails over budget.json
#   make -C firmware_c bench-lto    the flight build's half of bench
#   make -C firmware_c size         flash/RAM per module and worst-case stack per function
#                                   (tools/size_report.py, tools/stack_report.py); fails over
#                                   budget.json
#   make -C firmware_c budget-update
#                                   run bench and size and write their measured figures
#                                   into budget.json (the new budgets; goals are kept)
#   make -C firmware_c qs-targets-clean
#
# Each runs a sub-make on mk/qs_common.mk, mk/pil.mk, mk/bench.mk and mk/size.mk (which are
# inert when included by the Makefile: their content is guarded by QS_IMPL=1), so the
# Makefile's variables are used with their final values whatever the order of inclusion:
# they are exported to the sub-make (RUNTIME_SRCS, GEN_DIR, GEN_F32_SRCS, INCLUDES, WARN,
# ARM_CFLAGS, HOST_CFLAGS, FLOAT_DEFS, and the tools ARM_CC, ARM_NM, ARM_OBJDUMP (from
# ARM_PREFIX) and HOST_CC; defaults in qs_common.mk where undefined).

QS_TARGETS_SAVED_GOAL := $(.DEFAULT_GOAL)

export RUNTIME_SRCS GEN_DIR GEN_F32_SRCS GEN_F64_SRCS INCLUDES WARN ARM_CFLAGS HOST_CFLAGS \
       FLOAT_DEFS ARM_CC ARM_NM ARM_OBJDUMP ARM_READELF HOST_CC

QS_SUBMAKE = $(MAKE) --no-print-directory -f mk/qs_common.mk -f mk/pil.mk -f mk/bench.mk \
             -f mk/size.mk QS_IMPL=1

QS_OWN_GOALS := pil pil-record pil-record-check pil-build bench bench-build bench-lto size qs-targets-clean
.PHONY: $(QS_OWN_GOALS) budget-update

# All of these goals given on one command line run in ONE sub-make (started by the first),
# so that `make -j2 pil bench size` does not build the same objects in two makes at once.
QS_GOALS := $(filter $(QS_OWN_GOALS),$(MAKECMDGOALS))
ifneq ($(QS_GOALS),)
QS_FIRST_GOAL := $(firstword $(QS_GOALS))
$(QS_FIRST_GOAL):
	+@$(QS_SUBMAKE) $(QS_GOALS)
$(filter-out $(QS_FIRST_GOAL),$(QS_OWN_GOALS)): $(QS_FIRST_GOAL)
	@:
else
$(QS_OWN_GOALS):
	+@$(QS_SUBMAKE) $@
endif

# bench, then size: both rewrite budget.json, so never concurrently.
budget-update:
	+@$(QS_SUBMAKE) bench QS_UPDATE_BUDGET=1
	+@$(QS_SUBMAKE) size QS_UPDATE_BUDGET=1

.DEFAULT_GOAL := $(QS_TARGETS_SAVED_GOAL)
