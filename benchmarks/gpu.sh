#!/usr/bin/env bash
# GPU check: the throughput benchmark (quick sizes) and sweep_10k on one GPU, figures as JSON.
#
# Usage (on a machine with an NVIDIA GPU and CUDA 12 drivers), from the repository root:
#   bash benchmarks/gpu.sh OUTDIR
# It installs smojax with the cuda extra into a fresh virtual environment (skip that with
# SMOJAX_GPU_PYTHON=/path/to/python), prints the device, runs
#   benchmarks/throughput.py --quick --json OUTDIR/throughput_gpu.json
#   smojax sweep benchmarks/sweep_10k.toml --out OUTDIR/sweep_10k --quiet --no-plot
# and writes OUTDIR/gpu.json with the card's name and the sweep's wall time. Designed to
# finish in under 8 minutes on one H100-class card.
set -euo pipefail
out=${1:?usage: bash benchmarks/gpu.sh OUTDIR}
mkdir -p "$out"
py=${SMOJAX_GPU_PYTHON:-}
if [ -z "$py" ]; then
  python3 -m venv "$out/venv"
  "$out/venv/bin/pip" install -q -e ".[cuda]"
  py="$out/venv/bin/python"
fi
export XLA_PYTHON_CLIENT_PREALLOCATE=false   # one process, but leave memory to others on the card
"$py" - <<'PY' | tee "$out/device.txt"
import jax
print(jax.devices()[0].platform, jax.devices()[0].device_kind, len(jax.devices()))
assert jax.devices()[0].platform == "gpu", "no GPU visible to JAX"
PY
timeout 300 "$py" benchmarks/throughput.py --quick --no-reference --json "$out/throughput_gpu.json"
t0=$(date +%s.%N)
timeout 240 "$py" -m smojax.cli sweep benchmarks/sweep_10k.toml --out "$out/sweep_10k" --quiet --no-plot
t1=$(date +%s.%N)
"$py" - "$out" "$t0" "$t1" <<'PY'
import json, sys
out, t0, t1 = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
dev = open(f"{out}/device.txt").read().split()
json.dump({"device": " ".join(dev[1:-1]), "sweep_10k_wall_s": round(t1 - t0, 2),
           "throughput": json.load(open(f"{out}/throughput_gpu.json"))}, open(f"{out}/gpu.json", "w"), indent=2)
print(open(f"{out}/gpu.json").read()[:2000])
PY
