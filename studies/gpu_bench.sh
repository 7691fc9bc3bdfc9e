#!/usr/bin/env bash
# The device check of issue 8: `jaxsph bench --json` (plus 2-D SPH at one million particles) on an NVIDIA GPU,
# written to ${OUT:-studies/results}/bench_gpu.json.  A machine without a GPU prints a line and exits 0.
#   bash studies/gpu_bench.sh            # needs jax[cuda12]==0.10.1: pip install -e '.[gpu]' (or a local wheel dir)
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v nvidia-smi > /dev/null || ! nvidia-smi -L > /dev/null 2>&1; then
  echo "gpu_bench: no NVIDIA GPU here, skipped"; exit 0
fi
nvidia-smi -L
PY=${PYTHON:-python3}
if ! "$PY" -c "import jax, sys; sys.exit(jax.devices()[0].platform != 'gpu')" 2> /dev/null; then
  "$PY" -m venv .venv-gpu && . .venv-gpu/bin/activate && PY=python
  pip install -q -e '.[gpu]'
fi
out=${OUT:-studies/results}
mkdir -p "$out"
"$PY" -m jaxsph.cli bench --json > "$out/bench_gpu.json"
"$PY" -c "import json; d = json.load(open('$out/bench_gpu.json')); print(d['device'], [(r['n_particles'], round(r['particle_steps_per_s'])) for r in d['sph_2d']])"
