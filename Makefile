# make test: create .venv if missing, install the project, run pytest.
# make demo: the same set-up, then the end-to-end demo on the default robot (demo_output/).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test demo bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest

demo: $(STAMP)
	$(VENV)/bin/iscr-fusion demo --out demo_output

bench: $(STAMP)
	$(PY) benchmarks/bench_kinematics.py

clean:
	rm -rf $(VENV) demo_output .pytest_cache
