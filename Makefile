# predsync — the two commands of the README: `make reproduce` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out

.PHONY: venv test test-all lint docs reproduce studies bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# two workers (pytest-xdist); each document's examples, and the live runtime's runs, keep to one
# worker (tests/conftest.py); `PYTEST_WORKERS=0 make test` runs the suite in one process
PYTEST_WORKERS ?= 2
XDIST := -n $(PYTEST_WORKERS) --dist loadgroup

test: venv
	$(BIN)/python -m pytest -q -m "not slow" $(XDIST)

test-all: venv
	$(BIN)/python -m pytest -q $(XDIST)

lint: venv
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

# the figures of the docs drawn from the code (docs/figures/layers.svg: the import graph)
docs: venv
	$(BIN)/python docs/figures/layers.py
	$(BIN)/python docs/figures/physical_rule.py
	$(BIN)/python docs/figures/result_plot.py

reproduce: venv
	$(BIN)/predsync reproduce all --out $(OUT)

# The shipped studies on an embedded Dask cluster (about six minutes on 2 cores: the three
# paper studies, then the robustness studies over real networks, docs/networks.md; and about
# as long again for net_clock_estimate, 198 runs of 11,000 steps); reruns
# skip the cases already done. `make reproduce` afterwards links them from out/index.html.
STUDIES := delay_scale beta_range monte_carlo \
           net_jitter net_loss net_burst net_mismatch net_clock net_tradeoff \
           net_dag_jitter net_dag_loss net_clock_estimate net_route_change
studies: venv
	for s in $(STUDIES); do \
	  $(BIN)/predsync sweep studies/$$s.toml --out $(OUT)/studies/$$s --resume || exit 1; \
	done
	$(BIN)/python -c "from predsync.paper.site import write_index; write_index('$(OUT)')"

bench: venv
	$(BIN)/predsync bench --agents 10000 --depth 20 --steps 1000 --q 4

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis
