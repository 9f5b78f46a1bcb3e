# One entry point for a fresh machine: `make demo` and `make test` bootstrap .venv themselves.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# uv resolves and installs the same packages as pip, in parallel: ~20 s instead of ~100 s here;
# bytecode compiled at install as pip does (else every first import in a test process compiles)
UV_INSTALL := $(VENV)/bin/uv pip install --python $(PY) --compile-bytecode

# DDS discovery stays on this machine unless the caller says otherwise (see README, on the bus).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: demo test bench lint clean

INTERFACES := $(wildcard interfaces/busdoor_interfaces/* interfaces/busdoor_interfaces/msg/*.msg)

# The venv (its pip only brings uv), then busdoor_interfaces built into it with colcon
# (tools/build_interfaces.py: the rosidl wheels, the two fixes of the pip path and a .pth
# making it importable), then us.
$(STAMP): requirements.txt requirements-dev.txt requirements-interfaces.txt setup.py package.xml \
		tools/build_interfaces.py $(INTERFACES)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet 'uv>=0.5'
	$(UV_INSTALL) --quiet -r requirements-dev.txt
	$(PY) tools/build_interfaces.py
	$(UV_INSTALL) --quiet --no-deps --editable .
	touch $@

demo: $(STAMP)
	$(VENV)/bin/busdoor demo

# pytest on two workers, file by file (a file's module fixtures are built once), the slowest
# tests listed so that a CI log shows where the time goes
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -n 2 --dist loadfile --durations=20 test

bench: $(STAMP)
	$(UV_INSTALL) --quiet -r bench/requirements.txt
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) build install log .pytest_cache
