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

# Two phases: every test that runs no ROS graph on TEST_WORKERS xdist workers (a test file stays
# on one worker, so its module fixtures are built once), then the live-graph tests in one
# process, alone on the machine: they time their samples and would starve beside a busy worker.
# Exit status 5 (nothing collected, e.g. PYTEST_ARGS naming one phase's tests) is not a failure.
test: setup
	@$(VPY) -m pytest -m 'not live' -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS); first=$$?; \
	$(VPY) -m pytest -m live $(PYTEST_ARGS); second=$$?; \
	for code in $$first $$second; do [ $$code -eq 0 ] || [ $$code -eq 5 ] || exit $$code; done; \
	[ $$first -eq 0 ] || [ $$second -eq 0 ] || { echo 'no test collected' >&2; exit 5; }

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
