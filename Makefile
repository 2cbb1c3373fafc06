# The README's two commands are the contract: `make demo` and `make test` work on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= demo_out

.PHONY: setup demo test lint docs bench bench-np notebooks clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

# torch==2.13.0 first: that CPU wheel is on local disk; an open range would pull a CUDA build.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/arnp reproduce --quick --workers 2 --out $(OUT)

# two pytest-xdist workers, whole files each (a file's module fixtures are built once); the
# tests' conftest gives each worker its share of the cores. TEST_WORKERS=0: one process
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS) --dist loadfile tests; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing"; exit 1; fi; exit $$rc

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check arnp_pyro models inference tests bench studies docs

# the performance targets (bench/run.py) and the GP-task step times; the data path up to 10 000
# scenarios is its longest section (648 s with two trainings beside it, docs/log/performance.md);
# BNP=DIR (the regression/ folder of a checkout of the bnp code base) times its ANP beside ours
bench: $(STAMP)
	$(BIN)/python bench/run.py --out bench/results
	$(BIN)/python bench/gp_step_time.py --out bench/results $(if $(BNP),--reference $(BNP))

# the NP family's 1-D GP regression benchmark (5000 steps per model: about 10 minutes); BNP=DIR
# (bnp's regression/ folder) trains and scores its ANP in the same run, on the same tasks
bench-np: $(STAMP)
	$(BIN)/python bench/gp_regression.py --out bench/results $(if $(BNP),--reference $(BNP))

# docs/results.md from its template and the result files beside it (docs/results/)
docs: $(STAMP)
	$(BIN)/python docs/render_results.py

# the notebooks rendered with their outputs, for reading (build/ is not committed)
notebooks: $(STAMP)
	mkdir -p build/notebooks
	for f in notebooks/*.py; do \
	  (cd build/notebooks && ../../$(BIN)/jupytext --to ipynb --execute \
	    --output $$(basename $$f .py).ipynb ../../$$f) || exit 1; \
	done

clean:
	rm -rf $(VENV) demo_out bench/results .pytest_cache
