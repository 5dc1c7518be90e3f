# Every target creates or reuses the local virtual environment by itself.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# torch's CPU build comes from PyTorch's own index where that is reachable (PyPI's Linux torch is the multi-GB
# CUDA build); elsewhere it falls back to pip's default index. Override: make TORCH_INDEX=<url>, or TORCH_INDEX=
# (empty) to go straight to the default index.
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
TORCH_SPEC  ?= torch==2.13.0

.PHONY: bench demo test models ablations chunk-strides clean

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

# Retrain the shipped models (issue 24's recipe; docs/models.md keeps the record of every run). Data: 100 DROW-like
# recordings (crowdsim-generate's defaults) with every scan annotated, 80 to train on, 20 to validate on. Each run
# starts from DROW3's weights of crowdsim 0.2 (drow3_warm_start.pt; DROW (T=5) through the function-preserving
# warm start of detector.train.warmstart, which crowdsim-train applies by itself), blocks 1-2 frozen, and takes
# STEPS steps of 24 supervised scans (600: 14,400, ten times the 1,440 of the models before) made cheap by
# sampled cutouts: per scan every positive, every negative within 5 beams of one and 32 other negatives, the loss
# reweighted to the whole scan's expectation (detector.train.sampling):
#   * DR-SPAAM (window 11): chunks of 8 consecutive scans streamed as at inference (the template carried, the
#     loss on the last 6), crops of 224 cutouts, blocks 3-4 and the heads on the kept cutouts only;
#   * DROW3 and DROW (T=5): whole scans, the kept cutouts only through the network.
# Validation every 200 steps (and at step 0) on scans 10-29 of the 20 validation recordings, streamed as the
# bench streams them, at strides 1 and 3; persons hit by fewer than 3 beams don't-care (the bench's rule); the
# best stride-1 AP0.5 is exported (half precision) into detector/weights/. No run trains at a stride. The runs
# go at once, one thread each (results depend on the thread count, and across CPUs on their float kernels).
# Each appends to $(RUNS)/NAME.log and resumes: an interrupted `make models` continues where it stopped.
# `make ablations`: DR-SPAAM's two ablations (DR-AM; the gate frozen at its initialisation), the same recipe.
# `make chunk-strides`: a recipe change, marked as such (its own file and name; not a shipped reference row):
# DR-SPAAM with each chunk's 8 scans 1, 2 or 3 scans apart (drawn per chunk), so that its template learns scans
# as a slower scanner delivers them; the rest of the recipe is make models' (docs/models.md compares the two).
# `make -j3 ablations chunk-strides` runs all three at once.
# On a GPU, benchmarks/train_published.py runs the published recipe instead.
DATA        ?= data/train
RUNS        ?= runs
DEVICE      ?= cpu
STEPS       ?= 600
VAL_EVERY   ?= 200
GEN_ARGS    ?= --recordings 100 --scans 100 --split 0.8,0.2,0 --annotate all --seed 11 --workers 1
TRAIN       := OMP_NUM_THREADS=1 $(VENV)/bin/crowdsim-train $(DATA) --device $(DEVICE) \
               --init-from detector/weights/drow3_warm_start.pt --freeze-blocks 2 --batch-size 24 \
               --sample-negatives 32 --steps $(STEPS) --lr-start 3e-4 --lr-end 1e-5 --lr-hold 0.5 \
               --val-every $(VAL_EVERY) --val-scans 30 --val-burn-in 10 --val-min-beams 3 --val-strides 1,3 \
               --checkpoint-every 50 --resume --seed 0 --no-progress
SPAAM       := --sequence 8 --burn-in 2 --batch-size 4 --crop-points 224 --gate-lr-scale 5
EXPORT      := $(PY) -m detector.runtime.export
FAILED      := (tail -n 3 $(RUNS)/*.log; echo "make: a run failed (its log above)"; exit 1)

$(DATA)/manifest.json: | $(STAMP)
	$(VENV)/bin/crowdsim-generate $(DATA) $(GEN_ARGS)

models: $(STAMP) $(DATA)/manifest.json
	mkdir -p $(RUNS)
	@echo "make models: three runs at once; follow them with: tail -f $(RUNS)/*.log"
	$(TRAIN) $(SPAAM) --model DR-SPAAM --window-size 11 --out $(RUNS)/dr_spaam.pt >> $(RUNS)/dr_spaam.log 2>&1 & p1=$$!; \
	$(TRAIN) --model DROW3 --crop-points 0 --out $(RUNS)/drow3.pt >> $(RUNS)/drow3.log 2>&1 & p2=$$!; \
	$(TRAIN) --model DROW --num-scans 5 --crop-points 0 --out $(RUNS)/drow5.pt >> $(RUNS)/drow5.log 2>&1 & p3=$$!; \
	rc=0; for p in $$p1 $$p2 $$p3; do wait $$p || rc=1; done; [ $$rc = 0 ] || $(FAILED)
	$(EXPORT) $(RUNS)/dr_spaam.best.pt detector/weights/dr_spaam_crowdsim.pt
	$(EXPORT) $(RUNS)/drow3.best.pt detector/weights/drow3_crowdsim.pt
	$(EXPORT) $(RUNS)/drow5.best.pt detector/weights/drow5_crowdsim.pt

ablations: $(STAMP) $(DATA)/manifest.json
	mkdir -p $(RUNS)
	$(TRAIN) $(SPAAM) --model DR-SPAAM --window-size 11 --freeze-gate --out $(RUNS)/frozen_gate.pt >> $(RUNS)/frozen_gate.log 2>&1 & p1=$$!; \
	$(TRAIN) $(SPAAM) --model DR-AM --out $(RUNS)/dr_am.pt >> $(RUNS)/dr_am.log 2>&1 & p2=$$!; \
	rc=0; for p in $$p1 $$p2; do wait $$p || rc=1; done; [ $$rc = 0 ] || $(FAILED)
	$(EXPORT) $(RUNS)/frozen_gate.best.pt detector/weights/dr_spaam_frozen_gate_crowdsim.pt
	$(EXPORT) $(RUNS)/dr_am.best.pt detector/weights/dr_am_crowdsim.pt

chunk-strides: $(STAMP) $(DATA)/manifest.json
	mkdir -p $(RUNS)
	$(TRAIN) $(SPAAM) --model DR-SPAAM --window-size 11 --chunk-strides 1,2,3 --out $(RUNS)/chunk_strides.pt \
	  >> $(RUNS)/chunk_strides.log 2>&1 || $(FAILED)
	$(EXPORT) $(RUNS)/chunk_strides.best.pt detector/weights/dr_spaam_chunk_strides_crowdsim.pt

clean:
	rm -rf $(VENV) build *.egg-info
