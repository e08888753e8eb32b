#!/usr/bin/env bash
# The GPU path on a machine with a GPU, in one run: builds minav-encoders and minav-rl with a
# GPU feature, checks the GPU path against the CPU path (the parity tests CI runs on a software
# Vulkan device), then times DINOv3 ViT-S/16 and ViT-L/16 encoding and the training updates on
# the CPU and on the GPU, and prints one table with the machine's CPU and GPU named.
#
#   bash bench/gpu.sh                                 # wgpu: Vulkan, Metal or DX12
#   FEATURE=cuda DEVICE=cuda:0 bash bench/gpu.sh      # CUDA (needs the CUDA toolkit)
#   RUNS=3 bash bench/gpu.sh                          # fewer timed runs per figure
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
feature=${FEATURE:-wgpu}
device=${DEVICE:-$feature}
runs=${RUNS:-5}
threads=${THREADS:-$(nproc)}
export RAYON_NUM_THREADS=$threads

gpu=$(nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null | head -1 || true)
if [ -z "$gpu" ] && command -v vulkaninfo >/dev/null; then
    gpu=$(vulkaninfo --summary 2>/dev/null | awk -F= '/deviceName/ { sub(/^ +/, "", $2); print $2; exit }')
fi
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores ($threads threads); GPU: ${gpu:-none found}"

echo "==> parity of the $feature path with the CPU path"
cargo test -q --release -p minav-encoders -p minav-rl --features "minav-encoders/$feature,minav-rl/$feature" \
    --test dinov3 --test burn_agent --test burn_gcivl --test fqe 2>&1 | grep -E "^test result|FAILED|panicked"
# (set -o pipefail: a failed parity test stops the script before any timing)

bench_enc() { cargo bench -q -p minav-encoders --features "minav-encoders/$feature" --bench dinov3 -- "$@" --runs "$runs" 2>/dev/null | grep '"impl"'; }
bench_rl() { cargo bench -q -p minav-rl --features "minav-rl/$feature" --bench td3bc -- "$@" 2>/dev/null | grep '"impl"'; }

echo "==> timing"
rows=$(mktemp)
trap 'rm -f "$rows"' EXIT
for dev in cpu "$device"; do
    bench_enc --device "$dev" --batches 1,16 >>"$rows"
    bench_enc --device "$dev" --large --batches 1,8 >>"$rows"
    bench_rl --device "$dev" --threads "$threads" >>"$rows"
    bench_rl --device "$dev" --recipe --threads "$threads" >>"$rows"
done
python3 - "$rows" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
print(f"{'what':<44} {'implementation':<28} {'rate':>12}  peak MiB")
for r in rows:
    if "img_per_s" in r:
        what, rate = f"DINOv3 {r['model']} encode, batch {r['batch']}", f"{r['img_per_s']:.2f} img/s"
    else:
        width = f"width {r['hidden']}"
        what = f"GCIVL recipe update, {width}" if "recipe" in r["impl"] else f"TD3+BC update, {width}, d {r['d']}"
        rate = f"{r['updates_per_s']:.1f} upd/s"
    print(f"{what:<44} {r['impl']:<28} {rate:>12}  {r.get('peak_rss_mib', '')}")
PY
