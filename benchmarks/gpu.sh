#!/usr/bin/env bash
# GPU check: the throughput benchmark (quick sizes) and sweep_10k on one GPU, figures as JSON.
#
# Usage (on a machine with an NVIDIA GPU), from anywhere:
#   bash benchmarks/gpu.sh OUTDIR
# By default it installs this checkout with the `cuda` extra (CUDA 12 wheels; set
# SMOJAX_GPU_EXTRA=cuda13 for CUDA 13 drivers) into a fresh virtual environment, OUTDIR/venv.
# With SMOJAX_GPU_PYTHON=/path/to/python it uses that interpreter as it is (one that already
# has JAX with CUDA, for a machine without a package index), with this checkout on PYTHONPATH,
# and first lists what it lacks of smojax's dependencies. Then it prints the device and runs
#   benchmarks/throughput.py --quick --no-reference --json OUTDIR/throughput_gpu.json
#   smojax sweep benchmarks/sweep_10k.toml           --out OUTDIR/sweep_10k   --quiet --no-plot
#   smojax sweep benchmarks/sweep_10k_reference.toml --out OUTDIR/sweep_10k_r --quiet --no-plot
# (sweep_10k with the engine its file leaves to "auto": the component form; then in pair arrays)
# each under its own time limit (240, 120 and 120 s), and writes OUTDIR/gpu.json: the card's
# name, the JAX version, each part's exit status and wall time, the throughput records. A part
# that fails or runs out of time is recorded as such and the others still run; the throughput
# benchmark rewrites its JSON after every row, so a run stopped by its limit keeps the rows it
# finished. Designed to finish in under 8 minutes on one H100-class card. SMOJAX_GPU_ALLOW_CPU=1
# runs the same steps on whatever device JAX finds (a check of the script itself on a machine
# without a GPU).
set -uo pipefail
out=${1:?usage: bash benchmarks/gpu.sh OUTDIR}
root=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$root"
py=${SMOJAX_GPU_PYTHON:-}
if [ -z "$py" ]; then
  extra=${SMOJAX_GPU_EXTRA:-cuda}
  case "$extra" in
    cuda|cuda13) ;;
    *) echo "SMOJAX_GPU_EXTRA: got '$extra'; allowed: cuda (CUDA 12), cuda13" >&2; exit 2 ;;
  esac
  python3 -m venv "$out/venv" && "$out/venv/bin/pip" install -q -e ".[$extra]" || exit 1
  py="$out/venv/bin/python"
else
  export PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
fi
"$py" - <<'PY' || exit 3
import importlib.util, sys
need = ["jax", "numpy", "optax", "matplotlib", "xarray", "scipy", "tqdm", "zarr", "dask"]
missing = [m for m in need if importlib.util.find_spec(m) is None]
if missing:
    sys.exit("this interpreter lacks smojax's dependencies " + ", ".join(missing)
             + " (install them, or carry them as wheels)")
PY
export XLA_PYTHON_CLIENT_PREALLOCATE=false   # one process, but leave memory to others on the card
"$py" - <<'PY' | tee "$out/device.txt" || exit 4
import os
import jax
d = jax.devices()[0]
print(d.platform, "|", d.device_kind, "|", len(jax.devices()), "|", jax.__version__)
if d.platform != "gpu" and not os.environ.get("SMOJAX_GPU_ALLOW_CPU"):
    raise SystemExit(f"no GPU visible to JAX (it found {d.platform}); SMOJAX_GPU_ALLOW_CPU=1 runs anyway")
PY

part() {  # part NAME LIMIT_S COMMAND...: run, and record "NAME STATUS SECONDS" in parts.txt
  local name=$1 limit=$2 t0 t1 rc
  shift 2
  t0=$(date +%s.%N)
  timeout "$limit" "$@"
  rc=$?
  t1=$(date +%s.%N)
  echo "$name $rc $(awk "BEGIN { print $t1 - $t0 }")" >> "$out/parts.txt"
  echo "== $name: exit $rc"
}
rm -f "$out/parts.txt"
part throughput 240 "$py" benchmarks/throughput.py --quick --no-reference --json "$out/throughput_gpu.json"
part sweep_10k 120 "$py" -m smojax.cli sweep benchmarks/sweep_10k.toml --out "$out/sweep_10k" --quiet --no-plot
part sweep_10k_reference 120 "$py" -m smojax.cli sweep benchmarks/sweep_10k_reference.toml \
  --out "$out/sweep_10k_r" --quiet --no-plot
"$py" - "$out" <<'PY'
import json, os, sys
out = sys.argv[1]
platform, kind, count, jax_version = (s.strip() for s in open(f"{out}/device.txt").read().split("|"))
parts = {}
for line in open(f"{out}/parts.txt"):
    name, rc, wall = line.split()
    parts[name] = {"exit": int(rc), "timed_out": int(rc) == 124, "wall_s": round(float(wall), 2)}
thr = f"{out}/throughput_gpu.json"
rec = {"platform": platform, "device": kind, "devices": int(count), "jax": jax_version, "parts": parts,
       "throughput": json.load(open(thr)) if os.path.exists(thr) else None}
json.dump(rec, open(f"{out}/gpu.json", "w"), indent=2)
print(json.dumps({k: rec[k] for k in ("platform", "device", "devices", "jax", "parts")}, indent=2))
PY
