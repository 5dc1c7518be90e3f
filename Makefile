# Every target creates or reuses the local virtual environment by itself.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# torch's CPU build comes from PyTorch's own index where that is reachable (PyPI's Linux torch is the multi-GB
# CUDA build); elsewhere it falls back to pip's default index. Override: make TORCH_INDEX=<url>, or TORCH_INDEX=
# (empty) to go straight to the default index.
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
TORCH_SPEC  ?= torch==2.13.0

.PHONY: bench demo test models clean

$(STAMP): pyproject.toml tests/plugin_pkg/pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# the CPU build of torch first: left to itself pip may pull a multi-GB CUDA build
	$(PY) tools/install_torch.py --python $(PY) --index "$(TORCH_INDEX)" --spec "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[test]"
	# the tests' detector plug-in, registered by entry point as a user's package would be
	$(PY) -m pip install -q -e tests/plugin_pkg
	touch $(STAMP)

bench: $(STAMP)
	$(VENV)/bin/crowdsim-bench --stride 3

demo: $(STAMP)
	$(VENV)/bin/crowdsim-sim --scenario hall --seconds 30 --rerun demo.rrd

test: $(STAMP)
	$(PY) -m pytest -n 2 -q

# Retrain the shipped models: the README's exact recipe (data, DROW3, then DROW (T=5) and DR-SPAAM from
# DROW3's weights, half-precision export into detector/weights/). Every step resumes, so an interrupted run is
# continued by running it again. The step limits are this 2-core CPU's budget; on a GPU drop them:
#   make models DEVICE=cuda EPOCHS=40 DROW3_STEPS= DROW5_STEPS=
DATA        ?= data/train
RUNS        ?= runs
DEVICE      ?= cpu
EPOCHS      ?= 1
DROW3_STEPS ?= --max-steps 700
DROW5_STEPS ?= --max-steps 400
SPAAM_STEPS ?=
GEN_ARGS    ?= --recordings 30 --scans 400
TRAIN       := $(VENV)/bin/crowdsim-train $(DATA) --device $(DEVICE) --epochs $(EPOCHS) --batch-size 8 \
               --crop-points 48 --checkpoint-every 50 --resume --seed 0

models: $(STAMP)
	$(VENV)/bin/crowdsim-generate $(DATA) $(GEN_ARGS) --scenarios hall,corridor,crossing,doorway,aisle \
	    --split 0.9,0.1,0.0 --annotate all --robot mixed --seed 1 --workers 1
	# results depend on the thread count: these are the ones the shipped models were trained with
	OMP_NUM_THREADS=1 $(TRAIN) --model DROW3 --out $(RUNS)/drow3.pt --val-max-samples 300 $(DROW3_STEPS)
	# the temporal models start from DROW3's weights (DR-SPAAM: its gate fresh)
	OMP_NUM_THREADS=2 $(TRAIN) --model DROW --num-scans 5 --out $(RUNS)/drow5.pt \
	    --init-from $(RUNS)/drow3.pt --lr-start 3e-4 --lr-end 1e-6 --val-max-samples 0 $(DROW5_STEPS)
	OMP_NUM_THREADS=2 $(TRAIN) --model DR-SPAAM --num-scans 5 --window-size 17 --out $(RUNS)/dr_spaam.pt \
	    --init-from $(RUNS)/drow3.pt --lr-start 3e-4 --lr-end 1e-6 --val-max-samples 300 $(SPAAM_STEPS)
	$(PY) -m detector.checkpoint export $(RUNS)/drow3.pt detector/weights/drow3_crowdsim.pt
	$(PY) -m detector.checkpoint export $(RUNS)/drow5.pt detector/weights/drow5_crowdsim.pt
	$(PY) -m detector.checkpoint export $(RUNS)/dr_spaam.pt detector/weights/dr_spaam_crowdsim.pt

clean:
	rm -rf $(VENV) build *.egg-info
