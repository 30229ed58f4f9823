# make test:      create .venv if missing, install the locked dependencies and the project, run pytest.
# make test-fast: the same without the tests marked slow.
# make check:     ruff (lint + import order) and mypy (strict on the whole package).
# make demo:      the same set-up, then the end-to-end demo on the default robot (demo_output/,
#                 its ranked table in demo_output/table.md).
# make bench:     every benchmark in benchmarks/, one table (BASELINE=<git ref> adds that tree's
#                 figures side by side, QUICK=1 the short version); benchmarks/README.md keeps it,
#                 and README.md its rows with an aim, the ROS node's table (bench_ros.py --readme) and
#                 tune's (bench_tune.py --readme).
# make readme:    copy the tables the demo and the benchmarks wrote into README.md's blocks
#                 (benchmarks/readme.py; nothing else of README.md changes).
# make lock:      re-resolve requirements/lock.txt from pyproject.toml (exact versions and hashes).
# make wheel:     build dist/iscr_fusion-<version>-py3-none-any.whl.
# make clients:   the lab's own tools on the outputs (not part of make test): installs Debian's
#                 liburdfdom-tools, python3-rosbag, rviz, ros-core, xvfb and imagemagick (apt-get,
#                 as root or with sudo), then tools/lab_clients.py prints one table of what passed
#                 (check_urdf, rosparam's YAML, ROS 1 rosbag, RViz under Xvfb screenshotted twice).
#
# Every install comes from requirements/lock.txt (CPython 3.11, Linux x86_64): pip installs exactly
# those versions, checked against their hashes, then the project itself without dependencies.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LOCK := requirements/lock.txt
LOCK_PYTHON := 3.11
EXTRAS := test,dev,ros
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: test test-fast check demo bench readme clean venv lock wheel clients

venv: $(STAMP)

$(STAMP): pyproject.toml $(LOCK)
	@$(PYTHON) -c 'import sys; v = "%d.%d" % sys.version_info[:2]; sys.exit(0 if v == "$(LOCK_PYTHON)" else \
		"$(LOCK) is for CPython $(LOCK_PYTHON) and $(PYTHON) is " + v + ": run make PYTHON=python$(LOCK_PYTHON)")'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --require-hashes --no-deps -r $(LOCK)
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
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
	$(PY) benchmarks/bench_ros.py --readme
	$(PY) benchmarks/bench_tune.py --readme --inextensible
	$(PY) benchmarks/bench_pin.py
	$(PY) benchmarks/bench_health.py
	$(PY) benchmarks/readme.py --only bench

readme: $(STAMP)
	$(PY) benchmarks/readme.py --demo demo_output --bench benchmarks/README.md

lock: $(STAMP)
	$(VENV)/bin/uv pip compile pyproject.toml $(foreach e,$(subst $(comma), ,$(EXTRAS)),--extra $(e)) \
		--generate-hashes --python-version $(LOCK_PYTHON) --python-platform x86_64-manylinux_2_28 \
		--upgrade --quiet -o $(LOCK)

wheel: $(STAMP)
	rm -rf dist
	$(PY) -m pip wheel -q --no-deps --no-build-isolation -w dist .

CLIENT_PACKAGES := liburdfdom-tools python3-rosbag rviz ros-core xvfb imagemagick
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

clients: $(STAMP)
	$(SUDO) apt-get install -y --no-install-recommends $(CLIENT_PACKAGES)
	$(PY) tools/lab_clients.py

clean:
	rm -rf $(VENV) demo_output dist .pytest_cache .mypy_cache .ruff_cache

comma := ,
