# Two entry points, both self-contained on a fresh machine (python3 with venv is all they need).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

.PHONY: setup demo lint test bench
setup: $(STAMP)

# vehicle-sim + the coordinator + the zenoh bus, case 3 over MAVLink; figures in runs/demo
demo: $(STAMP)
	$(VENV)/bin/gcs-bearing demo

# ruff (lint and format) over everything, mypy over the package (strict on control/ and mavlink/)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy gcs_bearing vehicle_sim

test: lint
	$(PY) -m pytest -n 2 --dist loadgroup -q

bench: $(STAMP)
	$(PY) benchmarks/montecarlo.py
