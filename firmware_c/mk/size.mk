# size.mk -- flash/RAM per module and worst-case stack per function of the ARM float build.
# Read by the sub-make of mk/targets.mk (QS_IMPL=1; inert when the Makefile includes it).
#
#   size   link runtime + generated float code with --gc-sections, keeping every public
#          function of qs_runtime.h (-Wl,-u,NAME; tools/size_main.c is an empty main);
#          report flash (text + rodata
#          + data) and RAM (data + bss) per object from the map (tools/size_report.py) and
#          the worst-case stack of every public runtime function and generated qs_*_f32
#          function from the objects' .su and .ci files (-fstack-usage,
#          -fcallgraph-info=su; tools/stack_report.py); fails over budget.json or on
#          dynamic stack, recursion, indirect calls or unknown callees; also the flash of each
#          side's image alone (size_onboard.elf, size_master.elf: only that side's public
#          functions kept; size_*_flight.elf: without the diagnostic texts), reported against
#          the goal

ifeq ($(QS_IMPL),1)

QS_SIZE_DIR := $(QS_T)/size
QS_SIZE_ELF := $(QS_SIZE_DIR)/size.elf
QS_SIZE_SRCS = $(QS_FW_SRCS) tools/size_main.c pil/startup.c
QS_FW_OBJS = $(call qs_obj,$(QS_ARM_OBJ),$(QS_FW_SRCS))
QS_GEN_ENTRY_POINTS = $(basename $(notdir $(GEN_F32_SRCS)))
QS_PUBLIC_FUNCS = $(shell $(PYTHON) tools/stack_report.py --list-public include/qs_runtime.h)
qs_comma := ,

$(QS_SIZE_ELF): $(call qs_obj,$(QS_ARM_OBJ),$(QS_SIZE_SRCS)) pil/mps2_an386.ld | $(QS_SIZE_DIR)/.dir
	$(ARM_CC) $(QS_ARM_LDFLAGS) -Wl,-Map=$(QS_SIZE_DIR)/size.map \
	  $(addprefix -Wl$(qs_comma)-u$(qs_comma),$(QS_PUBLIC_FUNCS)) \
	  $(call qs_obj,$(QS_ARM_OBJ),$(QS_SIZE_SRCS)) -o $@

# One image per side, as each is deployed: the onboard computer links only the onboard
# functions, the master (haptic) side only the master functions; both keep the status strings.
# The *_flight images keep only what runs the loop (init, the mailbox, the steps: no
# diagnostic texts, which init and step never call).
QS_STATUS_FUNCS = $(filter qs_status_% qs_gain_condition_label,$(QS_PUBLIC_FUNCS))
QS_SIDE_FUNCS_onboard = $(filter qs_onboard_%,$(QS_PUBLIC_FUNCS)) $(QS_STATUS_FUNCS)
QS_SIDE_FUNCS_master = $(filter qs_master_%,$(QS_PUBLIC_FUNCS)) $(QS_STATUS_FUNCS)
QS_SIDE_FUNCS_onboard_flight = $(filter-out %_config_problem,$(filter qs_onboard_%,$(QS_PUBLIC_FUNCS)))
QS_SIDE_FUNCS_master_flight = $(filter-out %_config_problem,$(filter qs_master_%,$(QS_PUBLIC_FUNCS)))
QS_SIZE_SIDES = onboard master onboard_flight master_flight

$(QS_SIZE_DIR)/size_%.elf: $(call qs_obj,$(QS_ARM_OBJ),$(QS_SIZE_SRCS)) pil/mps2_an386.ld | $(QS_SIZE_DIR)/.dir
	$(ARM_CC) $(QS_ARM_LDFLAGS) -Wl,-Map=$(QS_SIZE_DIR)/size_$*.map \
	  $(addprefix -Wl$(qs_comma)-u$(qs_comma),$(QS_SIDE_FUNCS_$*)) \
	  $(call qs_obj,$(QS_ARM_OBJ),$(QS_SIZE_SRCS)) -o $@

.PHONY: size
size: $(QS_SIZE_ELF) $(foreach side,$(QS_SIZE_SIDES),$(QS_SIZE_DIR)/size_$(side).elf)
	@rc=0; \
	QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/size_report.py $(QS_SIZE_DIR)/size.map --objects "$(notdir $(QS_FW_OBJS))" \
	  --budget budget.json || rc=1; \
	for side in $(QS_SIZE_SIDES); do \
	  QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/size_report.py $(QS_SIZE_DIR)/size_$$side.map --objects "$(notdir $(QS_FW_OBJS))" \
	    --budget budget.json --image $$side || rc=1; \
	done; \
	echo; \
	QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/stack_report.py --objdir $(QS_ARM_OBJ) --objects "$(notdir $(QS_FW_OBJS))" \
	  --header include/qs_runtime.h --generated "$(QS_GEN_ENTRY_POINTS)" --budget budget.json \
	  --elf $(QS_SIZE_ELF) --objdump $(ARM_OBJDUMP) --nm $(ARM_NM) || rc=1; \
	exit $$rc

endif
