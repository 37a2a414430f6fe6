#!/usr/bin/env bash
# Two threads against one on the same envs (issue 37: ≥ 1.8×): ROUNDS rounds
# of `pedigree bench sim` at 1, 2, 2 and 1 threads (the ABBA order cancels a
# drift of the machine's speed within a round), each round's ratio of the two
# 2-thread sums to the two 1-thread sums, then their median.
#   tests/bench/threads.sh [ROUNDS=5] [SECONDS=3] [ENVS=64] [TERRAIN=rough:0.5] [-- pedigree bench sim args...]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
# shellcheck source=launch/env
source "$root/launch/env"
rounds="${1:-5}"
seconds="${2:-3}"
envs="${3:-64}"
terrain="${4:-rough:0.5}"
shift 4 2>/dev/null || shift $# || true
[ "${1:-}" = "--" ] && shift
[ -x "$PEDIGREE_BIN" ] || (cd "$root" && cargo build --release --locked --workspace)
run() {
    "$PEDIGREE_BIN" bench sim --envs "$envs" --terrain "$terrain" --seconds "$seconds" \
        --threads "$1" --json "${@:2}"
}
rows=()
for i in $(seq 1 "$rounds"); do
    rows+=("$(run 1 "$@")" "$(run 2 "$@")" "$(run 2 "$@")" "$(run 1 "$@")")
    echo "round $i of $rounds done" >&2
done
python3 - "$envs" "$terrain" "${rows[@]}" <<'PY'
import json, statistics, sys
envs, terrain = sys.argv[1], sys.argv[2]
rows = [json.loads(x)["env_steps_per_s"] for x in sys.argv[3:]]
print(f"{envs} envs on {terrain}, env steps/s")
print("| round | 1 thread | 2 threads | 2 threads | 1 thread | ratio |")
print("| --- | --- | --- | --- | --- | --- |")
ratios = []
for i in range(0, len(rows), 4):
    a1, b1, b2, a2 = rows[i:i + 4]
    ratios.append((b1 + b2) / (a1 + a2))
    print(f"| {i // 4 + 1} | {a1:,.0f} | {b1:,.0f} | {b2:,.0f} | {a2:,.0f} | {ratios[-1]:.2f} |")
print(f"median 2 threads / 1 thread: {statistics.median(ratios):.2f} (goal >= 1.8)")
PY
