#!/usr/bin/env bash
# The README's test command: what the tests need from Debian and PyPI
# (scripts/setup-test-deps.sh), then every test of the workspace. Arguments go to cargo test.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-test-deps.sh
cargo test --workspace -j 2 "$@"
