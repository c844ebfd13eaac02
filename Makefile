# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench bench-all bench-ab robustness tradeoff soak lint clean venv firmware-test firmware-lib firmware-avr firmware-simavr

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,lint]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/balancer demo

test: $(STAMP)
	$(PY) -m pytest

# ruff, configured in pyproject.toml ([tool.ruff]); .ci/run runs it too
lint: $(STAMP)
	$(VENV)/bin/ruff check .

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

# one table: loop cost, frame-to-command latency, decoder rate, lock-step speed, closed loop
bench: $(STAMP)
	nice -n 10 $(PY) benchmarks/bench.py

# every detailed benchmark (codec, link, loop, simulator physics, closed-loop targets)
bench-all: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# the loop's cost per tick against an older commit (OLD, default 3bc0377), alternated rounds
OLD ?= 3bc0377
bench-ab: $(STAMP)
	$(PY) benchmarks/loop_ab.py --old $(OLD)

# the README's robustness table: the daemon on rigs that differ from its config (lock-step)
robustness: $(STAMP)
	nice -n 10 $(PY) benchmarks/bench_robustness.py

# the trade-off curves: nominal targets against the robust rows along robustness knobs
# (lock-step, ~6 min; table on stdout, out/tradeoff.png, out/tradeoff.json)
tradeoff: $(STAMP)
	nice -n 10 $(PY) benchmarks/bench_tradeoff.py

# the daemon against the pty rig in real time with light faults; SOAK_S seconds (default 600)
SOAK_S ?= 600
soak: $(STAMP)
	SOAK_S=$(SOAK_S) $(PY) benchmarks/soak.py

# --- reference firmware (firmware_protocol/c: portable core; firmware_protocol/arduino: AVR) ---
FW_C      := firmware_protocol/c
FW_AVR    := firmware_protocol/arduino
FW_OUT    := build/firmware
FW_CORE   := $(FW_C)/bal_wire.c $(FW_C)/bal_fw.c
FW_HDRS   := $(FW_C)/bal_wire.h $(FW_C)/bal_fw.h
HOST_CC   ?= gcc
FW_WARN   := -std=c99 -pedantic -Wall -Wextra -Werror -Wshadow -Wconversion -Wno-sign-conversion
FW_SAN    := -fsanitize=address,undefined -fno-sanitize-recover=all
AVR_MCU   := atmega328p
AVR_FLAGS := -mmcu=$(AVR_MCU) -DF_CPU=16000000UL -Os -ffunction-sections -fdata-sections -Wl,--gc-sections
FW_BUILD_ID := 0x$(shell git rev-parse --short=8 HEAD 2>/dev/null || echo 0)UL
SUDO      := $(shell [ "$$(id -u)" = 0 ] || echo sudo -n)

# The C core's unit tests on the host: every vector, the rules of PROTOCOL.md 7, a fuzz loop.
firmware-test: $(FW_OUT)/test_bal
	$(FW_OUT)/test_bal

$(FW_OUT)/vectors.h: firmware_protocol/vectors.json $(FW_C)/tests/gen_vectors.py
	@mkdir -p $(FW_OUT)
	python3 $(FW_C)/tests/gen_vectors.py $< $@

$(FW_OUT)/test_bal: $(FW_CORE) $(FW_HDRS) $(FW_C)/tests/test_bal.c $(FW_OUT)/vectors.h
	$(HOST_CC) $(FW_WARN) $(FW_SAN) -O1 -g -I$(FW_C) -I$(FW_OUT) $(FW_CORE) $(FW_C)/tests/test_bal.c -o $@

# The core as a shared library for ctypes (the cross-check and `--firmware native`); the
# Python side builds the same thing itself when this target has not been run.
firmware-lib: $(STAMP)
	$(PY) -c "from balancer_daemon.sim.native_firmware import build_library; print(build_library())"

# The ATmega328P image (Uno/Nano): installs Debian's gcc-avr/avr-libc when missing, skips with
# a message when they cannot be installed; prints flash and RAM use and fails if they do not
# leave room (flash <= 24 KiB of 32, static RAM <= 1.25 KiB of 2: the rest is the stack's).
firmware-avr:
	@if ! command -v avr-gcc >/dev/null 2>&1; then \
	  echo "firmware-avr: avr-gcc missing, installing gcc-avr avr-libc binutils-avr (apt-get)"; \
	  mkdir -p $(dir $(FW_OUT)); \
	  ($(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq \
	    gcc-avr avr-libc binutils-avr) >$(FW_OUT).apt.log 2>&1 || true; \
	fi; \
	if ! command -v avr-gcc >/dev/null 2>&1; then \
	  echo "firmware-avr: SKIPPED: no avr-gcc and it could not be installed (apt-get install gcc-avr avr-libc)"; \
	  exit 0; \
	fi; \
	$(MAKE) --no-print-directory $(FW_OUT)/avr/balancer-fw.hex
	@avr-size -C --mcu=$(AVR_MCU) $(FW_OUT)/avr/balancer-fw.elf 2>/dev/null || avr-size $(FW_OUT)/avr/balancer-fw.elf
	@set -- $$(avr-size $(FW_OUT)/avr/balancer-fw.elf | tail -1); \
	  flash=$$(($$1 + $$2)); ram=$$(($$2 + $$3)); \
	  echo "firmware-avr: flash $$flash of 32768 bytes, static RAM $$ram of 2048 bytes"; \
	  test $$flash -le 24576 && test $$ram -le 1280 || { echo "firmware-avr: too big"; exit 1; }

# The image itself in the loop: balancer-fw.elf under simavr balances the simulated ball
# (lock-step, a watchdog check, and real time over the pty). Installs simavr when missing.
firmware-simavr: $(STAMP) firmware-avr
	@if [ ! -e /usr/include/simavr/sim_avr.h ]; then \
	  echo "firmware-simavr: installing simavr libsimavr-dev (apt-get)"; \
	  mkdir -p $(dir $(FW_OUT)); \
	  ($(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq \
	    simavr libsimavr-dev) >$(FW_OUT).simavr-apt.log 2>&1 || true; \
	fi; \
	if [ ! -e /usr/include/simavr/sim_avr.h ] || ! command -v avr-gcc >/dev/null 2>&1; then \
	  echo "firmware-simavr: SKIPPED: needs avr-gcc and libsimavr-dev, which could not be installed"; \
	  exit 0; \
	fi; \
	$(PY) -m pytest -q tests/test_firmware_avr_loop.py

$(FW_OUT)/avr/balancer-fw.hex: $(FW_CORE) $(FW_HDRS) $(wildcard $(FW_AVR)/*.c $(FW_AVR)/*.h)
	@mkdir -p $(FW_OUT)/avr
	avr-gcc $(FW_WARN) $(AVR_FLAGS) -DBAL_FW_BUILD=$(FW_BUILD_ID) -I$(FW_C) -I$(FW_AVR) \
	  $(FW_CORE) $(wildcard $(FW_AVR)/*.c) -o $(FW_OUT)/avr/balancer-fw.elf
	avr-objcopy -O ihex -R .eeprom $(FW_OUT)/avr/balancer-fw.elf $@

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
