#!/usr/bin/env bash
# The CUDA checks in one short run on a machine with an NVIDIA GPU (about 5 minutes on an
# H100 host, most of it numba compiling the CPU kernels): the CUDA tests; the exact
# solver alone on the GPU against its compiled CPU kernel; the shielded vector env with
# its plain rungs on the GPU against numpy; 64 evaluated episodes on both, which must
# agree to 1e-9. Figures and logs go to $OUT (default results/gpu_check); the exit status
# is 1 if any step failed.
#
# On a machine whose Python has torch, numpy, scipy, numba and pytest but not this
# project's other dependencies (an offline GPU image), first fetch their wheels on a
# machine with a package index (`make gpu-wheels`: .whl/, for CPython 3.12 on x86-64 Linux)
# and bring .whl/ along: they are installed into /tmp/site, without an index.
#
#     bash benchmarks/gpu_check.sh            (PYTHON=... to choose the interpreter)
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-results/gpu_check}
mkdir -p "$out"
py=${PYTHON:-python3}
if compgen -G ".whl/*.whl" >/dev/null; then
    "$py" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whl/*.whl \
        || { echo "gpu_check: installing the wheels of .whl/ failed" >&2; exit 1; }
    export PYTHONPATH=/tmp/site
fi
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
"$py" - <<'EOF' 2>&1 | tee "$out/device.txt"
import platform, torch, numba, numpy
print("python", platform.python_version(), "torch", torch.__version__, "numpy", numpy.__version__, "numba", numba.__version__)
print("cuda", torch.cuda.is_available(), torch.cuda.get_device_name(0) if torch.cuda.is_available() else "-")
EOF
status=0
"$py" -m pytest -q -p no:cacheprovider tests/test_active_set3.py tests/test_vector_env.py -k "cuda or torch" 2>&1 \
    | tee "$out/tests.log" || status=1
(cd benchmarks && "$py" bench_active_set3.py --sizes 1024 16384 131072 524288 --repeats 5 --backends numpy cuda) 2>&1 \
    | tee "$out/solver.log" || status=1
"$py" benchmarks/bench_vector.py --workload nominal --sizes 1024 8192 131072 --repeats 3 --backends numpy cuda 2>&1 \
    | tee "$out/vector.log" || status=1
# end to end: 64 episodes of the randomised station on the vector env, the plain QPs on numpy and on CUDA
for dev in numpy cuda; do
    "$py" agents/evaluate.py --config configs/train_station_random.yaml --controller random --episodes 64 \
        --num-envs 64 --workers 1 --shield-device "$dev" --no-progress --overwrite --out "$out/eval_$dev" \
        >"$out/eval_$dev.log" 2>&1 || status=1
done
"$py" - "$out" <<'PY' 2>&1 | tee "$out/eval_compare.txt" || status=1
import json, sys
a, b = (json.load(open(f"{sys.argv[1]}/eval_{d}/summary.json")) for d in ("numpy", "cuda"))
keys = ("shield_device", "satisfaction_rate", "collision_rate", "speed_violation_rate", "mean_total_time", "ladder_counts")
print({k: (a[k], b[k]) for k in keys})
worst = max(abs(x[k] - y[k]) for x, y in zip(a["per_episode"], b["per_episode"]) for k in x
            if isinstance(x[k], float) and isinstance(y[k], float))
print("largest per-episode difference, numpy against cuda:", worst)
sys.exit(0 if worst <= 1e-9 and a["ladder_counts"] == b["ladder_counts"] else 1)
PY
exit $status
