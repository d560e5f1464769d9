#!/usr/bin/env python3
"""One markdown row per run of skill discovery: coverage against the random policy's, how
far the coverage part ends from its start, the same skills with sampled actions, and the
mean pairwise distance of the rollouts' end points (HandReach's pose diversity) and the
parts of `eval.also`.

usage: scripts/skills_table.py RUN_OR_RESULT_DIR [...]   (each holds a summary.json)
"""
import json, os, sys


def fmt(v, digits=2):
    return "-" if v is None else f"{v:.{digits}f}"


print(
    "| run | seed | coverage | random | ratio | final distance from the start | random policy | "
    "sampled actions: coverage, final distance | end-point spread / random's | "
    "further parts: coverage / random |"
)
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for d in sys.argv[1:]:
    s = json.load(open(os.path.join(d, "summary.json")))
    also = "; ".join(
        f"{p['part']} {p['coverage']} / {p['random_coverage']} ({p['coverage_ratio']:.2f})"
        for p in s.get("also", [])
    ) or "-"
    sampled = (
        "-"
        if s.get("sampled_coverage") is None
        else f"{s['sampled_coverage']}, {fmt(s.get('sampled_mean_final_distance'))}"
    )
    spread = (
        "-"
        if s.get("final_spread") is None
        else f"{s['final_spread']:.3f} / {s['random_final_spread']:.3f} "
        f"({s['final_spread'] / s['random_final_spread']:.2f})"
    )
    print(
        f"| {os.path.basename(os.path.normpath(d))} | {s['seed']} | {s['coverage']} | "
        f"{s['random_coverage']} | {s['coverage_ratio']:.2f} | "
        f"{fmt(s.get('mean_final_distance'))} | {fmt(s.get('random_mean_final_distance'))} | "
        f"{sampled} | {spread} | {also} |"
    )
