# CHPO developer entry points. Everything runs from the project's own .venv, which
# `make install` (or any target that needs it) creates from requirements/lock.txt.
#
#   make install    create/refresh .venv: pinned deps, chpo_msgs interfaces, chpo (editable)
#   make demo       short headless demo run into runs/demo, then continued through ROS 2
#   make test       all tests not marked slow (ROS tests included, on a private domain)
#   make test-slow  only the tests marked slow
#   make bench      benchmark scripts
#   make lint       ruff + mypy on chpo_core, chpo_ros and sim_nodes
#   make clean      build artifacts and caches (keeps .venv and runs/)
#   make distclean  clean + remove .venv

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := test

PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --disable-pip-version-check
PIP_VERSION := 26.3
# Asked for exactly: a CPU wheel on these machines' disk. Any other spelling (plain `torch`,
# an open range with no torch installed) downloads a multi-GB CUDA build.
TORCH_PIN := torch==2.13.0
LOCK := requirements/lock.txt
PYTEST_ARGS ?=

# Stamps: each step reruns when it failed half-way or its inputs changed.
BASE_STAMP := $(VENV)/.base-installed
MSG_STAMP := $(VENV)/.msgs-installed
STAMP := $(VENV)/.installed
MSG_SRCS := msg_schemas/pyproject.toml msg_schemas/CMakeLists.txt msg_schemas/package.xml \
	$(wildcard msg_schemas/msg/*.msg msg_schemas/srv/*.srv)
# A package that appears later re-triggers the (cheap) editable install.
PKG_INITS := $(wildcard chpo_core/__init__.py chpo_ros/__init__.py sim_nodes/__init__.py)

# Environment for every process that may start rclpy: discovery on loopback only (never
# multicast out of the network interface), a private domain id and a temp log folder.
# Callers (e.g. .ci/run) may pass their own ROS_DOMAIN_ID / ROS_LOG_DIR; a log folder made
# here is removed when the recipe line ends.
ROS_ENV = export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; \
	export ROS_DOMAIN_ID="$${ROS_DOMAIN_ID:-$$(( RANDOM % 101 + 1 ))}"; \
	if [ -z "$${ROS_LOG_DIR:-}" ]; then \
	  ROS_LOG_DIR="$$(mktemp -d "$${TMPDIR:-/tmp}/chpo-roslog.XXXXXX")"; \
	  trap 'rm -rf "$$ROS_LOG_DIR"' EXIT; fi; \
	export ROS_LOG_DIR;
# Clear Fast DDS shared-memory segments left by killed processes (the script runs
# `python3` from PATH, hence the venv first on PATH); failure is not an error.
SHM_CLEAN = if [ -x $(VENV)/bin/fastdds ]; then \
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VENV)/bin/fastdds shm clean >/dev/null 2>&1 || true; fi;

.PHONY: install demo test test-slow bench lint fmt clean distclean

install:
	rm -f $(BASE_STAMP) $(MSG_STAMP) $(STAMP)
	$(MAKE) --no-print-directory $(STAMP)

$(BASE_STAMP): $(LOCK)
	rm -f $@
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --progress-bar off --upgrade pip==$(PIP_VERSION)
	$(PIP) install --progress-bar off $(TORCH_PIN)
	$(PIP) install --progress-bar off -r $(LOCK)
	touch $@

# The ROS interface package, built by scikit-build-core in an isolated build env from the
# ros-jazzy-* wheels (about 30 s). Its runtime deps are already in the lock.
$(MSG_STAMP): $(BASE_STAMP) $(MSG_SRCS)
	rm -f $@
	$(PIP) install --progress-bar off --no-deps --force-reinstall ./msg_schemas
	touch $@

# The project itself, editable; --no-deps so nothing re-resolves torch, then `pip check`
# proves the lock covers every dependency.
$(STAMP): $(MSG_STAMP) pyproject.toml $(PKG_INITS)
	rm -f $@
	$(PIP) install --progress-bar off --no-deps -e .
	$(PIP) check
	$(ROS_ENV) $(PY) -c "import torch, rclpy; from chpo_msgs.msg import Observation; print('venv ok: torch', torch.__version__)"
	touch $@

# Headless CHPO training + eval (chpo_core.demo), then the same run continued and evaluated
# through the ROS 2 nodes (chpo_ros.tools.ros_demo: sims, policy, recorder, learner via chpo-launch).
demo: $(STAMP)
	$(ROS_ENV) $(PY) -m chpo_core.demo --out runs/demo
	$(ROS_ENV) $(SHM_CLEAN) $(PY) -m chpo_ros.tools.ros_demo --run runs/demo --out runs/demo/ros

test: $(STAMP)
	$(ROS_ENV) $(SHM_CLEAN) $(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

# pytest exits 5 when nothing is selected; no slow test yet is not a failure.
test-slow: $(STAMP)
	$(ROS_ENV) $(SHM_CLEAN) rc=0; $(PY) -m pytest -q -m slow $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "no slow tests selected"; rc=0; fi; exit $$rc

bench: $(STAMP)
	$(ROS_ENV) $(PY) benchmarks/bench_tasks.py
	$(ROS_ENV) $(PY) benchmarks/reference_controllers.py

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy

fmt: $(STAMP)
	$(PY) -m ruff format .
	$(PY) -m ruff check --fix .

clean:
	rm -rf build dist ./*.egg-info msg_schemas/build msg_schemas/dist msg_schemas/_skbuild \
		.pytest_cache .mypy_cache .ruff_cache
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
