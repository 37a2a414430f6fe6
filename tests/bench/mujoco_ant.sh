#!/usr/bin/env bash
# pedigree's simulator against gymnasium's MuJoCo Ant-v5, same machine, same
# run: env steps/s of each on one core, and the ratio (goal ≥ 2.0).
#   tests/bench/mujoco_ant.sh [SECONDS]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
# shellcheck source=launch/env
source "$root/launch/env"
seconds="${1:-20}"
if ! "$VIRTUAL_ENV/bin/python" -c 'import gymnasium, mujoco' 2>/dev/null; then
    echo "bench: installing gymnasium[mujoco] into .venv" >&2
    "$VIRTUAL_ENV/bin/python" -m pip install --no-cache-dir --disable-pip-version-check -q "gymnasium[mujoco]"
fi
[ -x "$PEDIGREE_BIN" ] || (cd "$root" && cargo build --release --locked -p pedigree)
ant="$("$VIRTUAL_ENV/bin/python" "$root/tests/bench/ant_v5.py" "$seconds")"
pup="$("$PEDIGREE_BIN" bench sim --envs 16 --terrain rough:0.5 --seconds "$seconds" --json)"
"$VIRTUAL_ENV/bin/python" - "$ant" "$pup" <<'PY'
import json, sys
ant, pup = json.loads(sys.argv[1]), json.loads(sys.argv[2])
a, p = ant["env_steps_per_s"], pup["env_steps_per_s_per_core"]
print(f"gymnasium Ant-v5 (MuJoCo, random actions): {a:9.0f} env steps/s")
print(f"pedigree pup, rough:0.5, 16 envs, 1 core:   {p:9.0f} env steps/s "
      f"({pup['us_per_env_step']:.1f} µs per env step, {pup['physics_steps_per_s']:.0f} physics steps/s)")
print(f"ratio pedigree / Ant-v5: {p / a:.2f} (goal >= 2.0)")
PY
