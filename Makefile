# One entry point for users and CI. `make test` and `make demo` install first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# `make demo` is the whole system on the simulator: vehicle + camera stream, plan, fly, scan, eval.
# `make demo-px4` is the same with PX4 SITL (SIH) as the vehicle, in a network namespace of its own.
# `make system-deps` apt-installs what the tests need outside pip (Chromium, PostgreSQL, libzbar).
# PX4: `make test` runs the px4 tests (tests/px4) against PX4_SITL_BIN, else against the shared
# build at ../shared/px4-sitl/bin/px4 when it exists; without either they are skipped, saying so.
.PHONY: install test test-px4 demo demo-px4 bench clean system-deps

PX4_SITL_BIN ?= $(wildcard $(abspath ..)/shared/px4-sitl/bin/px4)
ifneq ($(PX4_SITL_BIN),)
export PX4_SITL_BIN
endif

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[all,test]'
	touch $(STAMP)

# Two rounds: the tests that only compute run on both cores (pytest-xdist); the flights that
# race a vehicle against the wall clock (the simulated one at 40x, PX4 SIH at 5x) then run
# alone, as they need the machine to themselves. Both rounds always run; either failing fails.
test: install
	@$(BIN)/python -m pytest -q -n 2 -m "not serial"; unit=$$?; \
	$(BIN)/python -m pytest -q -m serial; serial=$$?; \
	test $$unit -eq 0 -a $$serial -eq 0

test-px4: install
	$(BIN)/python -m pytest -q tests/px4

demo: install
	$(BIN)/yard-sitl demo

demo-px4: install
	$(BIN)/yard-sitl demo --px4 $(PX4_SITL_BIN)

bench: install
	$(BIN)/python benchmarks/plan_bench.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis

SUDO := $(if $(filter 0,$(shell id -u)),,sudo)

system-deps:
	$(SUDO) apt-get update
	$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium postgresql libzbar0
