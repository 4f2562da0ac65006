# navpolicy: train a navigation policy, export it to bit-exact fixed-point C, verify it.
# `make help` lists the targets. Every target that needs Python runs `make setup` first.
# Products are file targets: a target builds what it needs when missing or stale (its inputs, or
# the arguments it was made with, changed) and reuses it otherwise; checks and commands stay phony.

SHELL      := /bin/bash
PYTHON3    ?= python3
VENV       := .venv
PY         := $(VENV)/bin/python
BUILD      ?= build
# the defaults a build directory keeps for itself: make demo writes $(BUILD)/demo/settings.mk (the demo's preset and
# sizes), so make BUILD=build/demo eval / bench / target ... work on the demo's files (an explicit VAR= still wins)
-include $(BUILD)/settings.mk
SEED       ?= 0
N          ?= 20000
PRESET     ?= default
DATA       ?= $(BUILD)/data/expert.csv
# training writes build/model/ (a non-default PRESET: build/model-<preset>/)
TRAIN_DIR  ?= $(BUILD)/model$(if $(filter default,$(PRESET)),,-$(PRESET))
MODEL      ?= $(TRAIN_DIR)/policy.onnx
DTYPE      ?= int8
DTYPES     := int8 int16 float32
ROUNDING   ?= double
SCAN_SECTOR ?= min
EVAL_N     ?= 300
EPISODES   ?= 200
CC         ?= cc
# the sensor layout of `make data` (training.collect --beams/--fov/...; empty: the paper's 17 x 180 deg);
# training takes it from the dataset
BEAMS      ?=
FOV        ?=
LAYOUT_ARGS ?=
LAYOUT_FLAGS = $(strip $(if $(BEAMS),--beams $(BEAMS)) $(if $(FOV),--fov $(FOV)) $(LAYOUT_ARGS))
comma      := ,
export PYTHONHASHSEED := 0

# calibration: the dataset + the states the model visits in closed loop (training writes visited.csv
# beside the model; a model from elsewhere gets its visited.csv only if one lies beside it)
# paths may hold spaces: $(call esc,P) is P as one make word (for prerequisites); recipes quote '$(P)'
empty      :=
sp         := $(empty) $(empty)
esc         = $(subst $(sp),\$(sp),$(1))
same        = $(if $(subst x$(1),,x$(2)),,y)
VISITED     = $(shell dirname -- '$(MODEL)')/visited.csv
CALIB      ?= $(DATA)$(if $(or $(call same,$(TRAIN_DIR)/policy.onnx,$(MODEL)),$(shell test -f '$(VISITED)' && echo y)),$(comma)$(VISITED))
# a QDQ model (onnxruntime's quantizer: QuantizeLinear nodes) brings its own scales: no calibration prerequisites
MODEL_IS_QDQ = $(shell grep -qa QuantizeLinear '$(MODEL)' 2>/dev/null && echo yes)
CALIB_FILES = $(if $(MODEL_IS_QDQ),,$(subst $(comma), ,$(call esc,$(CALIB))))

# the C sources and flags: one list, owned by export/csources.py
POLICY_SRCS   = $(shell $(PYTHON3) -m export.csources srcs)
POLICY_CFLAGS = $(shell $(PYTHON3) -m export.csources cflags)
C_INPUTS     := $(wildcard firmware_c/*.c firmware_c/*.h) $(wildcard export/*.py)
# host-only fast kernels of the bench builds (build/bench/*_fast): same integers, vectorizer-friendly dot
BENCH_FAST_CFLAGS ?= -DPOLICY_FAST_DOT -march=native

# $(call args,NAME,VALUE): a file under build/.args/ rewritten only when VALUE changes, so a product
# that lists it as a prerequisite is rebuilt when the arguments it was made with change
args = $(shell mkdir -p $(BUILD)/.args && f='$(BUILD)/.args/$(1)' && v='$(2)' && \
         { [ -f "$$f" ] && [ "$$(cat "$$f")" = "$$v" ] || printf '%s' "$$v" > "$$f"; } && echo "$$f")

FW          = $(BUILD)/firmware
fw_lib      = $(FW)/$(1)/libpolicy.so
EXPORT_DTYPES = $(if $(filter all,$(DTYPE)),$(DTYPES),$(subst $(comma), ,$(DTYPE)))
FW_DIR      = $(FW)/$(firstword $(EXPORT_DTYPES))

.DEFAULT_GOAL := help
# The writers of these products install them atomically (a temp file or set, then one rename): make must
# never delete one when a recipe dies by a signal (it would delete the set just installed, through the
# build/firmware/<dtype> symlink, if the kill comes after the switch)
.PRECIOUS: $(FW)/%/libpolicy.so $(DATA) $(TRAIN_DIR)/policy.pt $(TRAIN_DIR)/policy.onnx $(TRAIN_DIR)/visited.csv
.PHONY: help setup setup-ray sysdeps demo test test-slow data train export test-parity eval eval-generalize results target bench bench-sim \
        clean expert-eval ceiling tsne sweep fuzz asan cppcheck label

help:             ## list the targets with one line each
	@grep -hE '^[a-zA-Z0-9_.-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/^([^:]+):.*## (.*)/  \1\t\2/' | expand -t 18

setup: $(VENV)/.stamp ## create .venv with the pinned packages and install the project (idempotent)
$(VENV)/.stamp: requirements.txt pyproject.toml
	@test -x $(PY) || $(PYTHON3) -m venv $(VENV)
	$(VENV)/bin/pip install -q --disable-pip-version-check -r requirements.txt
	$(VENV)/bin/pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

sysdeps:          ## the system packages the tests need (ARM gcc + newlib, qemu-system-arm, clang + libFuzzer, cppcheck, cmake): apt-get installs the missing ones (tests/sysdeps.sh)
	@bash tests/sysdeps.sh

setup-ray: $(VENV)/.stamp-ray ## add the optional Ray backend (--backend ray; the extra `ray` of pyproject.toml, pinned there) to .venv
$(VENV)/.stamp-ray: $(VENV)/.stamp
	$(VENV)/bin/pip install -q --disable-pip-version-check --no-build-isolation -c requirements.txt -e '.[ray]'
	@touch $@

# ------------------------------------------------------------------ the main line
DEMO_BUILD := $(BUILD)/demo
DEMO_SETTINGS = PRESET=demo TRAIN_DIR=$(DEMO_BUILD)/model N=$(or $(DEMO_N),6000) EPISODES=$(or $(DEMO_EPISODES),60) \
  EVAL_N=$(or $(DEMO_EVAL_N),30) PARITY_N=20000 SUCCESS_GATE=report
$(DEMO_BUILD)/settings.mk: FORCE
	@mkdir -p $(@D) && printf '%s\n' '# written by make demo: the defaults of make BUILD=$(DEMO_BUILD) (an explicit VAR= wins)' \
	  $(foreach v,$(DEMO_SETTINGS),'$(subst =, ?= ,$(v))') > $@
FORCE:
demo: setup $(DEMO_BUILD)/settings.mk ## the main line at demo size in build/demo/: data -> train -> ONNX -> firmware -> parity -> paths + closed-loop table (minutes); its settings -> build/demo/settings.mk (make BUILD=build/demo <target> reuses them)
	$(MAKE) --no-print-directory BUILD=$(DEMO_BUILD) $(DEMO_SETTINGS) export-all test-parity eval
	@echo "demo: dataset $(DEMO_BUILD)/data/expert.csv, model $(DEMO_BUILD)/model/policy.onnx, firmware $(DEMO_BUILD)/firmware/,"
	@echo "      parity $(DEMO_BUILD)/parity.json, paths $(DEMO_BUILD)/eval/paths.png, success $(DEMO_BUILD)/eval/success.png"

test: setup-ray sysdeps ## the test suite without the slow-marked tests (490-650 s on two cores in the fresh-clone CI of an AVX-512 EPYC, 836 s on a slower AVX2-only EPYC; make test-slow runs those too); installs what it needs first
	$(PY) -m pytest -q -n 2

test-slow: setup-ray sysdeps ## the long tests too (marker `slow`)
	$(PY) -m pytest -q -n 2 -m ''

data: $(DATA)     ## expert dataset -> build/data/expert.csv (+ .json); N=, SEED= override; the sensor layout: BEAMS= FOV= (default 17, 180) LAYOUT_ARGS= (--d-max PX --no-phi --goal-dist --goal-dist-max PX)
ifeq ($(DATA),$(BUILD)/data/expert.csv)
$(DATA): $(call args,data,$(N) $(SEED)$(if $(LAYOUT_FLAGS), $(LAYOUT_FLAGS))) | setup
	$(PY) -m training.collect --n $(N) --seed $(SEED) --out $(DATA) --workers 2 $(LAYOUT_FLAGS)
endif

# the resolved recipe (the preset as the code defines it + TRAIN_ARGS): rewritten only when it changes, dated like the
# model when the model's metrics.json records it, so a preset changed in the code retrains and an unchanged one does not
TRAIN_RECIPE = $(BUILD)/.args/recipe-$(PRESET)
$(TRAIN_RECIPE): FORCE | setup
	@mkdir -p $(@D) && $(PY) -m training.train --preset $(PRESET) --out-dir $(TRAIN_DIR) $(TRAIN_ARGS) --recipe-stamp $@
train: $(TRAIN_DIR)/policy.onnx ## train the shipped policy (short memory + DAgger + shield, phi toward the route subgoal) -> build/model/ policy.pt, policy.onnx, visited.csv, metrics.json; PRESET=paper: the paper's Algorithm 1 -> build/model-paper/; TRAIN_ARGS= more options of python -m training.train
$(TRAIN_DIR)/policy.pt $(TRAIN_DIR)/policy.onnx $(TRAIN_DIR)/visited.csv &: $(DATA) $(call args,train-$(PRESET),$(strip $(PRESET) $(SEED) $(DATA) $(TRAIN_ARGS))) $(TRAIN_RECIPE) | setup
	$(PY) -m training.train --preset $(PRESET) --data $(DATA) --seed $(SEED) --out-dir $(TRAIN_DIR) $(TRAIN_ARGS)

# firmware generator (export/ -> firmware_c/): ONNX -> bit-exact fixed-point C; see export/README.md
export: $(foreach d,$(EXPORT_DTYPES),$(call fw_lib,$(d))) ## ONNX -> build/firmware/<DTYPE> (a symlink to one complete set, switched atomically): header, json, libpolicy.so, policy_eval, drop-in library (CMakeLists.txt, library.json, library.properties, src/, examples/), int8: policy_qdq.onnx, manifest; MODEL= (float, or QDQ from onnxruntime's quantize_static: int8 only) DTYPE=int8|int16|float32|all ROUNDING= SCAN_SECTOR=min|nearest CALIB= (default: dataset + the model's visited.csv) QDQ_ACT=separate|fused
.PHONY: export-all
export-all: $(foreach d,$(DTYPES),$(call fw_lib,$(d)))
$(FW)/%/libpolicy.so: $(call esc,$(MODEL)) $(CALIB_FILES) $(C_INPUTS) $(call args,export,$(strip $(MODEL) $(ROUNDING) $(CALIB) $(SCAN_SECTOR) $(QDQ_ACT))) | setup
	$(PY) -m export --model '$(MODEL)' --dtype $* --rounding $(ROUNDING) --calib '$(CALIB)' --build '$(BUILD)' --cc "$(CC)" --scan-sector $(SCAN_SECTOR) \
	  $(if $(QDQ_ACT),--qdq-act $(QDQ_ACT))

# QDQ ONNX both ways (export/README.md "QDQ models"; host_sim/qdq_check.py): the C vs onnxruntime
QDQ_DIR  = $(BUILD)/qdq
.PHONY: qdq-check
qdq-check: setup $(call esc,$(MODEL)) $(call fw_lib,int8) ## C vs onnxruntime, PARITY_N= vectors (100000): QDQ out (build/firmware/int8/policy_qdq.onnx) and QDQ in (MODEL quantized by onnxruntime's quantize_static -> build/qdq/, QDQ_ARGS= e.g. --per-channel --activation uint8)
	$(PY) -m host_sim.qdq_check --fw-dir $(FW)/int8 --n $(or $(PARITY_N),100000) --data '$(DATA)' --json $(QDQ_DIR)/out.json
	$(PY) -m host_sim.qdq_check --make-qdq '$(MODEL)' --out $(QDQ_DIR)/policy_q.onnx --calib '$(CALIB)' $(QDQ_ARGS)
	$(PY) -m export --model $(QDQ_DIR)/policy_q.onnx --dtype int8 --rounding $(ROUNDING) --out-dir $(QDQ_DIR)/int8 --cc "$(CC)" \
	  --scan-sector $(SCAN_SECTOR) $(if $(QDQ_ACT),--qdq-act $(QDQ_ACT))
	$(PY) -m host_sim.qdq_check --fw-dir $(QDQ_DIR)/int8 --model $(QDQ_DIR)/policy_q.onnx --n $(or $(PARITY_N),100000) \
	  --data '$(DATA)' --json $(QDQ_DIR)/in.json

.PHONY: generic-check
generic-check: setup ## three generic MLPs (6->2 numpy-trained, scikit-learn 40->5, the ONNX test data's Gemm 10->8) -> build/generic/: int8/int16/float32 sets, C vs emulator, C vs onnxruntime, footprint (PARITY_N= vectors, 20000)
	$(PY) -m host_sim.generic_check --out $(BUILD)/generic --n $(or $(PARITY_N),20000)

# parity (host_sim/parity.py): the host simulator proves the C decides what torch decides
test-parity: setup $(call esc,$(MODEL)) $(foreach d,$(EXPORT_DTYPES),$(call fw_lib,$(d))) ## parity tiers C vs emulator/torch/onnxruntime + closed loop through the firmware's step entry -> build/parity.json; MODEL= DTYPE= PARITY_N= (vectors, 100000) EPISODES= SEED= SUCCESS_GATE=fail|report
	$(PY) -m host_sim.parity --model '$(MODEL)' --dtype $(DTYPE) --build '$(BUILD)' --seed $(SEED) --data '$(DATA)' --calib '$(CALIB)' \
	  --n $(or $(PARITY_N),100000) --episodes $(EPISODES) --success-gate $(or $(SUCCESS_GATE),fail)

# evaluation suite (host_sim/evaluate.py): EVAL_N= maps (open/cluttered/traps), MAPS= glob or folder of map JSON, POLICIES=
eval: setup $(call esc,$(MODEL)) $(call fw_lib,int8) ## the shipped policy as int8 C (with and without the shield; argmax, with the stall escape, sampled), expert, APF, DWA on EVAL_N=300 seeded maps (+MAPS=, FAMILIES=all|maze,... FAMILY_N=100, POLICIES= e.g. torch+shield, GOAL_INPUT=goal|route, default: the model's) -> build/eval/
	$(PY) -m host_sim.evaluate --n $(EVAL_N) --seed $(SEED) --model '$(MODEL:.onnx=.pt)' --onnx '$(MODEL)' --firmware '$(FW)' \
	  --out-dir $(BUILD)/eval $(if $(MAPS),--maps '$(MAPS)') $(if $(POLICIES),--policies $(POLICIES)) \
	  $(if $(FAMILIES),--families $(FAMILIES) --family-n $(or $(FAMILY_N),100)) $(if $(GOAL_INPUT),--goal-input $(GOAL_INPUT))

# leave-one-family-out (host_sim/generalize.py): one training per held-out map family; long (see host_sim/README.md)
eval-generalize: setup $(DATA) ## train without each map family, evaluate on it (GEN_FAMILIES=all GEN_N=100 maps, GEN_WORKERS=2, GEN_GOAL_INPUT=goal|route, default the training's: another re-evaluates the trained folds; GEN_ARGS= more options, e.g. --train-arg=--goal-input --train-arg=goal) -> build/generalize/ table + pictures (long: one training per family)
	$(PY) -m host_sim.generalize --families $(or $(GEN_FAMILIES),all) --n $(or $(GEN_N),100) --seed $(SEED) \
	  --preset $(PRESET) --data $(DATA) --workers $(or $(GEN_WORKERS),2) --out-dir $(BUILD)/generalize \
	  $(if $(GEN_GOAL_INPUT),--goal-input $(GEN_GOAL_INPUT)) $(GEN_ARGS)

results: setup    ## RESULTS.md from build/*.json, stamped with the machine, the commit and the model hashes
	$(PY) -m host_sim.results --build $(BUILD) --out RESULTS.md

# ------------------------------------------------------------------ firmware on the host and on Cortex-M
# $(call tool_defs,SET): a host tool built from the export set SET checks SET's manifest and that SET's header is
# the one compiled in, at start-up (firmware_c/policy_manifest.h)
tool_defs = -DPOLICY_SET_DIR="\"$$(realpath -s "$(1)")\"" -DPOLICY_HEADER_SHA256="\"$$(sha256sum < "$(1)/policy_weights.h" | cut -c1-64)\""
# the host tools are files in the repository root (./policy_eval, ./policy_bench), rebuilt for another DTYPE
policy_eval: $(call fw_lib,$(firstword $(EXPORT_DTYPES))) firmware_c/policy_eval.c $(call args,policy_eval,$(FW_DIR)) ## ./policy_eval for DTYPE: CSV rows (d1..d17,phi) on stdin -> action,raw outputs per row
	$(CC) $(POLICY_CFLAGS) $(call tool_defs,$(FW_DIR)) -I$(FW_DIR) -Ifirmware_c -o $@ $(POLICY_SRCS) firmware_c/policy_eval.c -lm

policy_bench: $(foreach d,$(DTYPES),$(call fw_lib,$(d))) firmware_c/policy_bench.c $(call args,policy_bench,$(FW_DIR)) ## ./policy_bench for DTYPE (+ build/bench/policy_bench_<dtype>[_fast] per dtype): ns per decision + checksum (--help, --json)
	$(CC) $(POLICY_CFLAGS) $(call tool_defs,$(FW_DIR)) -I$(FW_DIR) -Ifirmware_c -o $@ $(POLICY_SRCS) firmware_c/policy_bench.c -lm
	@mkdir -p $(BUILD)/bench
	@for d in $(DTYPES); do \
	  echo "$(CC) ... -I$(FW)/$$d -> $(BUILD)/bench/policy_bench_$$d, policy_bench_$${d}_fast, fast_$$d/libpolicy.so"; \
	  $(CC) $(POLICY_CFLAGS) $(call tool_defs,$(FW)/$$d) -I$(FW)/$$d -Ifirmware_c -o $(BUILD)/bench/policy_bench_$$d $(POLICY_SRCS) firmware_c/policy_bench.c -lm || exit 1; \
	  $(CC) $(POLICY_CFLAGS) $(BENCH_FAST_CFLAGS) $(call tool_defs,$(FW)/$$d) -I$(FW)/$$d -Ifirmware_c -o $(BUILD)/bench/policy_bench_$${d}_fast $(POLICY_SRCS) firmware_c/policy_bench.c -lm || exit 1; \
	  mkdir -p $(BUILD)/bench/fast_$$d && cp $(FW)/$$d/policy_weights.h $(FW)/$$d/policy_model.json $(BUILD)/bench/fast_$$d/ && \
	  $(CC) $(POLICY_CFLAGS) $(BENCH_FAST_CFLAGS) -fPIC -shared -I$(BUILD)/bench/fast_$$d -Ifirmware_c -o $(BUILD)/bench/fast_$$d/libpolicy.so $(POLICY_SRCS) -lm && \
	  (cd $(BUILD)/bench/fast_$$d && sha256sum policy_weights.h policy_model.json libpolicy.so > policy_manifest.sha256) || exit 1; done

# performance (host_sim/bench.py): the same fixed-seed inputs through torch, onnxruntime, the emulator, the C
bench: policy_bench ## torch/onnxruntime/emulator/C (ctypes + native) ns per decision + agreement -> build/bench.json; N= SEED=
	$(PY) -m host_sim.bench --build '$(BUILD)' --model '$(MODEL)' --seed $(SEED) --n $(if $(filter command line environment,$(origin N)),$(N),10000) --out $(BUILD)/bench.json

# Cortex-M under qemu (host_sim/target.py, firmware_c/target/): needs arm-none-eabi-gcc + qemu-system-arm (.ci/run installs them)
target: setup sysdeps $(call esc,$(MODEL)) $(foreach d,$(DTYPES),$(call fw_lib,$(d))) ## Cortex-M4F/M3/M0 images under qemu (decide; step + shielded step of the shipped memory model): bit-exact vs host C, footprint, instructions -> build/target/; then the scan adapter through the int8 set's CMake library (cortex-m4.cmake) on the M4F vs its twin -> build/target/scan/
	$(PY) -m host_sim.target --seed $(SEED) --firmware $(FW) --out $(BUILD)/target --memory-model $(or $(MEMORY_MODEL),auto) --memory-calib $(DATA)
	$(PY) -m host_sim.scan_target --set $(FW)/int8 --seed $(SEED) --out $(BUILD)/target/scan

# reproducibility across CPUs (tests/repro_check.py, training/determinism.py): forced code paths, same bytes
.PHONY: repro-check
repro-check: setup ## same SEED, same bytes under forced CPU code paths (REPRO_SETTINGS=native,avx2,default,avx2cpu): make data, train, train PRESET=paper, export per setting -> build/repro/ (REPRO_ARGS=--demo: demo sizes)
	$(PY) tests/repro_check.py --root $(BUILD)/repro --seed $(SEED) --settings $(or $(REPRO_SETTINGS),native,avx2,default,avx2cpu) $(REPRO_ARGS)

bench-sim: setup  ## simulator throughput: labeled samples/s and sensed robot-steps/s
	$(PY) -m host_sim.bench_sim --seed $(SEED) --json $(BUILD)/bench_sim.json

expert-eval: setup ## expert closed-loop success/collision rates on 300 random maps (SEED= override)
	$(PY) -m world.expert --episodes 300 --seed $(SEED) --workers 2

# ------------------------------------------------------------------ studies of the data and the model
SUPERVISED = $(if $(filter paper bc,$(PRESET)),$(PRESET),paper)
ceiling: setup  ## how learnable are the labels from local inputs: k-NN/duplicates/trees/big MLP -> ceiling.json of a supervised preset (PRESET=paper|bc; default paper)
	$(MAKE) --no-print-directory train PRESET=$(SUPERVISED)
	$(PY) -m training.ceiling --data $(DATA) --split $(BUILD)/model-$(SUPERVISED)/split.json --seed $(SEED) --out $(BUILD)/model-$(SUPERVISED)/ceiling.json

tsne: setup $(DATA) ## Figure 7: t-SNE of the dataset coloured by label -> build/model/tsne.png
	$(PY) -m training.tsne --data $(DATA) --seed $(SEED) --out $(TRAIN_DIR)/tsne.png

sweep: setup $(DATA) ## Figure 5: widths/depths and learning rates under PRESET=paper (EPOCHS=300) -> build/sweep/
	$(PY) -m training.sweep --data $(DATA) --preset $(SUPERVISED) --epochs $(or $(EPOCHS),300) --seed $(SEED) --out-dir $(BUILD)/sweep

label: setup      ## label scenes by hand (Figure 4: arrow keys) -> appends to build/data/human.csv (+ .json); SEED=
	$(PY) -m training.label --out $(BUILD)/data/human.csv --seed $(SEED)

# ------------------------------------------------------------------ reliability (firmware_c/fuzz/README.md)
FUZZ_SECONDS ?= 60
FUZZ_DTYPES  ?= int8 int16 float32
FUZZ_LIBS     = $(foreach d,$(FUZZ_DTYPES),$(call fw_lib,$(d)))

fuzz: setup sysdeps $(FUZZ_LIBS) ## libFuzzer+ASan+UBSan on the C API, FUZZ_SECONDS= per dtype (needs clang)
	$(PY) -m host_sim.fuzz.run_fuzz --seconds $(FUZZ_SECONDS) --dtypes "$(FUZZ_DTYPES)" --fw-dir $(FW) --out $(BUILD)/fuzz

asan: setup sysdeps $(FUZZ_LIBS) ## C vs emulator (tier 1) on edge/hostile/random vectors under ASan+UBSan per dtype: OK / NOT OK, max diff
	$(PY) -m host_sim.fuzz.asan_check --dtypes "$(FUZZ_DTYPES)" --fw-dir $(FW) --out $(BUILD)/asan --cc "$(if $(shell command -v clang),clang,$(CC))"

cppcheck: setup sysdeps $(FUZZ_LIBS) ## cppcheck firmware_c/*.c with each generated header; accepted findings listed in firmware_c/fuzz/README.md
	$(PY) -m host_sim.fuzz.static_check --dtypes "$(FUZZ_DTYPES)" --fw-dir $(FW)

clean:            ## remove build/ (keeps .venv)
	rm -rf $(BUILD) policy_bench policy_eval
