#!/usr/bin/env python3
"""The hierarchy experiments' plot: coverage (base-environment cells) per config and layer,
mean and each seed, beside the random policy of the same length; and log q per layer.

usage: scripts/hierarchy_plot.py RUNS_DIR OUT.png   (needs matplotlib: pip install matplotlib)
"""
import glob, json, statistics, sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt

root, out = sys.argv[1], sys.argv[2]
groups = [
    ("T = 100 skills", [("flat T=100", "nav2d-flat-100", 1), ("flat T=100, 100 epochs", "flat-100-epochs-100", 1), ("(10,10) layer 1", "nav2d-hier-10-10", 1), ("(10,10) layer 2", "nav2d-hier-10-10", 2)]),
    ("T = 125 skills", [("flat T=125", "nav2d-flat-125", 1), ("flat T=125, 150 epochs", "flat-125-epochs-150", 1), ("(5,5,5) layer 1", "nav2d-hier-5-5-5", 1), ("(5,5,5) layer 2", "nav2d-hier-5-5-5", 2), ("(5,5,5) layer 3", "nav2d-hier-5-5-5", 3)]),
]
fig, axes = plt.subplots(2, 2, figsize=(13, 8), gridspec_kw={"height_ratios": [3, 2]})
for col, (title, bars) in enumerate(groups):
    for row, (key, label) in enumerate([("coverage", "coverage (cells of 0.1)"), ("final_log_q", "final log q")]):
        ax = axes[row][col]
        for i, (name, config, layer) in enumerate(bars):
            summaries = [json.load(open(f)) for f in sorted(glob.glob(f"{root}/{config}-seed*/summary.json"))]
            if not summaries:
                continue
            runs = [s["layers"][layer - 1] for s in summaries]
            values = [r[key] for r in runs]
            top = layer == len(summaries[0]["layers"])
            ax.bar(i, statistics.mean(values), color="tab:green" if "flat" in name else ("tab:red" if top else "tab:gray"), alpha=0.8)
            ax.scatter([i] * len(values), values, color="black", s=12, zorder=3)
            if key == "coverage":
                rand = statistics.mean(r["random_coverage"] for r in runs)
                ax.plot([i - 0.4, i + 0.4], [rand, rand], color="tab:blue", lw=2, label="random policy" if i == 0 else None)
        ax.set_xticks(range(len(bars)), [b[0] for b in bars], rotation=20, ha="right", fontsize=8)
        ax.set_ylabel(label)
        if row == 0:
            ax.set_title(f"{title}: 3 seeds (dots), mean (bar)")
            ax.legend(loc="upper left", fontsize=8)
fig.tight_layout()
fig.savefig(out, dpi=90)
