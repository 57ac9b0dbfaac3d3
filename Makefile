# Two set-up commands on a fresh machine: `make figures` and `make test`. Both create .venv first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: figures test lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[dev]'
	touch $@

# Until the paper pipeline exists: the open-loop demo and its plot.
figures: $(STAMP)
	$(PY) -m paper_figures.open_loop_demo --out build/demo

test: $(STAMP)
	$(PY) -m ruff check study solvers_bench paper_figures tests
	$(PY) -m mypy
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) -m solvers_bench.bench_plant

clean:
	rm -rf build results
