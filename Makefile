# Two entry points for a new user; each creates the virtual environment on first use.
#   make reproduce   the paper's train-station result (nominal controller), fixed vs adaptive, Examples 1-2
#   make test        the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
RESULTS ?= results

.PHONY: reproduce test bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU build of torch first: a plain `torch` requirement would pull a CUDA build of several GB.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $@

reproduce: $(VENV)/.installed
	$(PY) agents/evaluate.py --config configs/train_station.yaml --controller nominal --mode adaptive --out $(RESULTS)/train_station_adaptive --overwrite --no-progress
	$(PY) agents/evaluate.py --config configs/train_station.yaml --controller nominal --mode fixed --out $(RESULTS)/train_station_fixed --overwrite --no-progress
	$(PY) agents/evaluate.py --config configs/example1.yaml --controller nominal --mode adaptive --out $(RESULTS)/example1_adaptive --overwrite --no-progress
	$(PY) agents/evaluate.py --config configs/example1.yaml --controller nominal --mode fixed --out $(RESULTS)/example1_fixed --overwrite --no-progress
	$(PY) agents/evaluate.py --config configs/example2.yaml --controller nominal --mode adaptive --out $(RESULTS)/example2_adaptive --overwrite --no-progress
	$(PY) agents/evaluate.py --config configs/example2.yaml --controller nominal --mode fixed --out $(RESULTS)/example2_fixed --overwrite --no-progress
	@echo
	$(PY) agents/evaluate.py --compare $(RESULTS)/train_station_adaptive/summary.json $(RESULTS)/train_station_fixed/summary.json $(RESULTS)/example1_adaptive/summary.json $(RESULTS)/example1_fixed/summary.json $(RESULTS)/example2_adaptive/summary.json $(RESULTS)/example2_fixed/summary.json

test: $(VENV)/.installed
	$(PY) -m pytest -q

bench: $(VENV)/.installed
	$(PY) benchmarks/bench_shield.py

clean:
	rm -rf $(VENV) $(RESULTS)
