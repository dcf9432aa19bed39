# pil.mk -- processor-in-the-loop test on QEMU's mps2-an386 (Cortex-M4F) against the host.
# Read by the sub-make of mk/targets.mk (QS_IMPL=1; inert when the Makefile includes it).
#
#   pil         build pil/pil_main.c + pil/vectors.c + runtime + generated float code for the
#               board (startup pil/startup.c, linker script pil/mps2_an386.ld, newlib with
#               semihosting) twice -- the flight build (firmware compiled and linked with
#               -flto, qs_common.mk) and the same sources compiled separately, linked without
#               -flto -- and for the host; run all three (QEMU with stdin </dev/null); pass iff
#               every one exits 0 and each board output is byte-identical to the host's
#               (tools/pil_compare.py)
#   pil-record  rebuild pil/record.c (host, float runtime) and rewrite pil/vectors.c, .h
#   pil-build   build the three PIL programs (two board images, the host one) without running
#               them

ifeq ($(QS_IMPL),1)

QS_PIL_DIR := $(QS_T)/pil
QS_PIL_ELF := $(QS_PIL_DIR)/pil.elf
QS_PIL_HOST := $(QS_PIL_DIR)/pil_host
QS_RECORD := $(QS_PIL_DIR)/record

QS_PIL_SRCS := pil/pil_events.c pil/vectors.c pil/pil_main.c
QS_PIL_ARM_SRCS = $(QS_FW_SRCS) $(QS_PIL_SRCS) pil/startup.c
QS_PIL_HOST_SRCS = $(QS_FW_SRCS) $(QS_PIL_SRCS)
QS_REC_SRCS = $(QS_FW_SRCS) pil/pil_events.c pil/record.c

$(QS_PIL_ELF): $(call qs_obj,$(QS_ARM_OBJ),$(QS_PIL_ARM_SRCS)) pil/mps2_an386.ld | $(QS_PIL_DIR)/.dir
	$(ARM_CC) $(QS_ARM_LDFLAGS) -Wl,-Map=$(QS_PIL_DIR)/pil.map \
	  $(call qs_obj,$(QS_ARM_OBJ),$(QS_PIL_ARM_SRCS)) -o $@

QS_PIL_LTO_ELF := $(QS_PIL_DIR)/pil_lto.elf
QS_PIL_HARNESS = $(QS_PIL_SRCS) pil/startup.c
$(QS_PIL_LTO_ELF): $(QS_LTO_FW_OBJS) $(call qs_obj,$(QS_ARM_OBJ),$(QS_PIL_HARNESS)) \
                   pil/mps2_an386.ld | $(QS_PIL_DIR)/.dir
	$(ARM_CC) $(QS_ARM_LTO_LDFLAGS) -Wl,-Map=$(QS_PIL_DIR)/pil_lto.map \
	  $(QS_LTO_FW_OBJS) $(call qs_obj,$(QS_ARM_OBJ),$(QS_PIL_HARNESS)) -o $@

$(QS_PIL_HOST): $(call qs_obj,$(QS_HOST_OBJ),$(QS_PIL_HOST_SRCS)) | $(QS_PIL_DIR)/.dir
	$(HOST_CC) $(HOST_CFLAGS) $^ -o $@

$(QS_RECORD): $(call qs_obj,$(QS_HOST_OBJ),$(QS_REC_SRCS)) | $(QS_PIL_DIR)/.dir
	$(HOST_CC) $(HOST_CFLAGS) $^ -lm -o $@

.PHONY: pil pil-record pil-build
pil-build: $(QS_PIL_ELF) $(QS_PIL_LTO_ELF) $(QS_PIL_HOST)

# $(call qs_pil_board,ELF,NAME,TITLE): replay on QEMU into $(QS_PIL_DIR)/NAME.{out,err,rc}
qs_pil_board = echo "== pil: Cortex-M4F replay, $(3): $(QS_QEMU_RUN) -kernel $(1) </dev/null"; \
	timeout 300 $(QS_QEMU_RUN) -kernel $(1) </dev/null \
	  > $(QS_PIL_DIR)/$(2).out 2> $(QS_PIL_DIR)/$(2).err; echo $$? > $(QS_PIL_DIR)/$(2).rc

pil: pil-build
	@echo "== pil: host replay ($(HOST_CC), float, -ffp-contract=off, portable math)"
	@$(QS_PIL_HOST) > $(QS_PIL_DIR)/host.out 2> $(QS_PIL_DIR)/host.err; echo $$? > $(QS_PIL_DIR)/host.rc
	@$(call qs_pil_board,$(QS_PIL_LTO_ELF),arm_lto,flight build (-flto))
	@$(call qs_pil_board,$(QS_PIL_ELF),arm,separate compilation (no -flto))
	@rc=0; $(PYTHON) tools/pil_compare.py $(QS_PIL_DIR) arm_lto || rc=1; \
	$(PYTHON) tools/pil_compare.py $(QS_PIL_DIR) arm || rc=1; exit $$rc

pil-record: $(QS_RECORD)
	$(QS_RECORD) pil

endif
