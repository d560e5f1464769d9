#!/usr/bin/env python3
"""The hierarchy experiments' table: per config and layer, coverage (base-environment
cells), random coverage, log q and intrinsic reward as mean +- std over seeds.

usage: scripts/hierarchy_table.py RUNS_DIR   (reads RUNS_DIR/<config>-seedN/summary.json)
"""
import glob, json, statistics, sys

def stat(xs):
    return f"{statistics.mean(xs):.1f} ± {statistics.stdev(xs):.1f}" if len(xs) > 1 else f"{xs[0]:.1f}"

root = sys.argv[1]
print("| config | layer | T (base steps) | env steps | coverage | random | ratio | log q | reward | coverage per seed |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for config in ["nav2d-flat-100", "flat-100-epochs-100", "nav2d-hier-10-10", "nav2d-flat-125", "flat-125-epochs-150", "nav2d-hier-5-5-5"]:
    runs = [json.load(open(f)) for f in sorted(glob.glob(f"{root}/{config}-seed*/summary.json"))]
    if not runs:
        continue
    base = 1
    for k, layer in enumerate(runs[0]["layers"]):
        rows = [r["layers"][k] for r in runs]
        steps = layer["skill_length"] * base
        print(f"| {config} | {k + 1} | {layer['skill_length']} ({steps}) | {rows[0]['env_steps']:,} | {stat([r['coverage'] for r in rows])} | {stat([r['random_coverage'] for r in rows])} | {stat([r['coverage_ratio'] for r in rows])} | {stat([r['final_log_q'] for r in rows])} | {stat([r['final_intrinsic_reward'] for r in rows])} | {', '.join(str(r['coverage']) for r in rows)} |")
        base = steps
