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
#          the goal (which scores the flight images of the flight build: "goals" /
#          "flight_images").  The flight build (firmware compiled and linked with -flto, qs_common.mk)
#          is linked the same way (size_*_lto.elf, each in its own directory: -save-temps
#          keeps the link-time unit's .su and .ci, written by -fstack-usage and
#          -fcallgraph-info=su at link time), and reported beside it: each side's image
#          (against the goal and the "*_lto" flash budgets) and the worst-case stack of every
#          public and generated function in the one link-time unit ("stack_bytes_lto").  Its
#          flash is not split per module: the generated functions are inlined into the
#          runtime's.

ifeq ($(QS_IMPL),1)

QS_SIZE_DIR := $(QS_T)/size
QS_SIZE_ELF := $(QS_SIZE_DIR)/size.elf
QS_SIZE_SRCS = $(QS_FW_SRCS) tools/size_main.c pil/startup.c
QS_FW_OBJS = $(call qs_obj,$(QS_ARM_OBJ),$(QS_FW_SRCS))
QS_GEN_ENTRY_POINTS = $(basename $(notdir $(GEN_F32_SRCS)))
QS_PUBLIC_FUNCS = $(shell $(PYTHON) tools/stack_report.py --list-public include/qs_runtime.h \
                    include/qs_math_f32.h)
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
# The loop of examples/minimal_loop.c: the flight functions and qs_status_string (it prints
# an init refusal).
QS_SIDE_FUNCS_onboard_flight_status = $(QS_SIDE_FUNCS_onboard_flight) qs_status_string
QS_SIZE_SIDES = onboard master onboard_flight master_flight onboard_flight_status

$(QS_SIZE_DIR)/size_%.elf: $(call qs_obj,$(QS_ARM_OBJ),$(QS_SIZE_SRCS)) pil/mps2_an386.ld | $(QS_SIZE_DIR)/.dir
	$(ARM_CC) $(QS_ARM_LDFLAGS) -Wl,-Map=$(QS_SIZE_DIR)/size_$*.map \
	  $(addprefix -Wl$(qs_comma)-u$(qs_comma),$(QS_SIDE_FUNCS_$*)) \
	  $(call qs_obj,$(QS_ARM_OBJ),$(QS_SIZE_SRCS)) -o $@

# The flight build's images: size_lto.elf (every public and generated function kept) and
# size_SIDE_lto.elf, each linked in $(QS_SIZE_DIR)/lto_NAME/ (-save-temps writes the
# link-time unit NAME.elf.ltrans0.ltrans.{o,su,ci} into the working directory).
QS_SIZE_HARNESS_OBJS = $(call qs_obj,$(QS_ARM_OBJ),tools/size_main.c pil/startup.c)
QS_SIZE_LTO_LDFLAGS = $(subst -T pil/,-T $(abspath pil)/,$(QS_ARM_LTO_LDFLAGS)) \
                      -fstack-usage -fcallgraph-info=su -save-temps
QS_SIDE_FUNCS_all = $(QS_PUBLIC_FUNCS) $(QS_GEN_ENTRY_POINTS)
QS_LTO_UNIT = $(1).elf.ltrans0.ltrans
# $(call qs_size_lto_image,NAME,FUNCS-VARIABLE): the rule of $(QS_SIZE_DIR)/lto_NAME/NAME.elf
define qs_size_lto_image
$(QS_SIZE_DIR)/lto_$(1)/$(1).elf: $(QS_LTO_FW_OBJS) $(QS_SIZE_HARNESS_OBJS) pil/mps2_an386.ld | $(QS_SIZE_DIR)/lto_$(1)/.dir
	cd $$(@D) && $(ARM_CC) $$(QS_SIZE_LTO_LDFLAGS) -Wl,-Map=$(1).map \
	  $$(addprefix -Wl$$(qs_comma)-u$$(qs_comma),$$($(2))) \
	  $$(abspath $$(QS_LTO_FW_OBJS) $$(QS_SIZE_HARNESS_OBJS)) -o $(1).elf
endef
QS_SIZE_LTO_ELF := $(QS_SIZE_DIR)/lto_size_lto/size_lto.elf
$(eval $(call qs_size_lto_image,size_lto,QS_SIDE_FUNCS_all))
$(foreach side,$(QS_SIZE_SIDES),$(eval $(call qs_size_lto_image,size_$(side)_lto,QS_SIDE_FUNCS_$(side))))
QS_SIZE_LTO_IMAGES = $(QS_SIZE_LTO_ELF) \
                     $(foreach side,$(QS_SIZE_SIDES),$(QS_SIZE_DIR)/lto_size_$(side)_lto/size_$(side)_lto.elf)

.PHONY: size
size: $(QS_SIZE_ELF) $(foreach side,$(QS_SIZE_SIDES),$(QS_SIZE_DIR)/size_$(side).elf) $(QS_SIZE_LTO_IMAGES)
	@rc=0; \
	echo "== size: flight build (runtime and generated code compiled and linked with -flto)"; \
	for side in $(QS_SIZE_SIDES); do \
	  d=$(QS_SIZE_DIR)/lto_size_$${side}_lto; \
	  unit=$$d/size_$${side}_lto.elf.ltrans0.ltrans.o; \
	  [ -s $$unit ] || { echo "size: FAIL: no link-time unit $$unit"; rc=1; }; \
	  und=$$($(ARM_READELF) -sW $$unit | awk '$$7 == "UND" && $$8 != "" { print $$8 }' | tr '\n' ' ') || rc=1; \
	  QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/size_report.py $$d/size_$${side}_lto.map \
	    --objects size_$${side}_lto.elf.ltrans0.ltrans.o --undefined "$$und" --budget budget.json \
	    --image $${side}_lto || rc=1; \
	done; \
	echo; \
	QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/stack_report.py --objdir $(QS_SIZE_DIR)/lto_size_lto \
	  --objects $(call QS_LTO_UNIT,size_lto).o --header include/qs_runtime.h \
	  --generated "$(QS_GEN_ENTRY_POINTS)" --budget budget.json --budget-key stack_bytes_lto \
	  --build "flight build, -flto: the one link-time unit" \
	  --elf $(QS_SIZE_LTO_ELF) --objdump $(ARM_OBJDUMP) --nm $(ARM_NM) || rc=1; \
	$(foreach side,onboard_flight master_flight,echo; \
	  $(PYTHON) tools/stack_report.py --objdir $(QS_SIZE_DIR)/lto_size_$(side)_lto \
	    --objects $(call QS_LTO_UNIT,size_$(side)_lto).o --header include/qs_runtime.h \
	    --functions "$(QS_SIDE_FUNCS_$(side))" --budget budget.json \
	    --budget-key stack_bytes_lto --build "flight build, -flto: the $(side) image" \
	    --elf $(QS_SIZE_DIR)/lto_size_$(side)_lto/size_$(side)_lto.elf \
	    --objdump $(ARM_OBJDUMP) --nm $(ARM_NM) || rc=1;) \
	echo; echo "== size: separate compilation (the same sources linked without -flto)"; \
	QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/size_report.py $(QS_SIZE_DIR)/size.map --objects "$(notdir $(QS_FW_OBJS))" \
	  --budget budget.json || rc=1; \
	for side in $(QS_SIZE_SIDES); do \
	  QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/size_report.py $(QS_SIZE_DIR)/size_$$side.map --objects "$(notdir $(QS_FW_OBJS))" \
	    --budget budget.json --image $$side || rc=1; \
	done; \
	echo; \
	QS_UPDATE_BUDGET=$(QS_UPDATE_BUDGET) $(PYTHON) tools/stack_report.py --objdir $(QS_ARM_OBJ) --objects "$(notdir $(QS_FW_OBJS))" \
	  --header include/qs_runtime.h --header include/qs_math_f32.h --generated "$(QS_GEN_ENTRY_POINTS)" \
	  --budget budget.json --build "separate compilation: per object" --elf $(QS_SIZE_ELF) --objdump $(ARM_OBJDUMP) --nm $(ARM_NM) || rc=1; \
	exit $$rc

endif
