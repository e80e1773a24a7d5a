# Set-up and entry points. `make quickstart` and `make test` each install everything first.
VENV ?= .venv
PY := $(VENV)/bin/python
# The CPU wheel of torch 2.13.0 lies on this machine's disk; elsewhere pick your own build.
TORCH_SPEC ?= torch==2.13.0

.PHONY: setup quickstart test test-all clean-data

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile "$(TORCH_SPEC)"
	$(PY) -m pip install -q --no-compile -e ".[dev]"
	@# pip compiles the bytecode of its ~30 000 files one by one; compileall uses every core
	@# (set-up 70 -> 59 s on 2 cores, results/quickstart_time.md). The few files that are not
	@# Python 3.11 (torch's py312 test helpers) fail to compile, as under pip: hence "|| true".
	$(PY) -m compileall -q -j 0 $(VENV)/lib > /dev/null || true
	touch $@

# Main job: generate -> preprocess -> train -> closed-loop eval -> metrics table + pictures.
quickstart: setup
	$(VENV)/bin/python -m drope_traj.quickstart

# Fast suite (what CI runs). `make test-all` adds the slow tests.
test: setup
	$(VENV)/bin/pytest -q -m "not slow" -n 2

test-all: setup
	$(VENV)/bin/pytest -q -n 2

clean-data:
	rm -rf data/generated data/processed
