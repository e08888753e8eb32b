#!/usr/bin/env bash
# Side-by-side TD3+BC update rate: minav-rl against PyTorch CPU, same sizes and thread count,
# same machine, one run. PyTorch goes into a virtual environment outside the repository
# (MINAV_BENCH_VENV, default ~/.cache/minav/bench-venv; torch from PyPI is about 3 GB).
#
#   bash minav-rl/bench/compare.sh            # from the repository root; THREADS=2 by default
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
venv=${MINAV_BENCH_VENV:-$HOME/.cache/minav/bench-venv}
threads=${THREADS:-2}
if ! "$venv/bin/python" -c "import torch" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q torch
fi
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores, $threads threads"
rust=$(cargo bench -q -p minav-rl --bench td3bc -- --threads "$threads" 2>/dev/null | grep '"impl"')
py=$("$venv/bin/python" minav-rl/bench/td3bc_torch.py --threads "$threads")
echo "$rust"
echo "$py"
"$venv/bin/python" - "$rust" "$py" <<'PY'
import json, sys
rust = {r["hidden"]: r for r in map(json.loads, sys.argv[1].splitlines())}
py = {r["hidden"]: r for r in map(json.loads, sys.argv[2].splitlines())}
for h in sorted(rust, reverse=True):
    print(f"width {h}: minav-rl {rust[h]['updates_per_s']:.1f} updates/s, PyTorch {py[h]['updates_per_s']:.1f} -> {rust[h]['updates_per_s'] / py[h]['updates_per_s']:.2f}x")
PY
