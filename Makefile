# The two README commands: `make demo` (set-up, then reproduce the paper) and `make test`.
PYTHON ?= python3.11
# Small matrices everywhere: one BLAS thread avoids oversubscription (a 5x5 expm took
# 2 ms with the default thread pool under load, 16 us with one thread).
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast test-fea test-memcheck install lint typecheck build clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,fea]'
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy components harness fmus

build: $(STAMP)
	$(BIN)/capsule-cosim build

# Two workers, one per core; a test file stays on one worker (its module fixtures run once).
# The FE solver's checks (minutes of NGSolve) have their own lane, test-fea.
test: $(STAMP) lint typecheck
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not fea and not memcheck"

# The FE solver's checks: the coarse FE table against the committed one, air cores
# against Biot-Savart (about 1.5 min on 2 cores).
test-fea: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m fea

# A Python host's exit after a Python FMU under valgrind (about 30 s; needs valgrind).
test-memcheck: $(STAMP)
	$(BIN)/python -m pytest -q -m memcheck

# The tests not marked slow: under a minute.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow and not fea and not memcheck"

demo: $(STAMP)
	$(BIN)/capsule-cosim reproduce --out report

clean:
	rm -rf $(VENV) fmus/*.fmu fmus/.build ssp_scenarios/*.ssp report analysis bench
