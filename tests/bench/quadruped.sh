#!/usr/bin/env bash
# pedigree's pup against EnvPool's dm_control quadruped (QuadrupedWalk-v1:
# C++ MuJoCo, 12 actuators, 4 physics steps per control step) and EnvPool's
# Ant-v5, each 16 envs stepped as one batch on one thread with random
# actions, in alternating runs: PAIRS rounds of (EnvPool quadruped, pup on
# flat:0, pup on rough:0.5, EnvPool Ant-v5), then the median of each ratio.
# Goals (issue 37): pup ≥ 2.0× QuadrupedWalk-v1 on both terrains, ≥ 4× Ant-v5.
#   tests/bench/quadruped.sh [PAIRS=3] [SECONDS=10] [-- pedigree bench sim args...]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
# shellcheck source=launch/env
source "$root/launch/env"
pairs="${1:-3}"
seconds="${2:-10}"
shift 2 2>/dev/null || shift $# || true
[ "${1:-}" = "--" ] && shift
py="$VIRTUAL_ENV/bin/python"
if ! "$py" -c 'import envpool' 2>/dev/null; then
    echo "bench: installing envpool 1.2.5 into .venv" >&2
    "$py" -m pip install --no-cache-dir --disable-pip-version-check -q "envpool==1.2.5"
fi
[ -x "$PEDIGREE_BIN" ] || (cd "$root" && cargo build --release --locked --workspace)
rows=()
for i in $(seq 1 "$pairs"); do
    quad="$("$py" "$root/tests/bench/envpool_quadruped.py" "$seconds")"
    flat="$("$PEDIGREE_BIN" bench sim --envs 16 --terrain flat:0 --seconds "$seconds" --json "$@")"
    rough="$("$PEDIGREE_BIN" bench sim --envs 16 --terrain rough:0.5 --seconds "$seconds" --json "$@")"
    ant="$("$py" "$root/tests/bench/envpool_ant.py" "$seconds")"
    rows+=("$quad" "$flat" "$rough" "$ant")
    echo "round $i of $pairs done" >&2
done
"$py" - "${rows[@]}" <<'PY'
import json, statistics, sys
rows = [json.loads(x) for x in sys.argv[1:]]
rounds = [rows[i:i + 4] for i in range(0, len(rows), 4)]
print("| round | EnvPool QuadrupedWalk-v1 | pup flat:0 | pup rough:0.5 | EnvPool Ant-v5 | flat ÷ quadruped | rough ÷ quadruped | rough ÷ Ant |")
print("| --- | --- | --- | --- | --- | --- | --- | --- |")
ratios = {"flat": [], "rough": [], "ant": []}
for i, (q, f, r, a) in enumerate(rounds, 1):
    qs, fs, rs, as_ = (q["env_steps_per_s"], f["env_steps_per_s_per_core"],
                       r["env_steps_per_s_per_core"], a["env_steps_per_s"])
    ratios["flat"].append(fs / qs)
    ratios["rough"].append(rs / qs)
    ratios["ant"].append(rs / as_)
    print(f"| {i} | {qs:,.0f} | {fs:,.0f} | {rs:,.0f} | {as_:,.0f} | {fs / qs:.2f} | {rs / qs:.2f} | {rs / as_:.2f} |")
m = {k: statistics.median(v) for k, v in ratios.items()}
print(f"median pup flat:0 / QuadrupedWalk-v1:   {m['flat']:.2f} (goal >= 2.0)")
print(f"median pup rough:0.5 / QuadrupedWalk-v1: {m['rough']:.2f} (goal >= 2.0)")
print(f"median pup rough:0.5 / EnvPool Ant-v5:   {m['ant']:.2f} (goal >= 4.0)")
PY
