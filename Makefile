# Two set-up commands on a fresh machine: `make figures` and `make test`. Both create .venv first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    := build/paper

# every file of the study package: a change reruns the experiments (each skips itself if its key
# -- configuration + code version -- is unchanged)
STUDY_SRC := $(shell find study -type f \( -name '*.py' -o -name '*.csv' \) 2>/dev/null)
RUNS      := paper/mpc paper/gp-mpc paper-unannounced/mpc paper-unannounced/gp-mpc
RESULTS   := $(foreach r,$(RUNS),results/$(r)/trace.csv)
PAPER     := results/paper/mpc/trace.csv results/paper/gp-mpc/trace.csv
UNANN     := results/paper-unannounced/mpc/trace.csv results/paper-unannounced/gp-mpc/trace.csv
COMMON    := paper_figures/plotting.py paper_figures/paths.py paper_figures/cli.py study/common/plotstyle.py | $(STAMP)
TABLEDEPS := paper_figures/tables.py paper_figures/paper_values.py

ARTEFACTS := $(OUT)/fig1_block_diagram.png $(OUT)/fig2_training_data.png $(OUT)/fig3_announced.png \
             $(OUT)/fig4_announced_closeup.png $(OUT)/fig5_unannounced.png \
             $(OUT)/fig6_unannounced_closeup.png $(OUT)/table1_hyperparameters.md \
             $(OUT)/table2_results.md $(OUT)/table3_meals.md

.PHONY: figures test lint bench bench-quick bench-solvers golden population faults-population campaign clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[dev]'
	touch $@

figures: $(OUT)/REPORT.md

results/%/trace.csv: $(STUDY_SRC) paper_figures/run_experiments.py | $(STAMP)
	$(PY) -m paper_figures.run_experiments --only $*

$(OUT)/fig1_block_diagram.png: paper_figures/fig1_block_diagram.py $(COMMON)
	$(PY) -m paper_figures.fig1_block_diagram
$(OUT)/fig2_training_data.png: paper_figures/fig2_training_data.py results/paper/gp-mpc/trace.csv $(COMMON)
	$(PY) -m paper_figures.fig2_training_data
$(OUT)/fig3_announced.png: paper_figures/fig3_announced.py $(PAPER) $(COMMON)
	$(PY) -m paper_figures.fig3_announced
$(OUT)/fig4_announced_closeup.png: paper_figures/fig4_announced_closeup.py $(PAPER) $(COMMON)
	$(PY) -m paper_figures.fig4_announced_closeup
$(OUT)/fig5_unannounced.png: paper_figures/fig5_unannounced.py $(UNANN) $(COMMON)
	$(PY) -m paper_figures.fig5_unannounced
$(OUT)/fig6_unannounced_closeup.png: paper_figures/fig6_unannounced_closeup.py $(UNANN) $(COMMON)
	$(PY) -m paper_figures.fig6_unannounced_closeup
$(OUT)/table1_hyperparameters.md: paper_figures/table1_hyperparameters.py $(TABLEDEPS) results/paper/gp-mpc/trace.csv $(COMMON)
	$(PY) -m paper_figures.table1_hyperparameters
$(OUT)/table2_results.md: paper_figures/table2_results.py $(TABLEDEPS) $(PAPER) $(COMMON)
	$(PY) -m paper_figures.table2_results
$(OUT)/table3_meals.md: paper_figures/table3_meals.py $(TABLEDEPS) $(PAPER) $(UNANN) $(COMMON)
	$(PY) -m paper_figures.table3_meals
$(OUT)/REPORT.md: paper_figures/report.py $(ARTEFACTS) $(RESULTS) $(COMMON)
	$(PY) -m paper_figures.report
	@echo "wrote $@"

# Population study (issue 6): the sweep is resumable and keyed, the report a pure function of it.
results/population/summary.csv: experiments/population.toml $(STUDY_SRC) | $(STAMP)
	$(PY) -m study sweep experiments/population.toml --out results/population
build/population/REPORT.md: paper_figures/population_report.py results/population/summary.csv $(COMMON)
	$(PY) -m paper_figures.population_report --results results/population --out build/population
population: build/population/REPORT.md

# Fault robustness across all 30 patients (beyond issue 7's three)
results/faults_population/summary.csv: experiments/faults_population.toml $(STUDY_SRC) | $(STAMP)
	$(PY) -m study sweep experiments/faults_population.toml --out results/faults_population
build/faults_population/REPORT.md: paper_figures/faults_population_report.py results/faults_population/summary.csv $(COMMON)
	$(PY) -m paper_figures.faults_population_report --results results/faults_population --out build/faults_population
faults-population: build/faults_population/REPORT.md

# Fault campaign (issue 7)
campaign: $(STAMP)
	$(PY) -m study.experiments.campaign

# The golden metrics are written by this rule only (tests/golden/paper_metrics.csv).
golden: $(RESULTS) paper_figures/make_golden.py | $(STAMP)
	$(PY) -m paper_figures.make_golden

test: $(STAMP)
	$(PY) -m ruff check study solvers_bench paper_figures tests
	$(PY) -m mypy
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) -m solvers_bench.bench_plant
	$(PY) -m solvers_bench.bench_closed_loop
	$(PY) -m solvers_bench.bench_closed_loop --path native --solver PROXQP
	# one run at a time: per-step times without a second closed loop on the other core
	$(PY) -m solvers_bench.bench_solvers --jobs 1 --out build/bench

bench-quick: $(STAMP)
	$(PY) -m solvers_bench.bench_solvers --quick --out build/bench-quick

bench-solvers: $(STAMP)
	$(PY) -m solvers_bench.compare_solvers

clean:
	rm -rf build results

# Identified controller models (one per patient, study/data/models/<patient>.json), 2 processes.
MODEL_SRC := $(wildcard study/identification/*.py) study/patient/plant.py study/control/lunze.py
.PHONY: models identification-report
models: build/models.stamp
build/models.stamp: $(MODEL_SRC) | $(STAMP)
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(PY) -m study.identification --patient all --out study/data/models --jobs 2
	mkdir -p build && touch $@
identification-report: build/models.stamp paper_figures/identification_report.py | $(STAMP)
	$(PY) -m paper_figures.identification_report
