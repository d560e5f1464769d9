"""The table and figure of a task experiment (scripts/tasks.sh): per learner (flat SAC, a
manager on layer 1, on layer 2) and seed, the success rate at every evaluation, the final one,
the env steps to a success rate of 0.5 and (nav, maze: a sparse reward of 1 on arrival) how
many training episodes reached the goal; the success rate against env steps as an SVG, each
seed thin and the mean over seeds bold (plain SVG, no plotting library; default
docs/figures/task-WHICH-success.svg). ant-multi is judged by its return (2.5 a goal, four
goals), not its success rate (all four reached): the table and figure show the evaluation
return (docs/figures/task-ant-multi-return.svg). RESULTS_DIR holds WHICH-LEARNER-seedN/
directories with a run's metrics.csv and summary.json (scripts/tasks.sh keeps them in
docs/results/tasks).

usage: python3 scripts/task_table.py RESULTS_DIR nav|maze|fetch|ant-multi|ant-goal|cheetah-goal [FIGURE]
"""
import csv
import json
import pathlib
import statistics
import sys

# "1-bootstrap": FetchPush's first managers, which bootstrapped through the time limit.
# "1-goal": a manager on layer 1 that sees only the goal (task.observe = "goal"); "1-far":
# cheetah-goal's manager on configs/half-cheetah-metra-far.toml's skills.
LEARNERS = [("flat", "flat SAC"), ("flat-her", "flat SAC + HER"), ("1", "manager on layer 1"),
            ("1-goal", "manager on layer 1, goal only"), ("2", "manager on layer 2"),
            ("1-bootstrap", "manager on layer 1, bootstrapped"),
            ("1-far", "manager on layer 1, longer-reaching skills")]
COLOURS = {"flat": "#555555", "flat-her": "#9467bd", "1": "#1f77b4", "1-goal": "#ff7f0e",
           "2": "#d62728", "1-bootstrap": "#2ca02c", "1-far": "#17becf"}
# The experiments judged by their evaluation return, and the return's axis.
RETURN_AXIS = {"ant-multi": 10.0}


def runs(out, which, how, metric):
    found = []
    for d in sorted(out.glob(f"{which}-{how}-seed*")):
        if not (d / "summary.json").exists():
            continue
        with open(d / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        summary = json.loads((d / "summary.json").read_text())
        seed = summary["seed"]
        curve = [(int(r["env_steps"]), float(r[metric])) for r in rows]
        # Each row's train_return is the mean over its finished episodes; with a reward of 1
        # on arrival and nothing else, times their count it is how many arrived.
        arrived = sum(round(float(r["train_return"] or 0) * int(r["train_episodes"])) for r in rows)
        episodes = sum(int(r["train_episodes"]) for r in rows)
        found.append((seed, curve, summary, (arrived, episodes)))
    return found


def svg(curves, seeds, path, title, ymax=1.0):
    w, h, left, top, pw, ph = 640, 400, 60, 30, 540, 300
    xmax = max((x for c in curves.values() for x, _ in c), default=1)
    # Curves that coincide (all zeros) are told apart by a small vertical offset per learner.
    nudge = {how: 2 * k for k, (how, _) in enumerate(LEARNERS)}
    px = lambda x: left + pw * x / xmax
    py = lambda y: top + ph * (1 - y / ymax)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">',
             f'<rect width="{w}" height="{h}" fill="white"/>',
             f'<text x="{left}" y="18">{title}</text>',
             f'<line x1="{left}" y1="{top + ph}" x2="{left + pw}" y2="{top + ph}" stroke="black"/>',
             f'<line x1="{left}" y1="{top}" x2="{left}" y2="{top + ph}" stroke="black"/>']
    for y in (0.0, ymax / 2, ymax):
        parts.append(f'<text x="{left - 30}" y="{py(y) + 4}">{y:.1f}</text>')
    for i in range(5):
        x = xmax * i / 4
        parts.append(f'<text x="{px(x) - 15}" y="{top + ph + 16}">{int(x):,}</text>')
    parts.append(f'<text x="{left + pw / 2 - 30}" y="{top + ph + 34}">env steps</text>')
    drawn = 0
    for how, name in LEARNERS:
        c = curves.get(how)
        if not c:
            continue
        line = lambda c, width, opacity: (
            f'<polyline points="{" ".join(f"{px(x):.1f},{py(y) - nudge[how]:.1f}" for x, y in c)}" '
            f'fill="none" stroke="{COLOURS[how]}" stroke-width="{width}" stroke-opacity="{opacity}"/>')
        parts += [line(s, 1, 0.35) for s in seeds.get(how, [])]
        parts.append(line(c, 2.5, 1))
        parts.append(f'<text x="{left + 10}" y="{top + 16 + 16 * drawn}" fill="{COLOURS[how]}">{name} ({len(seeds[how])} seeds)</text>')
        drawn += 1
    parts.append("</svg>")
    path.write_text("\n".join(parts) + "\n")


def main():
    out, which = pathlib.Path(sys.argv[1]), sys.argv[2]
    by_return = which in RETURN_AXIS
    metric, label = ("return", "return") if by_return else ("success_rate", "success rate")
    final_key = "final_return" if by_return else "final_success_rate"
    default = f"docs/figures/task-{which}-{'return' if by_return else 'success'}.svg"
    path = pathlib.Path(sys.argv[3] if len(sys.argv) > 3 else default)
    arrivals = which in ("nav", "maze")
    print(f"| learner | seed | {label} at each evaluation | final | env steps to a success rate of 0.5 |"
          + (" training episodes that arrived |" if arrivals else ""))
    print("| --- | --- | --- | --- | --- |" + (" --- |" if arrivals else ""))
    means, seeds = {}, {}
    for how, name in LEARNERS:
        found = runs(out, which, how, metric)
        for seed, curve, summary, (arrived, episodes) in found:
            rates = " ".join(f"{y:.2g}" for _, y in curve)
            to50 = summary["env_steps_to_success_50"]
            print(f"| {name} | {seed} | {rates} | {summary[final_key]:.2f} | "
                  f"{'-' if to50 is None else f'{to50:,}'} |"
                  + (f" {arrived} of {episodes} |" if arrivals else ""))
        if found:
            steps = [x for x, _ in found[0][1]]
            means[how] = [(x, statistics.fmean(c[1][i][1] for c in found))
                          for i, x in enumerate(steps)]
            seeds[how] = [c for _, c, _, _ in found]
            final = [s[final_key] for _, _, s, _ in found]
            print(f"| {name} | mean | | {statistics.fmean(final):.2f} | |" + (" |" if arrivals else ""))
    svg(means, seeds, path, f"{which}: {label} against env steps (each seed thin, mean bold)",
        RETURN_AXIS.get(which, 1.0))
    print(f"\nfigure: {path}")


if __name__ == "__main__":
    main()
