# Every target creates or reuses the local virtual environment by itself.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: bench demo test clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# the CPU build of torch first: left to itself pip may pull a multi-GB CUDA build
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[test]"
	touch $(STAMP)

bench: $(STAMP)
	$(VENV)/bin/crowdsim-bench --stride 3

demo: $(STAMP)
	$(VENV)/bin/crowdsim-sim --scenario hall --seconds 30 --rerun demo.rrd

test: $(STAMP)
	$(PY) -m pytest -n 2 -q

clean:
	rm -rf $(VENV) build *.egg-info
