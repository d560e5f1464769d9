#!/usr/bin/env python3
"""Summarise seed sweeps made by scripts/seeds.sh: one markdown row per prefix.

usage: scripts/table.py PREFIX [PREFIX ...]   (reads every PREFIX-seedN.json)
"""
import glob, json, re, statistics, sys

print("| variant | coverage ratio per seed | median | seeds >= 2.5 | grid end spread (median) |")
print("| --- | --- | --- | --- | --- |")
for prefix in sys.argv[1:]:
    files = sorted(glob.glob(f"{prefix}-seed*.json"), key=lambda f: int(re.search(r"seed(\d+)\.json$", f).group(1)))
    runs = [json.load(open(f)) for f in files]
    ratios = [r["coverage_ratio"] for r in runs]
    spread = [r["grid_final_mean_distance"] for r in runs if r["grid_final_mean_distance"] is not None]
    name = prefix.rsplit("/", 1)[-1]
    print(f"| {name} | {', '.join(f'{x:.2f}' for x in ratios)} | {statistics.median(ratios):.2f} | {sum(x >= 2.5 for x in ratios)} | {statistics.median(spread):.2f} |" if spread else f"| {name} | {', '.join(f'{x:.2f}' for x in ratios)} | {statistics.median(ratios):.2f} | {sum(x >= 2.5 for x in ratios)} | - |")
