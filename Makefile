# Set-up and entry points. `make quickstart` and `make test` each install everything first.
VENV ?= .venv
PY := $(VENV)/bin/python
# The CPU wheel of torch 2.13.0 lies on this machine's disk; elsewhere pick your own build.
TORCH_SPEC ?= torch==2.13.0

# pip warns once per configured index that lacks a package ("WARNING: Location '...' is ignored:
# it is neither a file nor a directory"), a fact of this machine's pip config, not of the install;
# those lines are dropped, every other line of pip stays. pipefail keeps pip's exit code.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
PIP_INSTALL := $(PY) -m pip install --no-warn-script-location
PIP_QUIET := 2>&1 | { grep -v "^WARNING: Location '.*' is ignored: it is neither a file nor a directory" || true; }

.PHONY: setup quickstart test test-all clean-data

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PIP_INSTALL) -q --upgrade pip $(PIP_QUIET)
	$(PIP_INSTALL) -q --no-compile "$(TORCH_SPEC)" $(PIP_QUIET)
	$(PIP_INSTALL) -q --no-compile -e ".[dev]" $(PIP_QUIET)
	@# pip compiles the bytecode of its ~30 000 files one by one; compileall uses every core
	@# (set-up 70 -> 59 s on 2 cores, results/quickstart_time.md). The few files that are not
	@# Python 3.11 (torch's py312 test helpers) fail to compile, as under pip: hence "|| true".
	@# SUMO's bundled contributed tools raise SyntaxWarnings ("is" with a literal) when compiled.
	$(PY) -W ignore::SyntaxWarning -m compileall -q -j 0 $(VENV)/lib > /dev/null || true
	touch $@

# Main job: generate -> preprocess -> train -> closed-loop eval -> metrics table + pictures.
quickstart: setup
	$(VENV)/bin/python -m drope_traj.apps.quickstart

# Fast suite (CI's first step; .ci/run then runs the slow ones). `make test-all` adds the slow tests.
test: setup
	$(VENV)/bin/pytest -q -m "not slow" -n 2

test-all: setup
	$(VENV)/bin/pytest -q -n 2

clean-data:
	rm -rf data/generated data/processed
