#!/usr/bin/env bash
# Model-check the learner's thread team (nn/src/threads.rs: the spin-then-sleep helpers, and
# the jobs whose borrows are stretched to 'static until `Team::run` has seen them finish)
# with loom: every interleaving of the caller and a helper, up to 3 forced preemptions (the
# tests' own bound, `PREEMPTIONS`), for a join, a map and a helper that sleeps between two
# calls. Prints cargo test's result and exits with its status. Miri is not available here
# (no nightly component can be fetched).
set -euo pipefail
cd "$(dirname "$0")/../nn/loom"
RUSTFLAGS="--cfg loom" cargo test --release -j 2 -- --test-threads 1 "$@"
