#!/usr/bin/env bash
# pedigree's simulator against MuJoCo's Ant-v5 as gymnasium and as EnvPool
# 1.2.5 (one thread) run it, same machine, same run: env steps/s of each on
# one core, and the ratios (goals ≥ 2.5× gymnasium, ≥ 2.0× EnvPool).
#   tests/bench/mujoco_ant.sh [SECONDS]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
# shellcheck source=launch/env
source "$root/launch/env"
seconds="${1:-20}"
if ! "$VIRTUAL_ENV/bin/python" -c 'import gymnasium, mujoco, envpool' 2>/dev/null; then
    echo "bench: installing gymnasium[mujoco] and envpool 1.2.5 into .venv" >&2
    "$VIRTUAL_ENV/bin/python" -m pip install --no-cache-dir --disable-pip-version-check -q "gymnasium[mujoco]" "envpool==1.2.5"
fi
[ -x "$PEDIGREE_BIN" ] || (cd "$root" && cargo build --release --locked -p pedigree)
shift || true
# Extra arguments go to `pedigree bench sim` (e.g. --config physics.toml).
ant="$("$VIRTUAL_ENV/bin/python" "$root/tests/bench/ant_v5.py" "$seconds")"
pool="$("$VIRTUAL_ENV/bin/python" "$root/tests/bench/envpool_ant.py" "$seconds")"
pup="$("$PEDIGREE_BIN" bench sim --envs 16 --terrain rough:0.5 --seconds "$seconds" --json "$@")"
"$VIRTUAL_ENV/bin/python" - "$ant" "$pool" "$pup" <<'PY'
import json, sys
ant, pool, pup = (json.loads(x) for x in sys.argv[1:4])
a, e, p = ant["env_steps_per_s"], pool["env_steps_per_s"], pup["env_steps_per_s_per_core"]
print(f"gymnasium Ant-v5 (MuJoCo, random actions):  {a:9.0f} env steps/s")
print(f"EnvPool 1.2.5 Ant-v5, 16 envs, one thread: {e:9.0f} env steps/s")
print(f"pedigree pup, rough:0.5, 16 envs, 1 core:    {p:9.0f} env steps/s "
      f"({pup['us_per_env_step']:.1f} µs per env step, {pup['physics_steps_per_s']:.0f} physics steps/s)")
print(f"ratio pedigree / gymnasium: {p / a:.2f} (goal >= 2.5)")
print(f"ratio pedigree / EnvPool:   {p / e:.2f} (goal >= 2.0)")
PY
