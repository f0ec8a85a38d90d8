# The two README commands: `make demo` (set-up, then reproduce the paper) and `make test`.
PYTHON ?= python3.11
# Small matrices everywhere: one BLAS thread avoids oversubscription (a 5x5 expm took
# 2 ms with the default thread pool under load, 16 us with one thread).
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast test-fea test-long install lint typecheck build clean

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
# The FE solver's checks (minutes of NGSolve) and the whole-system checks have their own
# lanes, test-fea and test-long.
test: $(STAMP) lint typecheck
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not fea and not long"

# The FE solver's checks: the coarse FE table against the committed one, air cores
# against Biot-Savart (about 1.5 min on 2 cores).
test-fea: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m fea

# The whole-system checks of tens of seconds each: other engines (libcosim, FMPy), the
# C hosts, the wheel, the bench shapes, the analysis against simulation, native physics,
# repeated exits, a Python host's exit under valgrind, Dask sweeps (about 4-9 min on 2 cores).
test-long: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m long

# The tests not marked slow: one to two minutes.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow"

demo: $(STAMP)
	$(BIN)/capsule-cosim reproduce --out report

clean:
	rm -rf $(VENV) fmus/*.fmu fmus/.build ssp_scenarios/*.ssp report analysis bench robustness
