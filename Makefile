# morphquad — every target sets up .venv first, so each works on a fresh machine.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTEST_ARGS ?=
# make test: the tests on the simulator's clock (lockstep, in-process, fuzzing) run on every core;
# the ones on the wall clock (real-time SITL, the browser) then run alone, as they would fly.
JOBS    ?= $(shell nproc 2>/dev/null || echo 2)

.PHONY: setup lint test test-fast fuzz demo figures bench bench-tools compiled compiled-start robustness attack browser clean firmware firmware-tools

# The panel's browser test drives Debian's chromium (Playwright cannot fetch a browser here).
CHROMIUM := /usr/bin/chromium
SUDO    := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[ground,sim,test]'
	@touch $(STAMP)

browser:
	@test -x $(CHROMIUM) || { echo "installing Debian's chromium for the panel test"; \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get update -q && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q chromium; }

# The fuzzers run at 25 % of their depth here (tests/fuzzing.py), with a fixed seed (tests/conftest.py);
# make fuzz runs them in full, drawing new inputs each run.
FUZZ_SCALE ?= 0.25

# Static checks (pyproject.toml [tool.ruff], [tool.mypy]: strict on companion/ outside daemon/):
# seconds, so make test runs them first.
lint: $(STAMP)
	$(BIN)/ruff check companion groundstation sim_bridge tests
	$(BIN)/mypy

# compiled-start first: the compiled build (about two minutes of one core) runs in the background
# beside the browser, firmware and lint steps, and the tests that need it wait for it.
test: $(STAMP) compiled-start browser firmware lint
	MQ_FUZZ_SCALE=$(FUZZ_SCALE) $(BIN)/python -m pytest -m "not realtime" -n $(JOBS) --dist loadgroup --durations=15 $(PYTEST_ARGS)
	$(BIN)/python -m pytest -m realtime --durations=10 $(PYTEST_ARGS)

fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=dev MQ_FUZZ_SCALE=1 $(BIN)/python -m pytest -n $(JOBS) tests/test_arduino_link.py tests/test_fuzz_inputs.py \
	  tests/test_mavlink_gcs.py tests/test_mavlink_mocap.py tests/test_mission_schema.py tests/test_zenoh_contract.py $(PYTEST_ARGS)

# The hostile and mistaken inputs (part of make test too): floods, long missions, spoofed poses, a
# board that restarts or whose clock jumps, stalls, bad files and values, the panel off loopback.
attack: $(STAMP) browser
	$(BIN)/python -m pytest tests/test_attack_sitl.py tests/test_board_faults_sitl.py tests/test_stall_sitl.py \
	  tests/test_bad_files.py tests/test_limits.py tests/test_panel_security.py tests/test_panel_access.py \
	  tests/test_board_clock.py tests/test_ground.py $(PYTEST_ARGS)
	$(BIN)/python -m pytest tests/test_flight_commands.py -k "spoofed or 1e9" $(PYTEST_ARGS)

# Units and in-process closed loops, in about a minute: no real parts (tests/conftest.py), nothing slow.
test-fast: $(STAMP)
	MQ_FUZZ_SCALE=0.25 $(BIN)/python -m pytest -m "not slow and not realtime and not integration" -n $(JOBS) $(PYTEST_ARGS)

# The simulated vehicle in real time, the companion daemon and the panel (http://127.0.0.1:8080);
# Ctrl-C stops all three. Fly the four experiments from the panel's mission chooser.
demo: $(STAMP)
	$(BIN)/mq-sim stack

# The four experiments flown in-process, with their figures under artifacts/figures.
figures: $(STAMP)
	$(BIN)/mq-sim demo

# valgrind counts the daemon's instructions a tick (tests/bench/bench_daemon.py): a figure that
# repeats under load, where the CPU times drift by tens of per cent.
bench: $(STAMP) firmware bench-tools
	$(BIN)/python tests/bench/run.py

bench-tools:
	@command -v valgrind >/dev/null 2>&1 || { echo "installing Debian's valgrind for make bench"; \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get update -q && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q valgrind; }

# The flight core compiled by mypyc beside the checkout (build/compiled/<hash>/, companion/native.py
# lists the modules); run anything against it with PYTHONPATH=<the folder it prints>. On the Pi:
# sudo deploy/install.sh --compiled.
compiled: $(STAMP)
	$(BIN)/python -m tests.compiled

# The same build started in the background (its output in build/compiled.log): tests/compiled.py
# builds one tree at a time under a lock, so a test that needs it waits for this build and takes
# it, or builds it itself (and reports why) if this one failed. A Ctrl-C leaves it to finish (2 min).
compiled-start: $(STAMP)
	@mkdir -p build && { $(BIN)/python -m tests.compiled > build/compiled.log 2>&1 & }

# Issue 11: the Monte Carlo campaign (N draws per case over the four experiments and the step
# suite) and the step suite on the nominal airframe; tables, JSON and figures under artifacts/robustness.
ROBUSTNESS_ARGS ?= --n 50 --jobs 2
robustness: $(STAMP)
	$(BIN)/mq-sim robustness --suite --jobs 2 --out artifacts/robustness; \
	$(BIN)/mq-sim robustness $(ROBUSTNESS_ARGS) --out artifacts/robustness

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis artifacts

# ---- the Nano firmware (deploy/arduino/) and its emulator harness (sim_bridge/harness/) ------------
# `make firmware` builds the sketch for the Nano (ATmega328P, 16 MHz) with Debian's avr-gcc and the
# Arduino AVR core, warnings as errors in our sources, checks flash and RAM against the Nano's
# budgets, and leaves build/firmware/morphquad_link.hex for avrdude (deploy/README.md). It also
# builds two test variants that hang loop() once (MQ_TEST_HANG_AFTER_MS: 1 s after power-on for the
# board alone, 9 s for a flight) and the libsimavr harness that runs any ELF in the loop (mq-sim sitl
# --firmware).
FW_PACKAGES := gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev libelf-dev pkg-config
AVR_HOME    := /usr/share/arduino/hardware/arduino/avr
FW          := build/firmware
SKETCH      := deploy/arduino/morphquad_link
AVR_FLAGS   := -mmcu=atmega328p -DF_CPU=16000000L -DARDUINO=10819 -DARDUINO_AVR_NANO -DARDUINO_ARCH_AVR \
               -Os -g -ffunction-sections -fdata-sections
AVR_INC     := -I$(AVR_HOME)/cores/arduino -I$(AVR_HOME)/variants/eightanaloginputs \
               -I$(AVR_HOME)/libraries/Wire/src -I$(AVR_HOME)/libraries/Wire/src/utility
AVR_CXX     := -std=gnu++11 -fno-exceptions -fno-threadsafe-statics
OUR_WARN    := -Wall -Wextra -Werror
# The core as the IDE builds it, less WString.cpp (the sketch uses no String; Debian's avr-gcc 5.4
# lacks the DECIMAL_DIG it needs) and the USB files (the 328P has no USB).
CORE_SRC    := $(filter-out %/WString.cpp %/CDC.cpp %/USBCore.cpp %/PluggableUSB.cpp, \
                 $(wildcard $(AVR_HOME)/cores/arduino/*.c $(AVR_HOME)/cores/arduino/*.cpp)) \
               $(AVR_HOME)/libraries/Wire/src/Wire.cpp $(AVR_HOME)/libraries/Wire/src/utility/twi.c
CORE_OBJ    := $(patsubst $(AVR_HOME)/%,$(FW)/core/%.o,$(CORE_SRC))
SKETCH_DEPS := $(SKETCH)/morphquad_link.ino $(SKETCH)/mq_frame.cpp $(SKETCH)/mq_frame.h
HANG_MS     := 1000
HANG_FLIGHT_MS := 9000

firmware-tools:
	@missing=""; for p in $(FW_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "installing Debian's$$missing for the firmware"; \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get update -q && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q $$missing; fi

firmware: firmware-tools
	@$(MAKE) --no-print-directory $(FW)/morphquad_link.hex $(FW)/morphquad_link_hang.elf \
	  $(FW)/morphquad_link_hang_flight.elf $(FW)/libmqfw.so
	@sh deploy/arduino/check_size.sh $(FW)/morphquad_link.elf

$(FW)/core/%.c.o: $(AVR_HOME)/%.c
	@mkdir -p $(dir $@)
	avr-gcc $(AVR_FLAGS) -std=gnu11 -w $(AVR_INC) -c $< -o $@

$(FW)/core/%.cpp.o: $(AVR_HOME)/%.cpp
	@mkdir -p $(dir $@)
	avr-g++ $(AVR_FLAGS) $(AVR_CXX) -w $(AVR_INC) -c $< -o $@

$(FW)/core.a: $(CORE_OBJ)
	rm -f $@ && avr-ar rcs $@ $^

$(FW)/mq_frame.o: $(SKETCH)/mq_frame.cpp $(SKETCH)/mq_frame.h
	@mkdir -p $(FW)
	avr-g++ $(AVR_FLAGS) $(AVR_CXX) $(OUR_WARN) $(AVR_INC) -c $< -o $@

$(FW)/sketch.o: $(SKETCH_DEPS) $(FW)/mq_frame.o
	avr-g++ $(AVR_FLAGS) $(AVR_CXX) $(OUR_WARN) $(AVR_INC) -I$(SKETCH) -x c++ -c $< -o $@

$(FW)/sketch_hang.o: $(SKETCH_DEPS) $(FW)/mq_frame.o
	avr-g++ $(AVR_FLAGS) $(AVR_CXX) $(OUR_WARN) $(AVR_INC) -I$(SKETCH) -DMQ_TEST_HANG_AFTER_MS=$(HANG_MS) -x c++ -c $< -o $@

$(FW)/sketch_hang_flight.o: $(SKETCH_DEPS) $(FW)/mq_frame.o
	avr-g++ $(AVR_FLAGS) $(AVR_CXX) $(OUR_WARN) $(AVR_INC) -I$(SKETCH) -DMQ_TEST_HANG_AFTER_MS=$(HANG_FLIGHT_MS) -x c++ -c $< -o $@

$(FW)/morphquad_link.elf: $(FW)/sketch.o $(FW)/mq_frame.o $(FW)/core.a
	avr-gcc -mmcu=atmega328p -Os -Wl,--gc-sections -o $@ $(FW)/sketch.o $(FW)/mq_frame.o $(FW)/core.a -lm

$(FW)/morphquad_link_hang.elf: $(FW)/sketch_hang.o $(FW)/mq_frame.o $(FW)/core.a
	avr-gcc -mmcu=atmega328p -Os -Wl,--gc-sections -o $@ $(FW)/sketch_hang.o $(FW)/mq_frame.o $(FW)/core.a -lm

$(FW)/morphquad_link_hang_flight.elf: $(FW)/sketch_hang_flight.o $(FW)/mq_frame.o $(FW)/core.a
	avr-gcc -mmcu=atmega328p -Os -Wl,--gc-sections -o $@ $(FW)/sketch_hang_flight.o $(FW)/mq_frame.o $(FW)/core.a -lm

$(FW)/morphquad_link.hex: $(FW)/morphquad_link.elf
	avr-objcopy -O ihex -R .eeprom $< $@

$(FW)/libmqfw.so: sim_bridge/harness/mqfw.c
	@mkdir -p $(FW)
	cc -O2 -fPIC -shared -Wall -Wextra -Werror $$(pkg-config --cflags simavr simavrparts) $< -o $@ \
	  $$(pkg-config --libs simavr simavrparts) -lelf -lm
