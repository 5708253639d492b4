#!/usr/bin/env bash
# Our side of the GPU benchmark, run ON the device machine from the repository root (see
# BENCHMARKS.md for the exact device call): unpacks the carried Vulkan/EGL loaders and the
# gzipped `pi0` binary (built here with `--features wgpu`), then runs the parity fixture on
# each GPU backend and `pi0 bench` on the full π0, recording the peak device memory of each run
# with nvidia-smi. Results: one JSON line per run in $OUT/ours.jsonl, logs in $OUT/ours.log.
#   tools/device_bench.sh [parity] [sample] [train] [precision]     (default: all four)
set -uo pipefail
OUT="${OUT:-/tmp/out}"
mkdir -p "$OUT"
for f in .gl/*.deb; do dpkg -x "$f" /; done
ldconfig
export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
export __EGL_VENDOR_LIBRARY_FILENAMES=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
export XDG_CACHE_HOME=/tmp/cache RUST_LOG=warn
bin=/tmp/pi0
[ -x "$bin" ] || { gunzip -c .devcarry/pi0.gz >"$bin" && chmod +x "$bin"; }
log="$OUT/ours.log"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee -a "$log"
what="${*:-parity sample train precision}"

# run NAME ARGS...: one pi0 invocation with the peak of nvidia-smi's memory.used during it.
run() {
  local name="$1"; shift
  nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits -lms 100 >"/tmp/mem_$name" &
  local mon=$!
  local start=$SECONDS
  echo "### $name: pi0 $*" | tee -a "$log"
  "$bin" "$@" >"/tmp/res_$name" 2>>"$log"
  local code=$?
  kill "$mon" 2>/dev/null; wait "$mon" 2>/dev/null
  local peak
  peak=$(sort -n "/tmp/mem_$name" | tail -1)
  tail -1 "/tmp/res_$name" | tee -a "$log"
  python3 - "$name" "$code" "${peak:-0}" "$((SECONDS - start))" "/tmp/res_$name" >>"$OUT/ours.jsonl" <<'PY'
import json, sys
name, code, peak, wall, res = sys.argv[1:]
line = open(res).read().strip().splitlines()
try:
    d = json.loads(line[-1]) if line else {}
except Exception:
    d = {"output": line[-1] if line else ""}
d = {k: v for k, v in d.items() if not k.endswith("times_s")} if isinstance(d, dict) else {"output": str(d)}
d.update(run=name, exit=int(code), peak_device_mib=int(peak), wall_s=int(wall))
print(json.dumps(d))
PY
}

for w in $what; do
  case "$w" in
    parity)
      for be in wgpu; do
        echo "### parity $be" | tee -a "$log"
        "$bin" parity --fixture .devcarry/pi0-tiny --backend "$be" --tolerance 1e-3 >"$OUT/parity_$be.txt" 2>&1
        tail -1 "$OUT/parity_$be.txt" | tee -a "$log"
      done ;;
    sample)
      common=(bench --preset pi0 --mode sample --cameras 2 --backend wgpu)
      run wgpu_f32_b1 "${common[@]}" --batch 1 --runs 20 --warmup 3 --steer
      run wgpu_f16_b1 "${common[@]}" --dtype f16 --batch 1 --runs 20 --warmup 3
      run wgpu_f32_b32 "${common[@]}" --batch 32 --runs 5 --warmup 2
      run wgpu_f16_b32 "${common[@]}" --dtype f16 --batch 32 --runs 5 --warmup 2 ;;
    train)
      run wgpu_f32_train_b8 bench --preset pi0 --mode train --cameras 2 --runs 5 --warmup 2 --backend wgpu --batch 8 ;;
  esac
done

# Reduced precision against f32 on the same weights, noise and observation: the fixture and
# the full-size model at random weights (seed 0), relative error max|a − b| / max|b|.
if [[ " $what " == *" precision "* ]]; then
  for dt in f32 f16; do
    "$bin" sample --checkpoint .devcarry/pi0-tiny/checkpoint --obs .devcarry/pi0-tiny/inputs.safetensors \
      --backend wgpu --dtype "$dt" --out "/tmp/tiny_$dt.json" 2>>"$log"
    "$bin" sample --checkpoint builtin:pi0 --backend wgpu --dtype "$dt" --out "/tmp/full_$dt.json" 2>>"$log"
  done
  python3 - >>"$OUT/ours.jsonl" <<'PY'
import json
def flat(x):
    return [v for r in x for v in (flat(r) if isinstance(r, list) else [r])] if isinstance(x, list) else [x]
for name in ["tiny", "full"]:
    try:
        a = flat(json.load(open(f"/tmp/{name}_f16.json"))["actions"])
        b = flat(json.load(open(f"/tmp/{name}_f32.json"))["actions"])
        err = max(abs(x - y) for x, y in zip(a, b)) / max(abs(y) for y in b)
        print(json.dumps({"run": f"precision_{name}", "f16_vs_f32_rel_err": err, "n": len(a)}))
    except Exception as e:
        print(json.dumps({"run": f"precision_{name}", "error": str(e)}))
PY
fi
