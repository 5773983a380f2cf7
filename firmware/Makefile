# Valve-board firmware: AVR build, simavr harness, host-side C tests and fuzzing.
#   make all             ELF + HEX + harness under build/firmware/, prints avr-size
#   make test            generated-header check + all + cmocka tests + bounded fuzz run +
#                        flash/RAM budget check
#   make generate        core/protocol.h from host/protocol.json (all does it when stale)
#   make flash PORT=...  avrdude to an Arduino Uno
SHELL := /bin/bash
ROOT := $(abspath ..)
OUT := $(ROOT)/build/firmware
PORT ?= /dev/ttyACM0
FLASH_BAUD ?= 115200
FUZZ_SECONDS ?= 30
FLASH_BUDGET := 8192
RAM_BUDGET := 1024
PYTHON ?= $(shell test -x $(ROOT)/.venv/bin/python && echo $(ROOT)/.venv/bin/python || echo python3)

CORE_SRC := core/cobs.c core/crc16.c core/frame.c core/device.c
CORE_HDR := $(sort $(wildcard core/*.h) core/protocol.h)
DESCRIPTION := $(ROOT)/host/protocol.json
GENERATOR := protocol/gen_header.py $(ROOT)/host/protocol.py
WARN := -Wall -Wextra -Werror

AVR_CC := avr-gcc
AVR_CFLAGS := -mmcu=atmega328p -DF_CPU=16000000UL -std=gnu99 -Os $(WARN) \
	-ffunction-sections -fdata-sections -DTP_CRC16_EXTERNAL_UPDATE
AVR_LDFLAGS := -mmcu=atmega328p -Wl,--gc-sections

ELF := $(OUT)/truss-fw.elf
HEX := $(OUT)/truss-fw.hex
HARNESS := $(OUT)/truss-fw-sim
UNIT := $(OUT)/test_core
FUZZ := $(OUT)/fuzz_parser
VECTORS_H := $(OUT)/vectors.h

.PHONY: all test generate check-generated size size-check unit fuzz flash clean

all: $(ELF) $(HEX) $(HARNESS) size

$(OUT):
	mkdir -p $@

# The protocol header is generated from the description and committed (so that the firmware
# builds without Python too); the build regenerates it whenever the description changes.
core/protocol.h: $(DESCRIPTION) $(GENERATOR)
	$(PYTHON) protocol/gen_header.py $(DESCRIPTION) $@

generate:
	$(PYTHON) protocol/gen_header.py $(DESCRIPTION) core/protocol.h

# Fails when the committed header is not what the description gives (run before any build
# step could regenerate it).
check-generated:
	@tmp=$$(mktemp) && trap 'rm -f "$$tmp"' EXIT && \
	$(PYTHON) protocol/gen_header.py $(DESCRIPTION) "$$tmp" && \
	if ! cmp -s core/protocol.h "$$tmp"; then \
		diff -u core/protocol.h "$$tmp" | head -40; \
		echo "FAIL: firmware/core/protocol.h is stale: it is not what host/protocol.json gives."; \
		echo "      Regenerate it with: make -C firmware generate   (then commit it)"; \
		exit 1; \
	fi; \
	echo "firmware/core/protocol.h is current with host/protocol.json"

$(ELF): $(CORE_SRC) $(CORE_HDR) avr/main.c avr/crc16_avr.c | $(OUT)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ avr/main.c avr/crc16_avr.c $(CORE_SRC)

$(HEX): $(ELF)
	avr-objcopy -O ihex -R .eeprom $< $@

size: $(ELF)
	avr-size --format=avr --mcu=atmega328p $(ELF) 2>/dev/null || avr-size $(ELF)

# Flash = .text + .data (initialisers live in flash); static RAM = .data + .bss (+ .noinit).
size-check: $(ELF)
	@read -r text data bss <<<"$$(avr-size -A $(ELF) | awk '$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} $$1==".noinit"{n=$$2} END{print t+0, d+0, b+n}')"; \
	flash=$$((text + data)); ram=$$((data + bss)); \
	echo "firmware size: flash $$flash / $(FLASH_BUDGET) bytes, static RAM $$ram / $(RAM_BUDGET) bytes"; \
	if [ $$flash -gt $(FLASH_BUDGET) ]; then echo "FAIL: flash $$flash bytes exceeds $(FLASH_BUDGET)"; exit 1; fi; \
	if [ $$ram -gt $(RAM_BUDGET) ]; then echo "FAIL: static RAM $$ram bytes exceeds $(RAM_BUDGET)"; exit 1; fi

$(HARNESS): sim/harness.c | $(OUT)
	cc -std=gnu99 -O2 $(WARN) $$(pkg-config --cflags simavr simavrparts) -o $@ sim/harness.c \
		$$(pkg-config --libs simavr) -lelf -lpthread

$(VECTORS_H): protocol/vectors.json test/gen_vectors.py | $(OUT)
	$(PYTHON) test/gen_vectors.py protocol/vectors.json $@

$(UNIT): test/test_core.c test/vec_types.h $(VECTORS_H) $(CORE_SRC) $(CORE_HDR) | $(OUT)
	cc -std=c99 -g -O1 $(WARN) -fsanitize=address,undefined -fno-sanitize-recover=all \
		-I$(OUT) -Itest -o $@ test/test_core.c $(CORE_SRC) -lcmocka

unit: $(UNIT)
	$(UNIT)

$(FUZZ): fuzz/fuzz_parser.c $(CORE_SRC) $(CORE_HDR) | $(OUT)
	clang -std=c99 -g -O1 $(WARN) -fsanitize=fuzzer,address,undefined \
		-fno-sanitize-recover=all -o $@ fuzz/fuzz_parser.c $(CORE_SRC)

# Bounded run from the committed seed corpus; any crash, leak or UB report fails the build.
fuzz: $(FUZZ)
	rm -rf $(OUT)/fuzz-corpus && mkdir -p $(OUT)/fuzz-corpus $(OUT)/fuzz-artifacts
	cp fuzz/corpus/* $(OUT)/fuzz-corpus/
	$(FUZZ) -max_total_time=$(FUZZ_SECONDS) -max_len=512 -print_final_stats=1 \
		-artifact_prefix=$(OUT)/fuzz-artifacts/ $(OUT)/fuzz-corpus 2>&1 | \
		tee $(OUT)/fuzz.log | grep -E "^(#[0-9]+.*DONE|stat::number_of_executed_units|==[0-9]+==ERROR|SUMMARY)" ; \
		exit $${PIPESTATUS[0]}

test: check-generated
	$(MAKE) all unit fuzz size-check

flash: $(HEX)
	avrdude -p m328p -c arduino -P $(PORT) -b $(FLASH_BAUD) -D -U flash:w:$(HEX):i

clean:
	rm -rf $(OUT)
