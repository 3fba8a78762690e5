# effgrasp — every command installs what it needs first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install test test-full lint demo bench bench-tta reproduce-smoke reproduce-mini clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# torch first and exactly: an unpinned torch pulls a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

test-full: $(STAMP)
	$(PY) -m pytest -q

demo: $(STAMP)
	$(PY) -m effgrasp.demo

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

# Val top-1 against wall-clock seconds, three nets x (fp32, default precision); TTA_MIN = total training minutes.
TTA_MIN ?= 30
bench-tta: $(STAMP)
	$(PY) benchmarks/time_to_accuracy.py --budget-min $(TTA_MIN)

# Synthetic pretraining into weights/ (effgrasp/pretrain.py; e.g. PRETRAIN_ARGS="--budget-min 60 --scenes 4000").
.PHONY: pretrain
pretrain: $(STAMP)
	$(PY) -m effgrasp.pretrain $(PRETRAIN_ARGS)

reproduce-smoke: $(STAMP)
	$(PY) -m experiments.reproduce_smoke --out outputs/reproduce-smoke

# The ablation (4 settings x 3 seeds) and the T sweep (5 T x 2 sigma x 2 seeds) on synthetic scenes and on the
# Cornell images at CORNELL (object-wise), about an hour on a 2-core CPU; tables in outputs/reproduce-mini.
CORNELL ?= ../shared/data/cornell
MINI_ARGS ?=
reproduce-mini: $(STAMP)
	$(PY) -m experiments.reproduce_mini --out outputs/reproduce-mini --cornell-root $(CORNELL) $(MINI_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check effgrasp tests benchmarks experiments

clean:
	rm -rf $(VENV) outputs .pytest_cache
