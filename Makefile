# Entry points of the truss toolkit. Every target sets itself up on a fresh machine.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
APT_STAMP := build/.apt-toolchain
APT_PACKAGES := gcc-avr avr-libc binutils-avr simavr libsimavr-dev libsimavrparts1 libcmocka-dev clang libclang-rt-14-dev libelf-dev pkg-config avrdude
PORT ?= /dev/ttyACM0

.PHONY: setup toolchain test lint fmt bench demo firmware flash clean

setup: $(STAMP) toolchain

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip setuptools wheel
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[train,dev,cluster]'
	touch $@

# The C toolchain (AVR cross compiler, simavr, cmocka, clang for fuzzing) from Debian, when missing.
toolchain: $(APT_STAMP)

$(APT_STAMP):
	@mkdir -p build
	@if ! (command -v avr-gcc && command -v clang && test -f /usr/include/cmocka.h && test -d /usr/include/simavr) >/dev/null 2>&1; then \
		echo "installing the C toolchain: $(APT_PACKAGES)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PACKAGES) >/dev/null; \
	fi
	touch $@

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

fmt: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

test: setup lint
	$(MAKE) -C firmware test
	$(PY) -m pytest -q

bench: setup
	$(MAKE) -C firmware all
	$(PY) -m bench

demo: setup
	$(PY) -m codesign.pipeline

firmware: toolchain
	$(MAKE) -C firmware all

flash: firmware
	$(MAKE) -C firmware flash PORT=$(PORT)

clean:
	rm -rf build demo_out
