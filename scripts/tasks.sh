#!/usr/bin/env bash
# The task experiments of README "Tasks": for each seed (SEEDS, default 1 2 3), train a
# 2-layer hierarchy of skills, then learn the far-goal task with a manager on its layer 1,
# one on its layer 2, and flat SAC, on the same env-step budget and the same number of SAC
# updates (one per base step: a manager whose decision is T base steps makes T updates per
# decision); then print the table and write the figure (scripts/task_table.py). Finished
# runs are kept and skipped.
# Usage: scripts/tasks.sh nav|maze [OUT_DIR (default runs/tasks)]
set -euo pipefail
cd "$(dirname "$0")/.."
which=${1:?usage: scripts/tasks.sh nav|maze [OUT_DIR]}
out=${2:-runs/tasks}
case $which in
  nav) skills=configs/nav2d-hier-10-10.toml task=configs/task-nav2d-far.toml ;;
  maze) skills=configs/maze-hier-10-10.toml task=configs/task-maze-far.toml ;;
  *) echo "nav or maze, not $which" >&2; exit 2 ;;
esac
cargo build --release -q -j 2 -p strata
bin=target/release/strata
mkdir -p "$out"
for seed in ${SEEDS:-1 2 3}; do
  s=$out/$which-skills-seed$seed
  if [ ! -f "$s/summary.json" ]; then
    rm -rf "$s"
    "$bin" train --config "$skills" --seed "$seed" --out "$s" --quiet > /dev/null 2>&1
  fi
  for how in flat 1 2; do
    d=$out/$which-$how-seed$seed
    [ -f "$d/summary.json" ] && continue
    rm -rf "$d"
    if [ "$how" = flat ]; then
      "$bin" task --config "$task" --flat --seed "$seed" --out "$d" --quiet > /dev/null
    else
      # Both hierarchies have T = (10, 10): a layer-k decision is 10^k base steps.
      "$bin" task --config "$task" --skills "$s" --layer "$how" --seed "$seed" --out "$d" \
        --set "sac.steps=$((10 ** how))" --quiet > /dev/null
    fi
  done
done
python3 scripts/task_table.py "$out" "$which"
