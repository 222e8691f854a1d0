# Two commands do all the set-up on a fresh machine:
#   make demo   builds .venv if missing, then runs SIEVE on the embedded dataset
#   make test   builds .venv (with the test extras) if missing, then runs the tests
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# The CPU build of torch; an unpinned torch would pull a multi-GB CUDA build.
TORCH  ?= torch==2.13.0
DEMO_OUT ?= runs/demo

.PHONY: demo test test-foreign lint bench clean-venv

$(BIN)/.core-installed:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[report]"
	touch $@

$(BIN)/.test-installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q "$(TORCH)"
	$(BIN)/pip install -q -e ".[dev]"
	bash scripts/ensure_system_deps.sh
	touch $(BIN)/.core-installed $@

demo: $(BIN)/.core-installed
	bash scripts/demo.sh $(BIN) $(DEMO_OUT)

test: $(BIN)/.test-installed
	$(BIN)/python -m pytest -q

# The property tests of docs/safety.md at full size (CI runs 100 cases of each).
test-foreign: $(BIN)/.test-installed
	SIEVE_FOREIGN_CASES=500 SIEVE_HOSTILE_CASES=500 $(BIN)/python -m pytest -q \
		tests/io/test_foreign_files.py tests/io/test_hostile_datasets.py

lint: $(BIN)/.test-installed
	$(BIN)/ruff check src tests benchmarks research
	$(BIN)/ruff format --check src tests benchmarks research
	$(BIN)/mypy

clean-venv:
	rm -rf $(VENV)
