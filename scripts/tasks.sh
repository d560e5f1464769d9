#!/usr/bin/env bash
# The task experiments of README "Tasks" and docs/tasks.md: for each seed (SEEDS, default
# 1 2 3), train skills (nav, maze: a 2-layer hierarchy; fetch: configs/fetch-push.toml's one
# layer; ant-multi, ant-goal: configs/ant-metra.toml; cheetah-goal:
# configs/half-cheetah-metra.toml), then learn the task with a manager on each skill layer and
# with flat SAC, on the same env-step budget; then print the table and write the figure
# (scripts/task_table.py). nav and maze: the same number of SAC updates (one per base step: a
# manager whose decision is T base steps makes T updates per decision). fetch: a FetchPush
# episode is one manager decision, so the manager does not bootstrap through the time limit
# (train.bootstrap_time_limit = false), makes one update per decision and learns from its
# 21st decision (1000 base steps, as flat SAC): bootstrapped, its critic diverged (README
# "FetchPush"). The MuJoCo goal tasks: the manager holds each skill 25 base steps
# (task.skill_length, the papers' K), makes one update per decision, acts at random for its
# first 400 decisions (the 10,000 base steps flat SAC acts at random) and discounts a
# decision by 0.78 = 0.99^25, flat SAC's discount over the decision's 25 base steps (the
# options framework's gamma^k; 0.99 per decision looked 25 times further ahead than flat SAC
# and learned little: docs/tasks.md). Every finished
# run's metrics.csv and summary.json are kept under docs/results/tasks/, which the table is
# made from, with the summary.json of the skills the managers used (SKILLS-skills-seedN); a
# run found there is not run again. Runs are resumable: an interrupted one (Ctrl-C, or the
# machine stopped) is resumed where its checkpoint is, skills and task learners alike.
# LEARNERS picks some of them ("flat", "flat-her", "1:1": a manager on layer 1 with one
# update per decision; "1:1:goal": the same manager seeing only the goal, task.observe =
# "goal", kept as WHICH-1-goal-seedN; "2:1" on ant-multi or ant-goal: a manager on layer 2
# of configs/ant-metra-hier.toml, whose skills are kept as ant-hier-skills-seedN; "1:1:far" on
# cheetah-goal: a manager on configs/half-cheetah-metra-far.toml's longer-reaching skills,
# kept as cheetah-goal-1-far-seedN; "1:50:csd-her" on fetch: a manager on
# configs/fetch-push-csd.toml's block-pushing skills (kept as fetch-csd-skills-seedN) with
# hindsight relabelling and 50 updates per decision, kept as fetch-1-csd-her-seedN). Usage: scripts/tasks.sh nav|maze|fetch|ant-multi|ant-goal|cheetah-goal
# [OUT_DIR for the run directories (default runs/tasks)]
set -euo pipefail
cd "$(dirname "$0")/.."
which=${1:?usage: scripts/tasks.sh nav|maze|fetch|ant-multi|ant-goal|cheetah-goal [OUT_DIR]}
out=${2:-runs/tasks}
results=docs/results/tasks
# "layer:SAC updates per decision" for each manager, and what else every manager is given.
manager_set=()
skills_name=$which
# Flat SAC, and (goal tasks with one goal per episode) flat SAC with hindsight relabelling.
flats=flat
case $which in
  nav) skills=configs/nav2d-hier-10-10.toml task=configs/task-nav2d-far.toml managers="1:10 2:100" ;;
  maze) skills=configs/maze-hier-10-10.toml task=configs/task-maze-far.toml managers="1:10 2:100" ;;
  fetch) skills=configs/fetch-push.toml task=configs/task-fetch-push.toml managers="1:1" flats="flat flat-her"
    manager_set=(--set train.learning_starts=20 --set train.bootstrap_time_limit=false) ;;
  ant-multi|ant-goal|cheetah-goal)
    managers="1:1 1:1:goal" manager_set=(--set train.learning_starts=400 --set sac.gamma=0.78)
    case $which in
      ant-multi) skills_name=ant task=configs/task-ant-multi-goals.toml ;;
      ant-goal) skills_name=ant task=configs/task-ant-goal.toml flats="flat flat-her" ;;
      cheetah-goal) skills_name=cheetah task=configs/task-half-cheetah-goal.toml managers="$managers 1:1:far" ;;
    esac
    if [ "$skills_name" = ant ]; then skills=configs/ant-metra.toml; else skills=configs/half-cheetah-metra.toml; fi ;;
  *) echo "nav, maze, fetch, ant-multi, ant-goal or cheetah-goal, not $which" >&2; exit 2 ;;
esac
# run_into train|task DIR ARGS...: starts a learner in DIR with ARGS, or resumes the one
# there from its latest checkpoint.
run_into() {
  local kind=$1 d=$2; shift 2
  if [ -e "$d/checkpoints/latest" ] || [ -e "$d/layer-1/checkpoints/latest" ]; then
    "$bin" "$kind" --resume "$d" --quiet > /dev/null || [ $? -eq 3 ]
  else
    rm -rf "$d"
    "$bin" "$kind" "$@" --out "$d" --quiet > /dev/null || [ $? -eq 3 ]
  fi
}
cargo build --release -q -j 2 -p strata
bin=target/release/strata
mkdir -p "$out" "$results"
for seed in ${SEEDS:-1 2 3}; do
  for learner in ${LEARNERS:-$flats $managers}; do
    how=${learner%%:*}
    extra=() variant=
    case $learner in
      *:goal) extra=(--set task.observe=goal) name=$which-$how-goal-seed$seed learner=${learner%:goal} ;;
      *:far) variant=far name=$which-$how-far-seed$seed learner=${learner%:far} ;;
      *:csd-her) variant=csd name=$which-$how-csd-her-seed$seed learner=${learner%:csd-her}
        extra=(--set train.her=future) ;;
      *) name=$which-$how-seed$seed ;;
    esac
    [ -f "$results/$name/summary.json" ] && continue
    d=$out/$name
    if [ "$how" = flat ]; then
      run_into task "$d" --config "$task" --flat --seed "$seed"
    elif [ "$how" = flat-her ]; then
      run_into task "$d" --config "$task" --flat --seed "$seed" --set train.her=future
    else
      # The MuJoCo goal tasks' layer 2 is configs/ant-metra-hier.toml's (the Ant only): its
      # manager holds a layer-2 skill 2 decisions (50 base steps: 2 layer-1 directions of
      # 25), discounted by 0.61 = 0.99^50, and acts at random for 200 decisions (10,000
      # base steps).
      from=$skills_name from_config=$skills layer_set=("${manager_set[@]}")
      if [ "$how" = 2 ] && [ "$skills_name" = ant ]; then
        from=ant-hier from_config=configs/ant-metra-hier.toml
        layer_set=(--set task.skill_length=2 --set sac.gamma=0.61 --set train.learning_starts=200)
      fi
      # "1:1:far" on cheetah-goal: the longer-reaching skills of
      # configs/half-cheetah-metra-far.toml, kept as cheetah-far-skills-seedN; "csd" on
      # fetch: configs/fetch-push-csd.toml's, kept as fetch-csd-skills-seedN. A FetchPush
      # decision is not bootstrapped (one per episode), so its 50 updates (flat SAC's one per
      # base step) cannot diverge through a target.
      case $variant in
        far) from=cheetah-far from_config=configs/half-cheetah-metra-far.toml ;;
        csd) from=fetch-csd from_config=configs/fetch-push-csd.toml ;;
      esac
      s=$out/$from-skills-seed$seed
      if [ ! -f "$s/summary.json" ]; then
        run_into train "$s" --config "$from_config" --seed "$seed"
      fi
      mkdir -p "$results/$from-skills-seed$seed"
      cp "$s/summary.json" "$results/$from-skills-seed$seed/"
      run_into task "$d" --config "$task" --skills "$s" --layer "$how" --seed "$seed" \
        --set "sac.steps=${learner##*:}" "${layer_set[@]}" "${extra[@]}"
    fi
    # A learner stopped by a signal leaves no summary: resumed on the next call.
    [ -f "$d/summary.json" ] || { echo "$d stopped; run again to resume" >&2; exit 3; }
    mkdir -p "$results/$name"
    cp "$d/metrics.csv" "$d/summary.json" "$results/$name/"
  done
done
python3 scripts/task_table.py "$results" "$which"
