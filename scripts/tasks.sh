#!/usr/bin/env bash
# The task experiments of README "Tasks": for each seed (SEEDS, default 1 2 3), train skills
# (nav, maze: a 2-layer hierarchy; fetch: configs/fetch-push.toml's one layer), then learn the
# task with a manager on each skill layer and with flat SAC, on the same env-step budget; then
# print the table and write the figure (scripts/task_table.py). nav and maze: the same number
# of SAC updates (one per base step: a manager whose decision is T base steps makes T updates
# per decision). fetch: a FetchPush episode is one manager decision, so the manager does not
# bootstrap through the time limit (train.bootstrap_time_limit = false), makes one update per
# decision and learns from its 21st decision (1000 base steps, as flat SAC): bootstrapped, its
# critic diverged (README "FetchPush"). Every finished run's metrics.csv and summary.json are
# kept under docs/results/tasks/, which the table is made from, with the summary.json of the
# skills the managers used (WHICH-skills-seedN); a run found there is not run again.
# Usage: scripts/tasks.sh nav|maze|fetch [OUT_DIR for the run directories (default runs/tasks)]
set -euo pipefail
cd "$(dirname "$0")/.."
which=${1:?usage: scripts/tasks.sh nav|maze|fetch [OUT_DIR]}
out=${2:-runs/tasks}
results=docs/results/tasks
# "layer:SAC updates per decision" for each manager, and what else every manager is given.
manager_set=()
case $which in
  nav) skills=configs/nav2d-hier-10-10.toml task=configs/task-nav2d-far.toml managers="1:10 2:100" ;;
  maze) skills=configs/maze-hier-10-10.toml task=configs/task-maze-far.toml managers="1:10 2:100" ;;
  fetch) skills=configs/fetch-push.toml task=configs/task-fetch-push.toml managers="1:1"
    manager_set=(--set train.learning_starts=20 --set train.bootstrap_time_limit=false) ;;
  *) echo "nav, maze or fetch, not $which" >&2; exit 2 ;;
esac
cargo build --release -q -j 2 -p strata
bin=target/release/strata
mkdir -p "$out" "$results"
for seed in ${SEEDS:-1 2 3}; do
  for learner in flat $managers; do
    how=${learner%%:*}
    name=$which-$how-seed$seed
    [ -f "$results/$name/summary.json" ] && continue
    d=$out/$name
    rm -rf "$d"
    if [ "$how" = flat ]; then
      "$bin" task --config "$task" --flat --seed "$seed" --out "$d" --quiet > /dev/null
    else
      s=$out/$which-skills-seed$seed
      if [ ! -f "$s/summary.json" ]; then
        rm -rf "$s"
        "$bin" train --config "$skills" --seed "$seed" --out "$s" --quiet > /dev/null
      fi
      mkdir -p "$results/$which-skills-seed$seed"
      cp "$s/summary.json" "$results/$which-skills-seed$seed/"
      "$bin" task --config "$task" --skills "$s" --layer "$how" --seed "$seed" --out "$d" \
        --set "sac.steps=${learner##*:}" "${manager_set[@]}" --quiet > /dev/null
    fi
    mkdir -p "$results/$name"
    cp "$d/metrics.csv" "$d/summary.json" "$results/$name/"
  done
done
python3 scripts/task_table.py "$results" "$which"
