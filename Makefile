# Every target creates .venv on first use, so on a fresh machine `make demo`
# and `make test` are the whole set-up.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
WS ?= workspaces/paper

.PHONY: venv test test-fast lint format demo bench study-a compare study-servo clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check vismem tests benchmarks
	$(BIN)/python -m pytest -q --durations=15

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check vismem tests benchmarks
	$(BIN)/ruff format --check vismem tests benchmarks

format: $(STAMP)
	$(BIN)/ruff format vismem tests benchmarks
	$(BIN)/ruff check --fix vismem tests benchmarks

demo: $(STAMP)
	bash scripts/demo.sh $(WS)

# the benchmarks' own extra (pycolmap, for the COLMAP comparison) on top of the dev venv
BENCH_STAMP := $(VENV)/.installed-bench
$(BENCH_STAMP): $(STAMP) pyproject.toml
	$(BIN)/pip install -q -e '.[dev,bench]'
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(BIN)/python benchmarks/run_all.py $(ARGS)

# experiment A's sensitivity study; regenerates the tables of docs/EXPERIMENT-A.md
study-a: $(STAMP)
	$(BIN)/python benchmarks/study_experiment_a.py

# experiment A as a study: every method on the paper task and two 20-task batches, paired
# ratios with bootstrap CIs, threshold sweeps, the mechanism's variants; regenerates
# docs/EXPERIMENT-A.md's generated section, docs/EXPERIMENT-A.csv and docs/figures/compare_*.png
compare: $(STAMP)
	$(BIN)/python benchmarks/compare_methods.py

# issue 10's tables: safeguards one at a time (README), intermediate views moved and the
# speed profiles (docs/servo.md); ONLY=views (say) regenerates one
study-servo: $(STAMP)
	$(BIN)/python benchmarks/study_servo.py $(if $(ONLY),--only $(ONLY))

clean:
	rm -rf $(VENV) .pytest_cache
