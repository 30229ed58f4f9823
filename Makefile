# make test:      create .venv if missing, install the project, run pytest.
# make test-fast: the same without the tests marked slow.
# make check:     ruff (lint + import order) and mypy (strict on kinematics and estimation).
# make demo:      the same set-up, then the end-to-end demo on the default robot (demo_output/).
# make bench:     every benchmark in benchmarks/, figures side by side.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test test-fast check demo bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,dev]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest

test-fast: $(STAMP)
	$(PY) -m pytest -m "not slow"

check: $(STAMP)
	$(VENV)/bin/ruff check iscr_fusion factors tests benchmarks
	$(VENV)/bin/mypy

demo: $(STAMP)
	$(VENV)/bin/iscr-fusion demo --out demo_output

bench: $(STAMP)
	$(PY) benchmarks/bench_kinematics.py
	$(PY) benchmarks/bench_tracker.py
	$(PY) benchmarks/bench_smoother.py
	$(PY) benchmarks/bench_health.py

clean:
	rm -rf $(VENV) demo_output .pytest_cache .mypy_cache .ruff_cache
