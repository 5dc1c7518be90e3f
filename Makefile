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

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# the CPU build of torch first: left to itself pip may pull a multi-GB CUDA build
	$(PY) tools/install_torch.py --python $(PY) --index "$(TORCH_INDEX)" --spec "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[test]"
	# (the tests' detector plug-ins are not installed: pytest finds them on its pythonpath, tests/plugin_pkg)
	$(PY) -m pip uninstall -q -y crowdsim-test-plugin 2>/dev/null || true
	touch $(STAMP)

bench: $(STAMP)
	$(VENV)/bin/crowdsim-bench --stride 3

demo: $(STAMP)
	$(VENV)/bin/crowdsim-sim --scenario hall --seconds 30 --rerun demo.rrd

test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadgroup -q

# Retrain the shipped models: the README's exact recipe. Data: 100 DROW-like recordings (crowdsim-generate's
# defaults) with every scan annotated, 80 to train on, 20 to validate on. Five runs with the same data,
# warm start, seed, steps and snapshot rule: DR-SPAAM, its two ablations (DR-AM; the gate frozen at its
# initialisation), DROW3 and DROW (T=5), each from DROW3's weights of crowdsim 0.2 (drow3_warm_start.pt,
# 700 steps on the crowd presets), blocks 1-2 frozen, sequence training for the single-scan networks. The
# snapshot with the best validation AP0.5 (every annotated person counted, as the shipped runs were
# selected; --val-min-beams 3 would apply the bench's don't-care rule) is exported (half precision) into
# detector/weights/. All five run at once (the results depend on the thread count, and across CPUs on
# their float kernels): one thread each, and two for DROW (T=5), whose steps see five scans' cutouts and
# cost about four times the others'; the two cores are shared by all, where two lanes of three and two
# runs would leave one core idle. DR-SPAAM and its two ablations alone, at once, took 68 min; all five at
# once about 2.35 h with the venv and the data (timed in pieces, docs/models.md). Each run appends to
# $(RUNS)/NAME.log (a resumed run keeps its earlier lines) and resumes: an interrupted `make models`
# continues where it stopped. On a GPU, benchmarks/train_published.py runs the published recipe instead.
DATA        ?= data/train
RUNS        ?= runs
DEVICE      ?= cpu
STEPS       ?= 60
GEN_ARGS    ?= --recordings 100 --scans 100 --split 0.8,0.2,0 --annotate all --seed 11 --workers 1
TRAIN_ARGS  := $(VENV)/bin/crowdsim-train $(DATA) --device $(DEVICE) \
               --init-from detector/weights/drow3_warm_start.pt --crop-points 224 --freeze-blocks 2 \
               --steps $(STEPS) --lr-start 3e-4 --lr-end 1e-5 --lr-hold 0.5 --val-every 30 --val-scans 30 \
               --val-burn-in 10 --val-min-beams 0 --checkpoint-every 10 --resume --seed 0 --no-progress
TRAIN       := OMP_NUM_THREADS=1 $(TRAIN_ARGS)
SEQ         := --sequence 8 --burn-in 2 --batch-size 4
SPAAM       := $(SEQ) --model DR-SPAAM --window-size 11 --gate-lr-scale 5
EXPORT      := $(PY) -m detector.runtime.export

models: $(STAMP)
	$(VENV)/bin/crowdsim-generate $(DATA) $(GEN_ARGS)
	mkdir -p $(RUNS)
	@echo "make models: five runs at once; follow them with: tail -f $(RUNS)/*.log"
	$(TRAIN) $(SPAAM) --out $(RUNS)/dr_spaam.pt >> $(RUNS)/dr_spaam.log 2>&1 & p1=$$!; \
	$(TRAIN) $(SPAAM) --freeze-gate --out $(RUNS)/frozen_gate.pt >> $(RUNS)/frozen_gate.log 2>&1 & p2=$$!; \
	$(TRAIN) $(SEQ) --model DR-AM --gate-lr-scale 5 --out $(RUNS)/dr_am.pt >> $(RUNS)/dr_am.log 2>&1 & p3=$$!; \
	$(TRAIN) $(SEQ) --model DROW3 --out $(RUNS)/drow3.pt >> $(RUNS)/drow3.log 2>&1 & p4=$$!; \
	OMP_NUM_THREADS=2 $(TRAIN_ARGS) --model DROW --num-scans 5 --batch-size 24 --out $(RUNS)/drow5.pt >> $(RUNS)/drow5.log 2>&1 & p5=$$!; \
	rc=0; for p in $$p1 $$p2 $$p3 $$p4 $$p5; do wait $$p || rc=1; done; \
	if [ $$rc != 0 ]; then tail -n 3 $(RUNS)/*.log; echo "make models: a run failed (its log above)"; exit 1; fi
	$(EXPORT) $(RUNS)/dr_spaam.best.pt detector/weights/dr_spaam_crowdsim.pt
	$(EXPORT) $(RUNS)/dr_am.best.pt detector/weights/dr_am_crowdsim.pt
	$(EXPORT) $(RUNS)/frozen_gate.best.pt detector/weights/dr_spaam_frozen_gate_crowdsim.pt
	$(EXPORT) $(RUNS)/drow3.best.pt detector/weights/drow3_crowdsim.pt
	$(EXPORT) $(RUNS)/drow5.best.pt detector/weights/drow5_crowdsim.pt

clean:
	rm -rf $(VENV) build *.egg-info
