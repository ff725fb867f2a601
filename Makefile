# One-command set-up and entry points. `make demo` runs the main job, `make test` the test suite.
# Without a sourced ROS 2 Jazzy, the pinned ros-jazzy-* wheels are installed into .venv;
# with ROS_DISTRO=jazzy sourced, .venv sees the system ROS instead (--system-site-packages).

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
ARGS ?=

# Every DDS process we start stays on this machine. Each run (the tests, the demo, a benchmark)
# reserves a ROS domain id of its own while it runs (robust_adaptive_control/domain.py).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
ifdef ROS_DOMAIN_ID
export ROS_DOMAIN_ID
endif

ifeq ($(ROS_DISTRO),jazzy)
VENV_FLAGS := --system-site-packages
ROS_REQS :=
else
VENV_FLAGS :=
ROS_REQS := -r requirements-ros.txt
endif

.PHONY: venv test test-quick lint demo reproduce bench soak soak-rss clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-ros.txt setup.py setup.cfg package.xml
	@$(PYTHON) -c "import sys; sys.exit(0 if sys.version_info >= (3, 11) else 'Python 3.11 or newer is needed (set PYTHON=...)')"
	$(PYTHON) -m venv $(VENV_FLAGS) $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt $(ROS_REQS)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: $(STAMP)
	$(PY) -m pytest $(ARGS)

# The quick loop while developing: no full-length demo or reproduction, on two pytest-xdist
# workers (one test module per worker). Not what CI runs; `make test` is.
test-quick: $(STAMP)
	$(PY) -m pytest -m "not slow" -n 2 --dist loadfile $(ARGS)

demo: $(STAMP)
	$(PY) -m robust_adaptive_control.cli.demo $(ARGS)

reproduce: $(STAMP)
	$(PY) -m robust_adaptive_control.cli.reproduce $(ARGS)

bench: $(STAMP)
	$(PY) benchmarks/run_all.py $(ARGS)

# Long studies, never part of `make test` or `make bench`: 20 consecutive realtime demo runs of
# arm_cartesian and joint_mrac (about an hour); ARGS='--load 1' with one CPU burner running.
soak: $(STAMP)
	$(PY) benchmarks/soak_demo_runs.py $(ARGS)

# Memory soak, never part of `make test` or `make bench`: 30 min lockstep then 10 min realtime
# of joint_mrac, the RSS of every node sampled, the estimates' range from the bag (docs/soak.md).
soak-rss: $(STAMP)
	$(PY) benchmarks/soak_rss.py $(ARGS)

clean:
	rm -rf $(VENV) build install log .pytest_cache
