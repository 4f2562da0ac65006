# navpolicy: train a navigation policy, export it to bit-exact fixed-point C, verify it.
# `make help` lists the targets. Every target that needs Python runs `make setup` first.

SHELL      := /bin/bash
PYTHON3    ?= python3
VENV       := .venv
PY         := $(VENV)/bin/python
BUILD      := build
SEED       ?= 0
N          ?= 20000
PRESET     ?= default
DATA       ?= $(BUILD)/data/expert.csv
MODEL      ?= $(BUILD)/model/policy.onnx
DTYPE      ?= int8
ROUNDING   ?= double
CALIB      ?= $(DATA)
CC         ?= cc
export PYTHONHASHSEED := 0

.DEFAULT_GOAL := help
.PHONY: help setup demo test test-slow data bench-sim clean

help:             ## list the targets with one line each
	@grep -hE '^[a-zA-Z0-9_.-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/^([^:]+):.*## (.*)/  \1\t\2/' | expand -t 18

setup: $(VENV)/.stamp ## create .venv with the pinned packages and install the project (idempotent)
$(VENV)/.stamp: requirements.txt pyproject.toml
	@test -x $(PY) || $(PYTHON3) -m venv $(VENV)
	$(VENV)/bin/pip install -q --disable-pip-version-check -r requirements.txt
	$(VENV)/bin/pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

demo: setup       ## the main job end to end on built-in defaults
	$(PY) -m training.collect --n 2000 --seed $(SEED) --out $(BUILD)/demo/expert.csv
	$(PY) -m host_sim.render --seed $(SEED) --out $(BUILD)/demo/map.png
	@echo "demo: wrote $(BUILD)/demo/expert.csv and $(BUILD)/demo/map.png"

test: setup       ## the fast test suite (under ten minutes on two cores)
	$(PY) -m pytest -q -n 2

test-slow: setup  ## the long tests too (marker `slow`)
	$(PY) -m pytest -q -n 2 -m ''

data: setup       ## expert dataset -> build/data/expert.csv (+ .json); N=, SEED= override
	$(PY) -m training.collect --n $(N) --seed $(SEED) --out $(DATA)

bench-sim: setup  ## simulator throughput: labeled samples/s and sensed robot-steps/s
	$(PY) -m host_sim.bench_sim --seed $(SEED)

clean:            ## remove build/ (keeps .venv)
	rm -rf $(BUILD) policy_bench policy_eval
