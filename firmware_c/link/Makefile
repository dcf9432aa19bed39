# firmware_c/link/Makefile -- quadstep Internet link (qs_link.c), host build with libsodium.
#
#   make            build/qs_link_cli (driver for tests/protocol_test.py) and build/test_link
#   make test       builds with ASan/UBSan and runs build/test_link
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

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)

.PHONY: all test clean
