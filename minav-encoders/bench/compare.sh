#!/usr/bin/env bash
# Side-by-side DINOv3 encoding rate: minav-encoders (burn, CPU) against PyTorch + transformers
# CPU, same model size, input size, batch sizes and thread count, same machine, one run. Both
# time the whole encode path (preprocessing of 640x480 frames and the forward pass) on random
# weights. PyTorch goes into a virtual environment outside the repository (MINAV_BENCH_VENV,
# default ~/.cache/minav/bench-venv; torch from PyPI is about 3 GB).
#
#   bash minav-encoders/bench/compare.sh            # from the repository root
#   MODEL=vitl16 BATCHES=8 bash minav-encoders/bench/compare.sh
#   DEVICE=burn-cpu bash minav-encoders/bench/compare.sh     # the burn implementation instead
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
venv=${MINAV_BENCH_VENV:-$HOME/.cache/minav/bench-venv}
threads=${THREADS:-2}
model=${MODEL:-vits16}
batches=${BATCHES:-1,16}
device=${DEVICE:-cpu}
runs=${RUNS:-5}
if ! "$venv/bin/python" -c "import torch, transformers, torchvision" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q torch torchvision transformers
fi
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores, $threads threads"
large=()
[ "$model" = vitl16 ] && large=(--large)
weights=$(mktemp -d)
trap 'rm -rf "$weights"' EXIT
cargo bench -q -p minav-encoders --bench dinov3 --no-run 2>/dev/null
py=$("$venv/bin/python" minav-encoders/bench/dinov3_torch.py --threads "$threads" --model "$model" --batches "$batches" --runs "$runs" --save "$weights" 2>/dev/null)
rust=$(RAYON_NUM_THREADS=$threads cargo bench -q -p minav-encoders --bench dinov3 -- "${large[@]}" --dir "$weights" --device "$device" --batches "$batches" --runs "$runs" 2>/dev/null | grep '"impl"')
echo "$rust"
echo "$py"
"$venv/bin/python" - "$rust" "$py" <<'PY'
import json, sys
rust = {r["batch"]: r for r in map(json.loads, sys.argv[1].splitlines())}
py = {r["batch"]: r for r in map(json.loads, sys.argv[2].splitlines())}
for b in sorted(rust):
    r, p = rust[b], py[b]
    print(f"{r['model']} batch {b}: {r['impl']} {r['img_per_s']:.2f} img/s (cpu/wall {r['cpu_per_wall']}, peak {r['peak_rss_mib']} MiB), "
          f"PyTorch {p['img_per_s']:.2f} (cpu/wall {p['cpu_per_wall']}, peak {p['peak_rss_mib']} MiB) -> {r['img_per_s'] / p['img_per_s']:.2f}x")
PY
