#!/usr/bin/env bash
# The recipe's update rate (`cargo bench -p minav-rl --bench td3bc -- --recipe`: GCIVL DDPG+BC
# with the pose critic and teacher, as examples/configs/recipe-8h.toml sets them) at two revisions,
# alternated round by round on the same machine in one run, so that a change's speed-up is
# measured side by side and not against a number from another day.
#
#   bash minav-rl/bench/ab.sh OLD [NEW]    # from anywhere in the repository; NEW: the working tree
#   ROUNDS=5 THREADS="1 2" UPDATES=40 bash minav-rl/bench/ab.sh HEAD~1
#
# Each revision is built in a temporary git worktree into this checkout's target directory (the
# dependencies are shared, so only minav's crates build again). Both must have the bench's
# `--recipe` mode; the script stops if one does not.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
old=${1:?usage: ab.sh OLD [NEW] (git revisions; NEW defaults to the working tree)}
new=${2:-}
rounds=${ROUNDS:-5}
threads=${THREADS:-1 2}
updates=${UPDATES:-40}
target=$(cargo metadata --format-version 1 --no-deps | python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
work=$(mktemp -d)
cleanup() {
    for side in old new; do
        [ -d "$work/$side" ] && git worktree remove --force "$work/$side" >/dev/null 2>&1 || true
    done
    rm -rf "$work"
}
trap cleanup EXIT

# Builds the bench in directory $1 and copies its binary to $2.
build() {
    local exe
    exe=$(cd "$1" && CARGO_TARGET_DIR="$target" cargo bench -q -p minav-rl --bench td3bc --no-run \
        --message-format json 2>/dev/null | python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "td3bc":
        print(m["executable"])')
    [ -n "$exe" ] || { echo "ab.sh: the bench did not build in $1" >&2; exit 1; }
    cp "$exe" "$2"
}

git worktree add --detach -q "$work/old" "$old"
build "$work/old" "$work/bench-old"
if [ -n "$new" ]; then
    git worktree add --detach -q "$work/new" "$new"
    build "$work/new" "$work/bench-new"
else
    build . "$work/bench-new"
fi

echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores"
echo "old: $old, new: ${new:-the working tree}; $rounds rounds of $updates updates x 5 timed runs each"
for round in $(seq "$rounds"); do
    for t in $threads; do
        for side in old new; do
            line=$("$work/bench-$side" --recipe --threads "$t" --updates "$updates" | grep '"impl"')
            case "$line" in
                *minav-rl-gcivl-recipe*) echo "$side $line" ;;
                *) echo "ab.sh: the $side revision's bench has no --recipe mode" >&2; exit 1 ;;
            esac
        done
    done
done | tee "$work/lines"
python3 - "$work/lines" <<'PY'
import json, statistics, sys
rates = {}
for line in open(sys.argv[1]):
    side, row = line.split(" ", 1)
    row = json.loads(row)
    rates.setdefault((row["threads"], side), []).append(row["updates_per_s"])
for t in sorted({t for t, _ in rates}):
    o, n = statistics.median(rates[(t, "old")]), statistics.median(rates[(t, "new")])
    print(f"{t} thread(s): old {o:.1f} updates/s, new {n:.1f} (medians of {len(rates[(t, 'old')])} rounds) -> {n / o:.2f}x")
PY
