# One entry point for users and CI. `make test` and `make demo` install first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# `make demo` is the whole system on the simulator: vehicle + camera stream, plan, fly, scan, eval.
# `make system-deps` apt-installs what the tests need outside pip (Chromium, PostgreSQL, libzbar).
.PHONY: install test demo bench clean system-deps

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

test: install
	$(BIN)/python -m pytest -q

demo: install
	$(BIN)/yard-sitl demo

bench: install
	$(BIN)/python benchmarks/plan_bench.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis

SUDO := $(if $(filter 0,$(shell id -u)),,sudo)

system-deps:
	$(SUDO) apt-get update
	$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium postgresql libzbar0
