#!/usr/bin/env bash
# Run one config over seeds 1..5 (two at a time) and print each seed's summary line.
# usage: scripts/seeds.sh CONFIG OUT_PREFIX [--set k=v ...]
set -euo pipefail
config=$1; prefix=$2; shift 2
bin=${STRATA_BIN:-target/release/strata}
run() { "$bin" train --config "$config" --seed "$1" --out "$prefix-seed$1" --quiet "${@:2}" > "$prefix-seed$1.json" 2> "$prefix-seed$1.log"; }
seeds=(${SEEDS:-1 2 3 4 5})
for ((i = 0; i < ${#seeds[@]}; i += 2)); do
  pair="${seeds[i]} ${seeds[i+1]:-}"
  for s in $pair; do run "$s" "$@" & done
  wait
done
for s in "${seeds[@]}"; do
  python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(sys.argv[2], 'seed', d['seed'], 'ratio %.2f' % d['coverage_ratio'], 'cov', d['coverage'], 'rand', d['random_coverage'], 'logq %.2f' % d['final_log_q'], 'r %.2f' % d['final_intrinsic_reward'], 'spread', None if d['grid_final_mean_distance'] is None else round(d['grid_final_mean_distance'],3), 'min', d['skills_final_min_distance'], 'epoch_s %.3f' % d['epoch_seconds_median'])" "$prefix-seed$s.json" "$(basename "$prefix")"
done
