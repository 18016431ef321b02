# Set-up and the two entry points: `make demo` and `make test`; the habits that CI checks
# before the tests: `make lint typecheck docs`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.docs-installed

.PHONY: demo test test-fast lint typecheck docs bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,dask]'
	touch $(STAMP)

# The docs' tools (Sphinx, myst-parser, furo, sphinxcontrib-mermaid) on top of the test set.
$(DOCS_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,dask,docs]'
	touch $(DOCS_STAMP)

demo: $(STAMP)
	$(BIN)/hetsim run --scene paper --mode shared --steps 200 --out out/demo --force
	@echo
	@echo "next: draw the run's timeline (open the HTML in a browser):"
	@echo "  $(BIN)/hetsim report out/demo/timeline.json --out out/demo/report.html"
	@echo "hetsim is $(BIN)/hetsim; 'source $(BIN)/activate' puts it on PATH as 'hetsim'."

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

docs: $(DOCS_STAMP)
	$(BIN)/sphinx-build -W --keep-going -b html docs docs/_build/html

bench: $(STAMP)
	$(BIN)/hetsim bench --quick --json out/bench.json

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache docs/_build
