# qs_common.mk -- shared settings of the PIL, bench and size targets (pil.mk, bench.mk,
# size.mk), read by the sub-make of mk/targets.mk (QS_IMPL=1; inert otherwise).  Every
# recipe runs in firmware_c/.
#
# The Makefile exports RUNTIME_SRCS, GEN_DIR, GEN_F32_SRCS, INCLUDES, WARN, ARM_CFLAGS,
# HOST_CFLAGS and FLOAT_DEFS; the defaults below (?=) apply only where it does not.

ifeq ($(QS_IMPL),1)
ifndef QS_COMMON_MK
QS_COMMON_MK := 1

# ---- defaults of the Makefile's variables (used when undefined or empty) ------------------
ifeq ($(strip $(GEN_DIR)),)
GEN_DIR := ../generated
endif
ifeq ($(strip $(RUNTIME_SRCS)),)
RUNTIME_SRCS := $(wildcard src/*.c)
endif
ifeq ($(strip $(GEN_F32_SRCS)),)
GEN_F32_SRCS := $(wildcard $(GEN_DIR)/*_f32.c)
endif
ifeq ($(strip $(INCLUDES)),)
INCLUDES := -Iinclude -I$(GEN_DIR)
endif
ifeq ($(strip $(WARN)),)
WARN := -Wall -Wextra
endif
ifeq ($(strip $(ARM_CFLAGS)),)
ARM_CFLAGS := -std=c99 -O2 -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16
endif
ifeq ($(strip $(HOST_CFLAGS)),)
HOST_CFLAGS := -std=c99 -O2
endif
ifeq ($(strip $(FLOAT_DEFS)),)
FLOAT_DEFS := -DQS_MATH_F32_HEADER='"qs_math_f32.h"'
endif

ARM_CC ?= arm-none-eabi-gcc
ARM_NM ?= arm-none-eabi-nm
ARM_READELF ?= arm-none-eabi-readelf
ARM_OBJDUMP ?= arm-none-eabi-objdump
HOST_CC ?= gcc
QEMU_ARM ?= qemu-system-arm
PYTHON ?= python3

# ---- this file's own settings ---------------------------------------------------------------
QS_T := build/targets
QS_ARM_OBJ := $(QS_T)/arm
QS_HOST_OBJ := $(QS_T)/host

# Flags appended after the Makefile's: the float build (no QS_REAL_DOUBLE), no fused
# multiply-add, no errno (sqrt is the bare instruction), one section per function and
# object (for --gc-sections), stack usage and call graph (size.mk).
QS_FP_FLAGS = -ffp-contract=off -fno-math-errno -UQS_REAL_DOUBLE
QS_ARM_FLAGS = $(ARM_CFLAGS) $(WARN) $(FLOAT_DEFS) $(INCLUDES) -Ipil -Ibench $(QS_FP_FLAGS) \
               -ffunction-sections -fdata-sections -fstack-usage -fcallgraph-info=su
QS_HOST_FLAGS = $(HOST_CFLAGS) $(WARN) $(FLOAT_DEFS) $(INCLUDES) -Ipil -Ibench $(QS_FP_FLAGS)
# Own sources (pil/, bench/, tools/): the project's C standard, warnings as errors (the
# firmware itself also gets -Wshadow -Wcast-qual -Wstrict-prototypes -Wfloat-conversion).
QS_OWN_WARN = -std=c99 -Wall -Wextra -Wpedantic -Werror -Wdouble-promotion

QS_ARM_LDFLAGS = $(ARM_CFLAGS) -T pil/mps2_an386.ld --specs=rdimon.specs -nostartfiles \
                 -Wl,--gc-sections
QS_QEMU_RUN = $(QEMU_ARM) -M mps2-an386 -nographic -semihosting-config enable=on,target=native

# Runtime + generated float code: the firmware proper.
QS_FW_SRCS = $(RUNTIME_SRCS) $(GEN_F32_SRCS)

# The flight build: the firmware compiled to GCC's IR (-flto) and linked as one program
# (-flto-partition=one: one link-time unit, so the generated functions inline into the
# runtime's and the stack report reads one .su/.ci pair), the harness objects (startup,
# PIL/bench/size mains) the plain ones.  -fstack-usage and -fcallgraph-info are not given
# at compile time (an IR object has no code to measure): the size target gives them at
# link time, where the code is generated.  Warnings found at link time are errors too.
QS_ARM_LTO_OBJ := $(QS_T)/arm-lto
QS_ARM_LTO_FLAGS = $(filter-out -fstack-usage -fcallgraph-info=su,$(QS_ARM_FLAGS)) -flto
QS_ARM_LTO_LDFLAGS = $(QS_ARM_LDFLAGS) -flto -flto-partition=one $(WARN)
QS_LTO_FW_OBJS = $(call qs_obj,$(QS_ARM_LTO_OBJ),$(QS_FW_SRCS))

qs_obj = $(addprefix $(1)/,$(addsuffix .o,$(basename $(notdir $(2)))))

# $(call qs_compile_rules,OBJDIR,CC,FLAGS-VARIABLE,SOURCES)
define qs_compile_rule
$(1)/$(basename $(notdir $(4))).o: $(4) | $(1)/.dir
	$(2) $$($(3)) $(if $(filter pil/% bench/% tools/%,$(4)),$$(QS_OWN_WARN)) -MMD -MP -c $$< -o $$@
endef
qs_compile_rules = $(foreach s,$(4),$(eval $(call qs_compile_rule,$(1),$(2),$(3),$(s))))

# Every source of the targets, compiled once per toolchain (the same ARM objects are used by
# pil, bench and size).
QS_ARM_ALL_SRCS = $(sort $(QS_FW_SRCS) pil/pil_events.c pil/vectors.c pil/pil_main.c \
                  pil/startup.c bench/bench_main.c bench/bench_mark.c tools/size_main.c)
QS_HOST_ALL_SRCS = $(sort $(QS_FW_SRCS) pil/pil_events.c pil/vectors.c pil/pil_main.c \
                   pil/record.c)
$(call qs_compile_rules,$(QS_ARM_OBJ),$(ARM_CC),QS_ARM_FLAGS,$(QS_ARM_ALL_SRCS))
$(call qs_compile_rules,$(QS_HOST_OBJ),$(HOST_CC),QS_HOST_FLAGS,$(QS_HOST_ALL_SRCS))
$(call qs_compile_rules,$(QS_ARM_LTO_OBJ),$(ARM_CC),QS_ARM_LTO_FLAGS,$(QS_FW_SRCS))
-include $(wildcard $(QS_ARM_OBJ)/*.d $(QS_HOST_OBJ)/*.d $(QS_ARM_LTO_OBJ)/*.d)

%/.dir:
	@mkdir -p $(@D) && touch $@

.PHONY: qs-targets-clean
qs-targets-clean:
	rm -rf $(QS_T)

endif
endif
