#!/usr/bin/env bash
# Runs every cargo-fuzz target (fuzz/fuzz_targets) for SECONDS each, two at a
# time, and prints per target: executions, coverage (libFuzzer's `cov`
# edges and `ft` features), corpus size and crashes.
#   tests/bench/fuzz.sh [SECONDS=600] [TARGET...]
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
# Each run starts from the seeds in fuzz/corpus/TARGET (real files; not
# changed) and works in fuzz/work/TARGET (kept between runs, ignored by git).
# A crash is left in fuzz/artifacts/TARGET: copy it into
# fuzz/regressions/TARGET, where crates/fuzz/tests/replay.rs keeps it in CI.
# After a wire change, regenerate the generated seeds first:
#   cargo test --release -p pedigree-fuzz --test seeds -- --ignored
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
source launch/env
seconds="${1:-600}"
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=(wire config genome bundle manifest episode ipc weights name)
fi
cargo +nightly fuzz build -O
logs="$(mktemp -d)"
run_one() {
    local t="$1"
    mkdir -p "fuzz/work/$t" "fuzz/artifacts/$t"
    # -rss_limit_mb: a decoder may allocate what a length prefix claims,
    # within the wire's 256 MB cap.
    cargo +nightly fuzz run -O "$t" "fuzz/work/$t" "fuzz/corpus/$t" -- \
        -max_total_time="$seconds" -rss_limit_mb=4096 -max_len=65536 \
        -artifact_prefix="fuzz/artifacts/$t/" -print_final_stats=1 \
        > "$logs/$t.log" 2>&1 || true
}
running=0
for t in "${targets[@]}"; do
    run_one "$t" &
    running=$((running + 1))
    if [ "$running" -ge 2 ]; then wait -n; running=$((running - 1)); fi
done
wait
printf '%-10s %14s %8s %8s %8s %8s\n' target executions exec/s cov ft crashes
for t in "${targets[@]}"; do
    log="$logs/$t.log"
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
    speed=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
    last=$(grep -E '#[0-9]+.*cov: [0-9]+' "$log" | tail -1)
    cov=$(echo "$last" | grep -o 'cov: [0-9]*' | grep -o '[0-9]*' || echo 0)
    ft=$(echo "$last" | grep -o 'ft: [0-9]*' | grep -o '[0-9]*' || echo 0)
    crashes=$(find "fuzz/artifacts/$t" -type f | wc -l)
    printf '%-10s %14s %8s %8s %8s %8s\n' "$t" "${execs:-0}" "${speed:-0}" "${cov:-0}" "${ft:-0}" "$crashes"
    if [ "$crashes" -gt 0 ]; then
        echo "  crashes of $t (log: $log):"; find "fuzz/artifacts/$t" -type f | sed 's/^/    /'
    fi
done
