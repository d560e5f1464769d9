#!/usr/bin/env bash
# Soak test of one coordinator (scripts/soak.py): builds the release binaries, then runs
# 200 short runs with faults, 4 at a time, and checks what must hold afterwards.
#
#   scripts/soak.sh [--runs N] [--parallel N] [--seed N]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -j 2 -q -p strata
exec python3 scripts/soak.py --bin target/release "$@"
