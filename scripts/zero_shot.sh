#!/usr/bin/env bash
# Zero-shot goal reaching with METRA skills (docs/tasks.md): for each seed (SEEDS, default
# 1 2 3) the skills scripts/tasks.sh trained (OUT_DIR/ant-skills-seedN, cheetah-, cheetah-far-), 64 goals
# drawn 5-15 m from the start (the cheetah: on the x axis), reached within 3 m; the skill
# named for each goal re-aimed every 25 base steps, and held once, for the whole attempt
# (STEPS, default 200 base steps), beside a random skill and the best of 64 held as long.
# The reports go to docs/results/tasks/WHICH-zero-shot-seedN/{reaim-25,held}.json. Then the
# same controller on the goal tasks' own evaluation episodes (strata eval task: the skill
# named for the current goal at every decision of 25 base steps, beside random skills; seed
# N's episodes, the ones the task learners of seed N are evaluated on), for
# the Ant configs/task-ant-multi-goals.toml and configs/task-ant-goal.toml, for the cheetah
# configs/task-half-cheetah-goal.toml: task-KIND.json beside them. Both tables are printed.
# Usage: scripts/zero_shot.sh ant|cheetah|cheetah-far [OUT_DIR (default runs/tasks)]
set -euo pipefail
cd "$(dirname "$0")/.."
which=${1:?usage: scripts/zero_shot.sh ant|cheetah|cheetah-far [OUT_DIR]}
out=${2:-runs/tasks}
steps=${STEPS:-200}
case $which in
  ant) tasks="ant-multi-goals ant-goal" ;;
  cheetah|cheetah-far) tasks="half-cheetah-goal" ;;
  *) echo "ant, cheetah or cheetah-far, not $which" >&2; exit 2 ;;
esac
cargo build --release -q -j 2 -p strata
bin=target/release/strata
for seed in ${SEEDS:-1 2 3}; do
  skills=$out/$which-skills-seed$seed
  dest=docs/results/tasks/$which-zero-shot-seed$seed
  mkdir -p "$dest"
  common=(eval goals "$skills" --within 5,15 --sample 64 --radius 3 --steps "$steps" --json)
  "$bin" "${common[@]}" --reaim 25 > "$dest/reaim-25.json"
  "$bin" "${common[@]}" > "$dest/held.json"
  for task in $tasks; do
    "$bin" eval task --config "configs/task-$task.toml" --skills "$skills" --seed "$seed" \
      --json > "$dest/task-$task.json"
  done
done
python3 - "$which" ${SEEDS:-1 2 3} <<'PY'
import json, pathlib, sys
which, seeds = sys.argv[1], sys.argv[2:]
print("| seed | skill | arrived / ended within 3 m | mean final distance (m) |")
print("| --- | --- | --- | --- |")
for seed in seeds:
    d = f"docs/results/tasks/{which}-zero-shot-seed{seed}"
    reaim, held = (json.load(open(f"{d}/{n}.json")) for n in ("reaim-25", "held"))
    rows = [("named, re-aimed", reaim["discriminator"]), ("named, held", held["discriminator"]),
            ("random z", reaim["random"]), ("best of 64", reaim["oracle"])]
    for name, r in rows:
        print(f"| {seed} | {name} | {r['arrival_rate']:.2f} / {r['success_rate']:.2f} | "
              f"{r['mean_final_distance']:.2f} |")
print("\n| seed | task | aimed: return / success | random skills: return / success |")
print("| --- | --- | --- | --- |")
for seed in seeds:
    d = pathlib.Path(f"docs/results/tasks/{which}-zero-shot-seed{seed}")
    for f in sorted(d.glob("task-*.json")):
        r = json.load(open(f))
        a, z = r["aimed"], r["random"]
        print(f"| {seed} | {f.stem[5:]} | {a['return']:.2f} / {a['success_rate']:.2f} | "
              f"{z['return']:.2f} / {z['success_rate']:.2f} |")
PY
