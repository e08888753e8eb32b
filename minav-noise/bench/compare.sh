#!/usr/bin/env bash
# Side-by-side benchmark of pink-uniform noise, 3 dimensions: minav-noise (Rust, through the
# NoiseProcess trait object, one call per step) against the Python reference (colorednoise +
# scipy's normal CDF), on the same machine in one run. Prints both rates and the ratios.
#
#   bash minav-noise/bench/compare.sh            # from the repository root
#
# The Python packages go into a virtual environment outside the repository
# (MINAV_BENCH_VENV, default ~/.cache/minav/bench-venv).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
venv=${MINAV_BENCH_VENV:-$HOME/.cache/minav/bench-venv}
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q numpy scipy colorednoise
fi
steps=${STEPS:-1048576}
seq_len=${SEQ_LEN:-4096}
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores"
rust=$(cargo bench -q -p minav-noise --bench noise -- --steps "$steps" --seq-len "$seq_len" --dims 3 2>/dev/null | grep '"impl"')
py=$("$venv/bin/python" minav-noise/bench/colorednoise_bench.py --steps $((steps / 4)) --seq-len "$seq_len" --dims 3)
echo "$rust"
echo "$py"
"$venv/bin/python" - "$rust" "$py" <<'PY'
import json, sys
rust = json.loads(sys.argv[1])
py = [json.loads(l) for l in sys.argv[2].splitlines()]
for p in py:
    print(f"rust {rust['steps_per_s']:>12,} steps/s  vs  python {p['mode']:<8} {p['steps_per_s']:>12,} steps/s  ->  {rust['steps_per_s'] / p['steps_per_s']:.1f}x")
PY
