# make test:      create .venv if missing, install the project, run pytest.
# make test-fast: the same without the tests marked slow.
# make check:     ruff (lint + import order) and mypy (strict on kinematics and estimation).
# make demo:      the same set-up, then the end-to-end demo on the default robot (demo_output/).
# make bench:     every benchmark in benchmarks/, one table (BASELINE=<git ref> adds that tree's
#                 figures side by side, QUICK=1 the short version); benchmarks/README.md keeps it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test test-fast check demo bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,dev,ros]'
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
	$(PY) benchmarks/run_all.py --readme $(if $(BASELINE),--baseline $(BASELINE)) $(if $(QUICK),--quick)
	$(PY) benchmarks/bench_ros.py
	$(PY) benchmarks/bench_tune.py
	$(PY) benchmarks/bench_pin.py
	$(PY) benchmarks/bench_health.py

clean:
	rm -rf $(VENV) demo_output .pytest_cache .mypy_cache .ruff_cache
