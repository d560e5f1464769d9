#!/usr/bin/env bash
# Fuzz what strata parses from outside, each target for a bounded time: the config parser
# with overrides, the maze layout parser, the transition batch decoder (shared memory and
# gRPC) and the checkpoint loader (fuzz/fuzz_targets). Prints one line per target (runs,
# executions, corpus, crashes) and exits 1 when any target crashed; a crash's input is kept
# under fuzz/artifacts/TARGET/ (replay it: scripts/fuzz.sh replay TARGET FILE).
#
#   scripts/fuzz.sh [SECONDS per target, default 60] [TARGET ...]
#
# Needs cargo-fuzz (installed here when missing, from crates.io). cargo fuzz passes nightly
# -Z flags (sanitizer, coverage); RUSTC_BOOTSTRAP=1 lets the stable toolchain take them.
set -euo pipefail
cd "$(dirname "$0")/.."
export RUSTC_BOOTSTRAP=1

command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
# Overflow checks and debug assertions on, as in tests; address sanitizer for the unsafe
# code underneath (candle, safetensors, prost).
fuzz=(cargo fuzz)
build=(--fuzz-dir fuzz --release --debug-assertions)

if [ "${1:-}" = replay ]; then
    exec "${fuzz[@]}" run "${build[@]}" "$2" "$3"
fi

secs=${1:-60}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(config maze_layout batch checkpoint)

# Seeds: the shipped configs and layouts, valid batches, a real checkpoint of a tiny run.
corpus=fuzz/corpus
if [ ! -d "$corpus/checkpoint" ]; then
    run=$(mktemp -d)
    cargo run --release -j 2 -q -p strata -- train --config fuzz/seeds/tiny.toml \
        --out "$run/tiny" --quiet
    python3 fuzz/seeds/pack.py "$corpus" "$(ls -d "$run"/tiny/checkpoints/epoch-* | tail -1)"
    rm -rf "$run"
fi

CARGO_BUILD_JOBS=${CARGO_BUILD_JOBS:-2} "${fuzz[@]}" build "${build[@]}"

status=0
summary=()
for t in "${targets[@]}"; do
    log=fuzz/artifacts/$t.log
    mkdir -p "fuzz/artifacts/$t"
    before=$(find "fuzz/artifacts/$t" -name 'crash-*' -o -name 'oom-*' -o -name 'timeout-*' | wc -l)
    set +e
    "${fuzz[@]}" run "${build[@]}" "$t" "$corpus/$t" -- \
        -max_total_time="$secs" -max_len=65536 -rss_limit_mb=4096 -timeout=10 \
        -print_final_stats=1 >"$log" 2>&1
    rc=$?
    set -e
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
    after=$(find "fuzz/artifacts/$t" -name 'crash-*' -o -name 'oom-*' -o -name 'timeout-*' | wc -l)
    units=$(find "$corpus/$t" -type f | wc -l)
    summary+=("$t: ${secs} s, ${runs:-0} executions, corpus $units, new crashes $((after - before)), exit $rc")
    if [ "$rc" -ne 0 ] || [ "$after" -gt "$before" ]; then
        status=1
        tail -n 30 "$log" >&2
    fi
done
printf '%s\n' "${summary[@]}"
exit $status
