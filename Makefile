# effgrasp — every command installs what it needs first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install test test-full lint demo bench bench-tta gpu-check reproduce-smoke reproduce-mini clean

# Which torch build: by default torch==2.13.0 from the index pip is configured with (from PyPI on Linux that is
# the CUDA build, what a GPU user wants; this project's machine points pip at a local CPU wheel).
# CPU=1: the CPU-only build from PyTorch's index (no CUDA libraries to download); TORCH_INDEX=URL: torch from
# that index (e.g. another CUDA version's), PyPI kept for its dependencies. Both act on a fresh venv:
# make clean install CPU=1.
CPU ?=
TORCH_INDEX ?= $(if $(CPU),https://download.pytorch.org/whl/cpu)
TORCH_PIP_ARGS := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX) --extra-index-url https://pypi.org/simple)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# torch (and litdata's torchvision, the build that pairs with it) first, pinned, from the index chosen above;
	# the package install then keeps them.
	$(PY) -m pip install --quiet $(TORCH_PIP_ARGS) torch==2.13.0 torchvision==0.28.0
	$(PY) -m pip install --quiet -e ".[dev,int8]"
	# A CUDA torchvision beside a CPU-only torch (PyPI's 0.28.0 where torch came from a local CPU wheel) cannot
	# load, and torchmetrics imports it when present: remove it (litdata's numpy shards do not need it).
	$(PY) -c "import torchvision" 2>/dev/null || { echo "torchvision 0.28.0 cannot load beside this torch build (a CUDA torchvision, a CPU torch): removed, effgrasp does not need it (docs/install.md)"; $(PY) -m pip uninstall --quiet -y torchvision; }
	touch $(STAMP)

install: $(STAMP)

# The whole suite in one pytest process; its last line holds the totals. (It ran in four processes while an
# OpenVINO bug killed one process after about 770 tests: docs/install.md.) The 25 slowest tests are listed
# above that line, so a CI log says where the minutes went.
test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q --durations=25 tests

# The tests marked slow too (demo-sized fp32 vs bf16 runs: tens of minutes on a CPU without bf16 units).
test-full: $(STAMP)
	$(PY) -m pytest -q tests

demo: $(STAMP)
	$(PY) -m effgrasp.demo $(if $(REGENERATE),regenerate=true)

# effgrasp-app: a local page to try checkpoints on your own frames, on 127.0.0.1 and a free port (printed), with the
# shipped weights/*.ckpt; APP_ARGS="--port 8000 --checkpoints DIR_OR_FILES ..." (docs/app.md).
APP_ARGS ?=
.PHONY: app
app: $(STAMP)
	$(VENV)/bin/effgrasp-app $(APP_ARGS)

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

# Val top-1 against wall-clock seconds, three nets x (fp32, default precision); TTA_MIN = total training minutes.
TTA_MIN ?= 30
bench-tta: $(STAMP)
	$(PY) benchmarks/time_to_accuracy.py --budget-min $(TTA_MIN)

# Synthetic pretraining (effgrasp/pretrain.py) into outputs/pretrain/weights/ (copy a file to weights/ to ship it); resumes an
# interrupted run of the same arguments and refuses a run folder of other ones. The shipped file was made in two steps
# by hand (weights/README.md); one command now runs both: PRETRAIN_ARGS="--scenes 2000 --test-scenes 200 --budget-min 55 --anneal-min 20 --model effgrasp_lite --modalities d --output-size 224"
# REGENERATE=1: replace the scenes of another set found in its --data-dir (never done without it).
REGENERATE ?=
.PHONY: pretrain
pretrain: $(STAMP)
	$(PY) -m effgrasp.pretrain $(PRETRAIN_ARGS) $(if $(REGENERATE),--regenerate)

reproduce-smoke: $(STAMP)
	$(PY) -m experiments.reproduce_smoke --out outputs/reproduce-smoke

# The ablation (4 settings x 4 seeds) and the T sweep (5 T x 2 sigma x 2 seeds) on synthetic scenes, 1000 test
# scenes each, sized for paired tests: 107 min with one single-thread job on a shared 2-core EPYC
# (docs/results/reproduce-mini.md); tables in outputs/reproduce-mini.
# The Cornell images too (object-wise; they resolve only large differences): MINI_ARGS='--sources synthetic,cornell'
# with CORNELL=PATH.
CORNELL ?= ../shared/data/cornell
MINI_ARGS ?=
reproduce-mini: $(STAMP)
	$(PY) -m experiments.reproduce_mini --out outputs/reproduce-mini --cornell-root $(CORNELL) $(MINI_ARGS)

# The GPU path end to end in at most a few minutes on one GPU: trains model=effgrasp a few hundred steps on
# generated scenes with trainer=gpu at the default precision, evaluates, runs GraspDetector.detect on the GPU;
# report in outputs/gpu-check/gpu_check.{json,md} (experiments/gpu_check.py). Refuses where no GPU is visible.
GPU_CHECK_ARGS ?=
gpu-check: $(STAMP)
	$(PY) -m experiments.gpu_check --out outputs/gpu-check $(GPU_CHECK_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check effgrasp tests benchmarks experiments

clean:
	rm -rf $(VENV) outputs .pytest_cache
