#!/usr/bin/env bash
# The hierarchy experiments of the README: flat T = 100 vs (10, 10) and flat T = 125 vs
# (5, 5, 5), seeds 1..3, one run at a time, then the table (scripts/hierarchy_table.py).
# usage: scripts/hierarchy.sh [OUT_DIR]   (default runs/hierarchy)
set -euo pipefail
out=${1:-runs/hierarchy}
bin=${STRATA_BIN:-target/release/strata}
mkdir -p "$out"
for config in nav2d-flat-100 nav2d-hier-10-10 nav2d-flat-125 nav2d-hier-5-5-5; do
  for seed in ${SEEDS:-1 2 3}; do
    dir="$out/$config-seed$seed"
    [ -f "$dir/summary.json" ] && continue
    rm -rf "$dir"
    "$bin" train --config "configs/$config.toml" --seed "$seed" --out "$dir" --quiet > "$dir.json" 2> "$dir.log"
  done
done
python3 "$(dirname "$0")/hierarchy_table.py" "$out"
