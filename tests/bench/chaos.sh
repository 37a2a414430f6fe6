#!/usr/bin/env bash
# A chaos soak of MINUTES: the evolution of tests/chaos.rs (8 species, 2,000
# iterations a job) while its processes are killed with SIGKILL or frozen
# past a lease at random moments, then every invariant checked. Prints the
# kills and stops per role, what was lost (failed attempts, jobs failed for
# good) and `pedigree verify`'s table; exits non-zero when an invariant
# does not hold.
#   tests/bench/chaos.sh [MINUTES=10] [SEED=7]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
source launch/env
export PEDIGREE_CHAOS_MINUTES="${1:-10}" PEDIGREE_CHAOS_SEED="${2:-7}"
# --workspace, as ./launch/test builds: `-p pedigree` would build the
# dependencies again with other features.
status=0
cargo test --release --workspace --test chaos long -- --ignored --nocapture 2>&1 |
    grep -v -E '^(it |evolve: |  ?[0-9]+/)' || status=${PIPESTATUS[0]}
exit "$status"
