# firmware_c/Makefile -- quadstep onboard/master runtime (see README.md).
#
#   make host-test      host-test-c, then host-test-py
#   make host-test-c    runtime + generated code in float AND double, host gcc with
#                       ASan/UBSan, runs the unit tests (tests/test_*.c)
#   make host-test-py   the runtime through cffi, step by step against the independent
#                       Python implementation of the loop (../tests/firmware_test.py, pytest;
#                       PYTHON: an interpreter with the package installed, `pip install -e
#                       ".[test]"` at the repository root; default ../.venv/bin/python if it
#                       exists, else python3)
#   make arm            Cortex-M4F cross build -> build/arm/libquadstep.a, -Werror clean,
#                       fails if any double-precision helper or libm symbol is referenced;
#                       fat LTO objects (-flto -ffat-lto-objects): a flight link with -flto
#                       inlines the generated code into the runtime (the flight build that
#                       make bench, size and pil measure), a link without it uses the
#                       ordinary code in the same objects
#   make all            host-test + arm
#   make expf-exhaustive  qs_expf against double exp() on all 2^32 inputs (~2 min, 2 jobs)
#   make clean
#
# Some of the variables below are exported to the targets in mk/*.mk (pil, bench, size; the
# list is in mk/targets.mk).

# ---- sources ----------------------------------------------------------------------------
GEN_DIR      := ../generated
RUNTIME_SRCS := $(sort $(wildcard src/*.c))
GEN_F32_SRCS := $(sort $(wildcard $(GEN_DIR)/*_f32.c))
GEN_F64_SRCS := $(sort $(filter-out %_f32.c,$(wildcard $(GEN_DIR)/*.c)))
TEST_SRCS    := $(sort $(wildcard tests/test_*.c)) tests/qs_test_main.c
TEST_HDRS    := $(wildcard tests/*.h)
HDRS         := $(wildcard include/*.h) $(wildcard src/*.h) $(wildcard $(GEN_DIR)/*.h)
INCLUDES     := -Iinclude -I$(GEN_DIR)

# ---- flags ------------------------------------------------------------------------------
CSTD        := -std=c99
WARN_COMMON := -Wall -Wextra -Wpedantic -Werror -Wdouble-promotion -Wshadow -Wcast-qual \
               -Wstrict-prototypes
# The float (flight) build; WARN_F64 is the same set for the double build.
WARN        := $(CSTD) $(WARN_COMMON) -Wfloat-conversion
WARN_F64    := $(CSTD) $(WARN_COMMON) -Wfloat-conversion
# Determinism: no FMA contraction, no errno (sqrt inlines to the instruction).
FP_FLAGS    := -ffp-contract=off -fno-math-errno
FLOAT_DEFS  := -DQS_MATH_F32_HEADER='"qs_math_f32.h"'
DOUBLE_DEFS := -DQS_REAL_DOUBLE=1

HOST_CC     ?= gcc
PYTHON      ?= $(if $(wildcard ../.venv/bin/python),../.venv/bin/python,python3)
HOST_CFLAGS := -O2 -g $(FP_FLAGS)
SAN_FLAGS   := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
HOST_LDLIBS := -lm -pthread

ARM_PREFIX  ?= arm-none-eabi-
ARM_CC      := $(ARM_PREFIX)gcc
ARM_AR      := $(ARM_PREFIX)gcc-ar
ARM_NM      := $(ARM_PREFIX)nm
ARM_OBJDUMP := $(ARM_PREFIX)objdump
ARM_CFLAGS  := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2 \
               -ffp-contract=off -ffunction-sections -fdata-sections -fno-math-errno

# The library's objects carry both GCC's IR and ordinary code (see make arm above).
ARM_LIB_LTO := -flto -ffat-lto-objects

# ---- build layout -----------------------------------------------------------------------
BUILD       := build
HOST_F32    := $(BUILD)/host/f32
HOST_F64    := $(BUILD)/host/f64
ARM_DIR     := $(BUILD)/arm
ARM_LIB     := $(ARM_DIR)/libquadstep.a

# Objects: <dir>/rt (src/), <dir>/gen (generated/), <dir>/tests (tests/).
rt_objs   = $(patsubst src/%.c,$(1)/rt/%.o,$(RUNTIME_SRCS))
gen_objs  = $(patsubst $(GEN_DIR)/%.c,$(1)/gen/%.o,$(2))
test_objs = $(patsubst tests/%.c,$(1)/tests/%.o,$(TEST_SRCS))

HOST_F32_OBJS := $(call rt_objs,$(HOST_F32)) $(call gen_objs,$(HOST_F32),$(GEN_F32_SRCS)) \
                 $(call test_objs,$(HOST_F32))
HOST_F64_OBJS := $(call rt_objs,$(HOST_F64)) $(call gen_objs,$(HOST_F64),$(GEN_F64_SRCS)) \
                 $(call test_objs,$(HOST_F64))
ARM_OBJS      := $(call rt_objs,$(ARM_DIR)) $(call gen_objs,$(ARM_DIR),$(GEN_F32_SRCS))

# Symbols the float library must not reference: soft-float double helpers of the ARM EABI
# (__aeabi_d*, __aeabi_f2d, __aeabi_[u]i2d / [u]l2d), double libm, and the float libm
# functions the runtime replaces (their bits differ between host and newlib).
ARM_FORBIDDEN := '^(__aeabi_d.*|__aeabi_f2d|__aeabi_u?[il]2d|__aeabi_.*2d|(exp|log|log2|log10|pow|sqrt|cbrt|sin|cos|tan|asin|acos|atan|atan2|sinh|cosh|tanh|floor|ceil|round|trunc|fmod|fabs|fmin|fmax|hypot|ldexp|frexp|modf|expm1|log1p)f?)$$'

.PHONY: all host-test host-test-c host-test-py arm clean expf-exhaustive
all: host-test arm

# ---- host -------------------------------------------------------------------------------
HOST_F32_CC = $(HOST_CC) $(HOST_CFLAGS) $(SAN_FLAGS) $(WARN) $(FLOAT_DEFS) $(INCLUDES) -Itests
HOST_F64_CC = $(HOST_CC) $(HOST_CFLAGS) $(SAN_FLAGS) $(WARN_F64) $(DOUBLE_DEFS) $(INCLUDES) -Itests

$(HOST_F32)/rt/%.o: src/%.c $(HDRS)
	@mkdir -p $(@D)
	$(HOST_F32_CC) -c $< -o $@
$(HOST_F32)/gen/%.o: $(GEN_DIR)/%.c $(HDRS)
	@mkdir -p $(@D)
	$(HOST_F32_CC) -c $< -o $@
$(HOST_F32)/tests/%.o: tests/%.c $(HDRS) $(TEST_HDRS)
	@mkdir -p $(@D)
	$(HOST_F32_CC) -c $< -o $@
$(HOST_F64)/rt/%.o: src/%.c $(HDRS)
	@mkdir -p $(@D)
	$(HOST_F64_CC) -c $< -o $@
$(HOST_F64)/gen/%.o: $(GEN_DIR)/%.c $(HDRS)
	@mkdir -p $(@D)
	$(HOST_F64_CC) -c $< -o $@
$(HOST_F64)/tests/%.o: tests/%.c $(HDRS) $(TEST_HDRS)
	@mkdir -p $(@D)
	$(HOST_F64_CC) -c $< -o $@

# A link or an archive is newer than its objects even after a source was removed: each also
# depends on a file holding its object list, rewritten only when the list changes, so a
# removed source (a test suite, a generated function) leaves no stale member behind.
%/objects.list: FORCE
	@mkdir -p $(@D)
	@printf '%s\n' $(OBJS_OF_$(@D)) | cmp -s - $@ || printf '%s\n' $(OBJS_OF_$(@D)) > $@
.PHONY: FORCE
FORCE:
OBJS_OF_$(HOST_F32) = $(HOST_F32_OBJS)
OBJS_OF_$(HOST_F64) = $(HOST_F64_OBJS)
OBJS_OF_$(ARM_DIR) = $(ARM_OBJS)

$(HOST_F32)/qs_tests: $(HOST_F32_OBJS) $(HOST_F32)/objects.list
	$(HOST_CC) $(SAN_FLAGS) $(HOST_F32_OBJS) $(HOST_LDLIBS) -o $@

$(HOST_F64)/qs_tests: $(HOST_F64_OBJS) $(HOST_F64)/objects.list
	$(HOST_CC) $(SAN_FLAGS) $(HOST_F64_OBJS) $(HOST_LDLIBS) -o $@

# The cffi tests after the C tests, never concurrently (-j): the bindings build their own
# copy of the runtime, and the two together would oversubscribe small machines.
host-test: host-test-c
	+@$(MAKE) --no-print-directory host-test-py

# Every tests/test_NAME.c is a suite the runner calls: the wildcard compiles each file, but
# only the suites of QS_TEST_SUITES in tests/qs_test.h run, so one left out of the list
# would pass unnoticed.
TEST_SUITE_FILES := $(sort $(patsubst tests/test_%.c,%,$(wildcard tests/test_*.c)))

host-test-c: $(HOST_F32)/qs_tests $(HOST_F64)/qs_tests
	@listed=$$(sed -n 's/^#define QS_TEST_SUITES(X) *//p' tests/qs_test.h | \
	  grep -o 'X([a-z0-9_]*)' | sed 's/X(\(.*\))/\1/' | sort | tr '\n' ' '); \
	files="$(TEST_SUITE_FILES) "; \
	if [ "$$listed" != "$$files" ]; then \
	  echo "error: tests/test_*.c suites ($$files) differ from QS_TEST_SUITES in" \
	       "tests/qs_test.h ($$listed): a suite that is not listed never runs"; exit 1; \
	fi
	@echo "== float build (qs_*_f32, qs_math_f32) =="
	./$(HOST_F32)/qs_tests
	@echo "== double build (QS_REAL_DOUBLE=1, qs_*) =="
	./$(HOST_F64)/qs_tests

host-test-py:
	@$(PYTHON) -c "import pytest, quadstep.codegen.firmware_bindings" 2>/dev/null || { \
	  echo "host-test-py: $(PYTHON) cannot import pytest and quadstep: install the package" \
	       "(pip install -e '.[test]' at the repository root) or pass PYTHON=/path/to/python"; \
	  exit 1; }
	@echo "== the runtime through cffi against the Python reference (tests/firmware_test.py) =="
	$(PYTHON) -m pytest -q -p no:cacheprovider ../tests/firmware_test.py

$(BUILD)/host/expf_exhaustive: tests/expf_exhaustive.c tests/qs_float_bits.h src/qs_math_f32.c include/qs_math_f32.h | $(BUILD)/host
	$(HOST_CC) -O2 $(FP_FLAGS) $(WARN) -Wno-double-promotion -Wno-float-conversion $(INCLUDES) -Itests \
	  tests/expf_exhaustive.c src/qs_math_f32.c $(HOST_LDLIBS) -o $@

expf-exhaustive: $(BUILD)/host/expf_exhaustive
	./$< 00000000 7fffffff & p=$$!; ./$< 80000000 ffffffff; r=$$?; wait $$p && exit $$r

# ---- Cortex-M4F ---------------------------------------------------------------------------
ARM_F32_CC = $(ARM_CC) $(ARM_CFLAGS) $(ARM_LIB_LTO) $(WARN) $(FLOAT_DEFS) $(INCLUDES)

# The compile command, rewritten only when it changes: the objects depend on it, so a tree
# built with other flags (e.g. before the objects were fat LTO objects) is rebuilt.
$(ARM_DIR)/flags.txt: FORCE
	@mkdir -p $(@D)
	@printf '%s\n' '$(subst ','\'',$(ARM_F32_CC))' | cmp -s - $@ || \
	  printf '%s\n' '$(subst ','\'',$(ARM_F32_CC))' > $@

$(ARM_DIR)/rt/%.o: src/%.c $(HDRS) $(ARM_DIR)/flags.txt
	@mkdir -p $(@D)
	$(ARM_F32_CC) -c $< -o $@
$(ARM_DIR)/gen/%.o: $(GEN_DIR)/%.c $(HDRS) $(ARM_DIR)/flags.txt
	@mkdir -p $(@D)
	$(ARM_F32_CC) -c $< -o $@

$(ARM_LIB): $(ARM_OBJS) $(ARM_DIR)/objects.list
	rm -f $@
	$(ARM_AR) rcs $@ $(ARM_OBJS)

# The symbol checks read the ELF symbol tables (readelf): the ordinary code of the fat
# objects.  nm would read the IR's table through the LTO plugin, which lists the library
# calls before GCC expands its builtins (sqrtf there is the vsqrt.f32 instruction here).
ARM_READELF := $(ARM_PREFIX)readelf
arm_undefined = $(ARM_READELF) -sW $(1) | awk '$$7 == "UND" && $$8 != "" { print $$8 }' | sort -u
arm_defined = $(ARM_READELF) -sW $(1) | awk '$$7 != "UND" && $$5 == "GLOBAL" { print $$8 }' | sort -u

# The whole archive linked with -flto into one relocatable object of ordinary code (as a
# flight link's link-time code generation produces it): the archive works in a flight link,
# and what that code references is checked too.
ARM_LTO_CHECK := $(ARM_DIR)/check/lto_whole_archive.o
$(ARM_LTO_CHECK): $(ARM_LIB)
	@mkdir -p $(@D)
	$(ARM_CC) $(ARM_CFLAGS) $(WARN) -flto -flto-partition=one -r -nostdlib \
	  -flinker-output=nolto-rel -Wl,--whole-archive $(ARM_LIB) -Wl,--no-whole-archive -o $@

arm: $(ARM_LIB) $(ARM_LTO_CHECK)
	@$(ARM_READELF) -sW $(ARM_LIB) > /dev/null && $(ARM_READELF) -sW $(ARM_LTO_CHECK) > /dev/null || { \
	  echo "error: $(ARM_READELF) -s failed: the symbol check cannot run"; exit 1; }; \
	members=$$($(ARM_AR) t $(ARM_LIB) | wc -l); \
	fat=$$($(ARM_READELF) -SW $(ARM_LIB) | grep -c '\.gnu\.lto_\.opts'); \
	if [ "$$members" -eq 0 ] || [ "$$fat" -ne "$$members" ]; then \
	  echo "error: $(ARM_LIB): $$fat of $$members members carry LTO code (-flto" \
	       "-ffat-lto-objects): the -flto link check would test ordinary code"; exit 1; \
	fi; \
	undef=$$($(call arm_undefined,$(ARM_LIB))); \
	bad=$$(printf '%s\n' "$$undef" | grep -E $(ARM_FORBIDDEN) | sort -u); \
	if [ -n "$$bad" ]; then \
	  echo "error: $(ARM_LIB) references double-precision or libm symbols:"; echo "$$bad"; exit 1; \
	fi; \
	lto=$$($(call arm_undefined,$(ARM_LTO_CHECK)) | grep -E $(ARM_FORBIDDEN)); \
	if [ -n "$$lto" ]; then \
	  echo "error: $(ARM_LTO_CHECK) (the archive linked with -flto) references" \
	       "double-precision or libm symbols:"; echo "$$lto"; exit 1; \
	fi; \
	echo "$(ARM_LIB): no double-precision or libm symbol referenced, with or without -flto" \
	  "($(ARM_LTO_CHECK)); undefined symbols:"; \
	defined=$$($(call arm_defined,$(ARM_LIB))); \
	printf '%s\n' "$$undef" | while read s; do \
	  printf '%s\n' "$$defined" | grep -qx "$$s" || echo "  $$s"; done

$(BUILD)/host:
	mkdir -p $@

clean:
	rm -rf $(BUILD)

# Targets of others (pil, bench, size, ...): they may use every variable above.
-include $(wildcard mk/*.mk)
