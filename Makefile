# psr_ros: set up, demo, test. Every target builds on `make setup`, which creates .venv from
# nothing (pinned ROS 2 Jazzy wheels + the science stack), builds psr_interfaces into it and
# installs psr_ros editable. Re-running it when nothing changed does nothing.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
VPY := $(VENV)/bin/python
BUILD := build
INTERFACE_SOURCES := $(wildcard msg_defs/psr_interfaces/msg/*.msg msg_defs/psr_interfaces/srv/*.srv \
	msg_defs/psr_interfaces/action/*.action) \
	msg_defs/psr_interfaces/CMakeLists.txt msg_defs/psr_interfaces/package.xml
OUT ?= demo_output
PYTEST_ARGS ?=
TEST_WORKERS ?= 2

.PHONY: setup demo test lint bench lock parameter-docs clean

setup: $(VENV)/.psr_ros-installed

$(VENV)/.deps-installed: requirements/lock.txt tools/check_platform.sh
	@tools/check_platform.sh "$(PYTHON)"
	@[ -x $(VPY) ] || "$(PYTHON)" -m venv $(VENV)
	$(VPY) -m pip install --quiet --disable-pip-version-check -r requirements/lock.txt
	@touch $@

$(VENV)/.interfaces-built: $(VENV)/.deps-installed $(INTERFACE_SOURCES) tools/build_interfaces.sh
	tools/build_interfaces.sh $(VENV) $(BUILD)/psr_interfaces
	@touch $@

$(VENV)/.psr_ros-installed: $(VENV)/.interfaces-built setup.py setup.cfg package.xml tools/install_ament_layout.py
	$(VPY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(VPY) tools/install_ament_layout.py
	@touch $@

demo: setup
	$(VENV)/bin/psr demo --out $(OUT)

# Two groups at once: the live-graph tests (every test that takes a ROS domain) in one process at
# normal priority, because they time samples; beside them, at the lowest CPU priority, the tests
# that run no ROS graph on TEST_WORKERS xdist workers (a test file stays on one worker, so its
# module fixtures are built once). The live tests mostly wait on the emulated rig, and the
# niced workers fill that idle time without starving them. The niced group's report follows.
# Exit status 5 (nothing collected, e.g. PYTEST_ARGS naming one group's tests) is no failure.
# One BLAS thread per process: the test processes already fill both cores, and OpenBLAS's
# threads would only spin against them (test/core/test_identification.py alone: 71 -> 62 s
# wall, 118 -> 58 s CPU).
test: setup
	@export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1; log=$$(mktemp); \
	nice -n 19 $(VPY) -m pytest -m 'not live' -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS) \
		> $$log 2>&1 & background=$$!; \
	$(VPY) -m pytest -m live $(PYTEST_ARGS); live=$$?; \
	wait $$background; rest=$$?; \
	echo '== the tests that run no ROS graph (run beside the live ones)'; cat $$log; rm -f $$log; \
	for code in $$live $$rest; do [ $$code -eq 0 ] || [ $$code -eq 5 ] || exit $$code; done; \
	[ $$live -eq 0 ] || [ $$rest -eq 0 ] || { echo 'no test collected' >&2; exit 5; }

# ruff on every Python tree; mypy as mypy.ini sets it (strict on psr_ros/core).
lint: setup
	$(VENV)/bin/ruff check psr_ros test bench tools launch
	$(VENV)/bin/mypy

bench: setup
	@for b in bench/bench_*.py; do echo "== $$b"; $(VPY) $$b || exit 1; done

# The README's parameter tables and config/params/ are generated from the nodes' ParameterSpecs.
parameter-docs: setup
	$(VPY) tools/parameter_docs.py

# Re-resolve the pins from requirements/direct.in in a scratch venv.
lock:
	rm -rf $(BUILD)/lock-venv && "$(PYTHON)" -m venv $(BUILD)/lock-venv
	$(BUILD)/lock-venv/bin/pip install --quiet -r requirements/direct.in
	$(BUILD)/lock-venv/bin/python tools/freeze_lock.py > requirements/lock.txt

clean:
	rm -rf $(VENV) $(BUILD) install log .pytest_cache .mypy_cache
