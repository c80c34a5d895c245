# Two commands on a fresh clone with nothing but python3 and make:
#   make run   - plan case study 1, fly it on the bus (18 vehicle processes, MAVSDK uplink,
#                lockstep), record it, and write logs/<run-id>/ (plan.json, summary.json,
#                run.mcap, the paper's figures)
#   make test  - lint, type-check and the whole test suite (unit, contract, end-to-end)
#   make quick - the unit and contract tiers without the slow cases (under a minute)
# All create or update .venv themselves.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
RUN_ID ?= $(shell date -u +%Y%m%dT%H%M%SZ)-case1
SCENARIO ?= sim/scenarios/case1.toml

.PHONY: venv run test quick lint typecheck unit contract e2e bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(PY) -m sim run $(SCENARIO) --log-dir logs/$(RUN_ID)

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

typecheck: $(STAMP)
	$(PY) -m mypy fleet_wire ground_station vehicle sim tests

quick: $(STAMP)
	$(PY) -m pytest -q -m "not slow" tests/unit tests/contract

unit: $(STAMP)
	$(PY) -m pytest -q tests/unit

contract: $(STAMP)
	$(PY) -m pytest -q tests/contract

e2e: $(STAMP)
	$(PY) -m pytest -q tests/e2e

test: lint typecheck
	$(PY) -m pytest -q tests

bench: $(STAMP)
	$(PY) -m sim bench planner

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
