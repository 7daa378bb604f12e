# geo_transfer: `make help` lists the targets. `make demo` and `make test` install first when needed.
PY ?= python3
VENV ?= .venv
PYTHON := $(VENV)/bin/python
STAMP := $(VENV)/.installed
ARGS ?=

.DEFAULT_GOAL := help
.PHONY: help install demo test test-full train evaluate weights benchmark gpu-wheels gpu-check lint clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-10s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(PYTHON) -m pip install --upgrade pip
	$(PYTHON) -m pip install -e '.[dev]'
	touch $@

install: $(STAMP) ## create .venv and install the project with its dev extras

demo: $(STAMP) ## the paper's question in miniature: pretrained vs random-init EfficientNet-Lite0, rigid task, CPU, ~6 min
	HF_HUB_OFFLINE=1 $(PYTHON) train.py experiment=demo $(ARGS)

WORKERS ?= auto
test: $(STAMP) ## fast tests, one worker per core (WORKERS=0: in this process); real-data tests when ../shared/data exists
	HF_HUB_OFFLINE=1 $(PYTHON) -m pytest -m "not slow" -n $(WORKERS) --dist loadfile $(ARGS)

test-full: $(STAMP) ## all tests: adds the slow ones (paper backbones, sweeps, DDP, notebook)
	HF_HUB_OFFLINE=1 $(PYTHON) -m pytest $(ARGS)

train: $(STAMP) ## train with Hydra overrides, e.g. make train ARGS="backbone=dino_vitb16 task=fmatrix data.n=32"
	$(PYTHON) train.py $(ARGS)

evaluate: $(STAMP) ## evaluate a checkpoint or baseline, e.g. make evaluate ARGS="ckpt_path=outputs/.../best.ckpt"
	$(PYTHON) evaluate.py $(ARGS)

weights: $(STAMP) ## download the pretrained weights of the paper's seven backbones and the six beyond it (docs/backbones.md) into weights/ (needs the internet); ARGS=NAME... for some only
	$(PYTHON) -m geo_transfer.models.backbones download --dir weights $(if $(ARGS),$(ARGS),--beyond)

benchmark: $(STAMP) ## loader (batched on the device vs per item) and step throughput; ARGS="--gpu-table --device cuda" for the GPU table
	HF_HUB_OFFLINE=1 $(PYTHON) benchmarks/throughput.py $(ARGS)

gpu-wheels: $(STAMP) ## fetch into .whl/ the wheels a GPU machine without network needs (scripts/gpu_wheels.txt)
	$(PYTHON) scripts/gpu_wheels.py download $(ARGS)

gpu-check: ## on a GPU machine: GPU table, loaders, compile, smoke runs into OUT (ARGS=--dry-run: on the CPU)
	bash scripts/gpu_check.sh $(ARGS)

lint: $(STAMP) ## ruff
	$(PYTHON) -m ruff check geo_transfer tests benchmarks train.py evaluate.py

clean: ## remove outputs, caches and the virtualenv
	rm -rf outputs multirun .cache .pytest_cache .ruff_cache $(VENV)
