# firmware_c/link/Makefile -- quadstep Internet link (qs_link.c), host build with libsodium.
#
#   make            build/qs_link_cli (driver for tests/protocol_test.py) and build/test_link
#   make test       builds with ASan/UBSan and runs build/test_link
#   make fuzz       builds the libFuzzer harnesses of ../../fuzz/c_decoder_fuzz.c (clang,
#                   -fsanitize=fuzzer,address,undefined) and runs each for FUZZ_TIME seconds
#                   on the seeds of ../../fuzz/corpus/ (new inputs go to build/fuzz_work_*)
#   make clean
ifeq ($(origin CC),default)
CC := gcc
endif
CFLAGS   ?= -O2 -g
WARN     := -std=c99 -Wall -Wextra -Wpedantic -Werror -Wshadow -Wcast-qual -Wstrict-prototypes
SAN      := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
SODIUM_CFLAGS := $(shell pkg-config --cflags libsodium 2>/dev/null)
SODIUM_LIBS   := $(shell pkg-config --libs libsodium 2>/dev/null || echo -lsodium)
BUILD    := build

all: $(BUILD)/qs_link_cli $(BUILD)/test_link

$(BUILD)/qs_link_cli: qs_link_cli.c qs_link.c qs_link.h | $(BUILD)
	$(CC) $(WARN) $(CFLAGS) $(SODIUM_CFLAGS) qs_link_cli.c qs_link.c -o $@ $(SODIUM_LIBS)

$(BUILD)/test_link: test_link.c qs_link.c qs_link.h | $(BUILD)
	$(CC) $(WARN) $(CFLAGS) $(SAN) $(SODIUM_CFLAGS) test_link.c qs_link.c -o $@ $(SODIUM_LIBS)

test: $(BUILD)/test_link $(BUILD)/qs_link_cli
	./$(BUILD)/test_link

FUZZ_CC    ?= clang
FUZZ_TIME  ?= 10
FUZZ_DIR   := ../../fuzz
FUZZ_FLAGS := -std=c99 -Wall -Wextra -Werror -O1 -g -I. \
              -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer

$(BUILD)/fuzz_raw: $(FUZZ_DIR)/c_decoder_fuzz.c qs_link.c qs_link.h | $(BUILD)
	$(FUZZ_CC) $(FUZZ_FLAGS) -DQS_FUZZ_SIGNED=0 $(SODIUM_CFLAGS) $(FUZZ_DIR)/c_decoder_fuzz.c qs_link.c -o $@ $(SODIUM_LIBS)

$(BUILD)/fuzz_signed: $(FUZZ_DIR)/c_decoder_fuzz.c qs_link.c qs_link.h | $(BUILD)
	$(FUZZ_CC) $(FUZZ_FLAGS) -DQS_FUZZ_SIGNED=1 $(SODIUM_CFLAGS) $(FUZZ_DIR)/c_decoder_fuzz.c qs_link.c -o $@ $(SODIUM_LIBS)

fuzz-build: $(BUILD)/fuzz_raw $(BUILD)/fuzz_signed

fuzz: fuzz-build
	@for h in raw signed; do \
	  mkdir -p $(BUILD)/fuzz_work_$$h && \
	  ./$(BUILD)/fuzz_$$h -max_total_time=$(FUZZ_TIME) -print_final_stats=1 \
	    $(BUILD)/fuzz_work_$$h $(FUZZ_DIR)/corpus/$$h || exit 1; \
	done

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)

.PHONY: all test clean fuzz fuzz-build
