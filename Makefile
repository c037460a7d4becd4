# Every target bootstraps .venv on a fresh machine, then does its job.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba_cache
export MPLBACKEND ?= Agg
export RERUN_DISABLE_ANALYTICS = 1
OUT ?= out

.PHONY: venv demo test bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -qq --upgrade pip
	$(BIN)/python -m pip install -qq -e '.[test]'
	mkdir -p $(NUMBA_CACHE_DIR)
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p $(OUT)
	@# a demo that trips ends within 60 s more, the stand left in its safe state (a lab run waits for the flywheels)
	$(BIN)/rig run config/cyclograms/stand_regimes_ab.yaml --stand emulated --live --safe-wait 60 --out $(OUT)/stand_regimes_ab.mcap
	$(BIN)/rig plot $(OUT)/stand_regimes_ab.mcap --out $(OUT)/stand_regimes_ab.png
	$(BIN)/rig review --brief $(OUT)/stand_regimes_ab.mcap
	@echo "log: $(OUT)/stand_regimes_ab.mcap  live traces: $(OUT)/stand_regimes_ab.rrd  plot: $(OUT)/stand_regimes_ab.png"

# first the unit tests and the offline integration tests (nothing on the wall clock) on TEST_WORKERS
# processes (--dist loadgroup: each offline module on one worker, its module fixtures built once); then
# the wall-clock integration tests one at a time, with nothing else running: their runs must not
# compete with each other or with CPU-bound tests for the two cores (tests/integration/conftest.py)
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup -m "not wall_clock" tests/unit tests/integration
	$(BIN)/python -m pytest -q -m wall_clock tests/integration

bench: $(STAMP)
	@command -v cyclictest >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq rt-tests) >/dev/null 2>&1; } || echo "cyclictest (rt-tests) not available: the loop-lateness reference is skipped"
	$(BIN)/python -m pytest -q -s tests/bench

clean:
	rm -rf $(VENV) $(NUMBA_CACHE_DIR) $(OUT)
