# Two entry points for a new user; each creates the virtual environment on first use.
#   make reproduce   the paper's train-station result (nominal controller), fixed vs adaptive, Examples 1-2
#   make test        the test suite
# and, for the RL, reliability and speed sections of the README: make rl-table, make soak, make bench,
# make bench-vector
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
RESULTS ?= results

.PHONY: reproduce test bench bench-vector gpu-wheels rl-table soak clean

$(VENV)/.installed: pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU build of torch first: a plain `torch` requirement would pull a CUDA build of several GB.
	$(PY) -m pip install --quiet torch==2.13.0
	# The ray extra too: CI runs the Ray backend's tests (tests/test_ray_backend.py, a local cluster).
	$(PY) -m pip install --quiet -e ".[dev,ray]"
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

# the suite over one worker process per core; a module's tests stay on one worker (its fixtures once)
test: $(VENV)/.installed
	$(PY) -m pytest -q -n auto --dist loadscope

bench: $(VENV)/.installed
	$(PY) benchmarks/bench_shield.py

bench-vector: $(VENV)/.installed
	$(PY) benchmarks/bench_vector.py --workload nominal
	$(PY) benchmarks/bench_vector.py --workload random --ppo-steps 20480

# The wheels that benchmarks/gpu_check.sh installs on an offline GPU image (CPython 3.12, x86-64 Linux,
# torch, numpy, scipy, numba and pytest there): this project's other dependencies, at the versions tested here.
GPU_WHEELS := gymnasium==1.4.0 farama-notifications==0.0.6 osqp==1.1.3 stable-baselines3==2.9.2 pydantic==2.14.4 \
	pydantic-core==2.50.5 annotated-types==0.8.0 typing-inspection==0.4.5 array-api-compat==1.16.0 quadprog==0.1.14
gpu-wheels: $(VENV)/.installed
	$(PY) -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
		--platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
		-d .whl $(GPU_WHEELS)

# The README's RL table: 200 held-out episodes per row on the randomised station (about 10 min on 2 cores).
EVAL := $(PY) agents/evaluate.py --config configs/train_station_random.yaml --episodes 200 --seed-start 100000 --overwrite --no-progress
rl-table: $(VENV)/.installed
	$(EVAL) --controller nominal --mode adaptive --out $(RESULTS)/rl_nominal_adaptive
	$(EVAL) --controller nominal --mode fixed --out $(RESULTS)/rl_nominal_fixed
	$(EVAL) --controller ppo --model models/ppo_train_station.zip --out $(RESULTS)/rl_ppo_shield
	$(EVAL) --controller ppo --model models/ppo_train_station.zip --no-shield --out $(RESULTS)/rl_ppo_noshield
	$(EVAL) --controller random --out $(RESULTS)/rl_random
	$(PY) agents/evaluate.py --compare $(RESULTS)/rl_nominal_adaptive/summary.json $(RESULTS)/rl_nominal_fixed/summary.json $(RESULTS)/rl_ppo_shield/summary.json $(RESULTS)/rl_ppo_noshield/summary.json $(RESULTS)/rl_random/summary.json

soak: $(VENV)/.installed
	$(PY) benchmarks/soak.py --episodes 10000 --workers 2 --progress --journal $(RESULTS)/soak/journal.jsonl

clean:
	rm -rf $(VENV) $(RESULTS)
