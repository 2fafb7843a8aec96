# predsync — the two commands of the README: `make reproduce` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out

.PHONY: venv test test-all lint reproduce bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

test: venv
	$(BIN)/python -m pytest -q -m "not slow" src tests

test-all: venv
	$(BIN)/python -m pytest -q src tests

lint: venv
	$(BIN)/ruff check src tests
	$(BIN)/ruff format --check src tests

reproduce: venv
	$(BIN)/predsync reproduce all --out $(OUT)

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis
