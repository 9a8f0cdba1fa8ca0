"""Turn TensorBoard runs into the paper's figures and tables.

    python benchmark/report.py benchmark/out/grid --frames 10000 20000 30000

Finds every TensorBoard run below the given folders (any depth; a run's name is the scripts'
`<env>__<variant>__<seed>__<time>`, the variant being the `--exp-name` that benchmark/run.py sets) and writes to
`--out` (default: the first folder):
  curves.png   learning curves, one panel per env, mean and +/- std shading over seeds per variant, x in frames
               (paper Fig. 6 style);
  table.md     mean +/- std of `--tag` (eval/return) at the chosen frame counts per env and variant (paper
               Table 1 style), then frames/s per variant (the runs' last `charts/SPS`).
Runs without events, without the tag, or too short for a frame count are listed as skipped, with the reason.
A seed's value at a frame count is its curve linearly interpolated there (evaluations land on the first frame at or
past each multiple of --eval-freq, a few frames late when the population steps together).
"""
import argparse
import os
import sys
from collections import defaultdict

import numpy as np


def find_runs(folders):
    """Every folder holding a TensorBoard event file, with (env, variant, seed) parsed from its name."""
    runs, skipped = [], []
    for root in folders:
        for folder, _, names in os.walk(root):
            if not any(n.startswith("events.out.tfevents") for n in names):
                has_events_below = any(n.startswith("events.out.tfevents") for _, _, ns in os.walk(folder) for n in ns)
                if not has_events_below and (len(os.path.basename(folder).split("__")) >= 4 or "log.txt" in names):
                    skipped.append((folder, "no event file" + (" (see its log.txt)" if "log.txt" in names else "")))
                continue
            parts = os.path.basename(folder).split("__")
            if len(parts) < 3 or not parts[2].lstrip("-").isdigit():
                skipped.append((folder, "name is not <env>__<variant>__<seed>__<time>"))
                continue
            runs.append({"path": folder, "env": parts[0], "variant": parts[1], "seed": int(parts[2])})
    return runs, skipped


def load_scalars(path, tags):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(path, size_guidance={"scalars": 0})
    events.Reload()
    available = set(events.Tags().get("scalars", []))
    return {tag: (np.array([e.step for e in events.Scalars(tag)], dtype=float),
                  np.array([e.value for e in events.Scalars(tag)], dtype=float)) for tag in tags if tag in available}


def collect(folders, tag, frames, window=0):
    """Load the runs; returns ({(env, variant): [run, ...]}, skipped [(path, reason)])."""
    runs, skipped = find_runs(folders)
    groups = defaultdict(list)
    for run in runs:
        scalars = load_scalars(run["path"], [tag, "charts/SPS"])
        if tag not in scalars:
            skipped.append((run["path"], f"no {tag} scalars"))
            continue
        steps, values = scalars[tag]
        order = np.argsort(steps, kind="stable")
        run["steps"], run["values"] = steps[order], values[order]
        if len(run["steps"]) < 2:
            skipped.append((run["path"], f"too short: {len(run['steps'])} {tag} point(s)"))
            continue
        if "charts/SPS" in scalars:
            run["sps"] = float(scalars["charts/SPS"][1][-1])
        groups[(run["env"], run["variant"])].append(run)
    for (env, variant), members in groups.items():
        for f in frames:
            for run in members:
                if value_at(run, f, window) is None:
                    skipped.append((run["path"], f"too short for {f} frames (last {tag} at {int(run['steps'][-1])})"))
    return groups, skipped


def value_at(run, frame, window=0):
    """A seed's value at `frame`: its curve interpolated there, or with `window` > 0 the mean of its points in
    (frame - window, frame] (training episode returns, one point per episode, are too noisy to read one by one)."""
    if (run["steps"][-1] <= frame - window) if window > 0 else (run["steps"][-1] < frame):
        return None
    if window > 0:
        inside = (run["steps"] > frame - window) & (run["steps"] <= frame)
        if inside.any():
            return float(run["values"][inside].mean())
    return float(np.interp(frame, run["steps"], run["values"]))


def score_table(groups, frames, tag, window=0, digits=1):
    lines = [f"| env | variant | seeds | " + " | ".join(f"{f:,} frames" for f in frames) + " |",
             "|-|-|-|" + "-|" * len(frames)]
    for (env, variant), members in sorted(groups.items()):
        cells = []
        for f in frames:
            values = [v for v in (value_at(run, f, window) for run in members) if v is not None]
            cells.append(f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f} (n={len(values)})" if values
                         else "—")
        lines.append(f"| {env} | {variant} | {len(members)} | " + " | ".join(cells) + " |")
    how = f", each seed's mean over the {window:,} frames up to each column" if window else ""
    return [f"Mean ± std over seeds of `{tag}` (population std, n seeds{how})", ""] + lines


def speed_table(groups):
    lines = ["| env | variant | frames/s (mean ± std over seeds, whole run) |", "|-|-|-|"]
    for (env, variant), members in sorted(groups.items()):
        sps = [run["sps"] for run in members if "sps" in run]
        lines.append(f"| {env} | {variant} | {np.mean(sps):.1f} ± {np.std(sps):.1f} |" if sps
                     else f"| {env} | {variant} | — |")
    return lines


def plot_curves(groups, path, tag):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({env for env, _ in groups})
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for (e, variant), members in sorted(groups.items()):
            if e != env:
                continue
            # at every frame, the seeds whose runs reach it (a shorter seed drops out instead of cutting the curve)
            grid = np.unique(np.concatenate([run["steps"] for run in members]))
            curves = np.stack([np.where(grid <= run["steps"][-1], np.interp(grid, run["steps"], run["values"]), np.nan)
                               for run in members])
            mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
            ax.plot(grid, mean, label=f"{variant} (n={len(members)} seeds)")
            ax.fill_between(grid, mean - std, mean + std, alpha=0.25)
        ax.set_title(env)
        ax.set_xlabel("frames")
        ax.set_ylabel(tag)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", help="folders to search for TensorBoard runs")
    parser.add_argument("--frames", nargs="+", type=int, default=[100_000, 500_000], help="frame counts of the table")
    parser.add_argument("--tag", default="eval/return")
    parser.add_argument("--window", type=int, default=0,
                        help="average each seed's points over this many frames up to each column (0: interpolate)")
    parser.add_argument("--digits", type=int, default=1, help="decimals in the table (e.g. 3 for losses/alpha)")
    parser.add_argument("--out", help="where curves.png and table.md go (default: the first folder)")
    args = parser.parse_args(argv)
    out = args.out or args.folders[0]
    groups, skipped = collect(args.folders, args.tag, args.frames, args.window)
    for path, reason in skipped:
        print(f"skipped {path}: {reason}")
    if not groups:
        print(f"no usable runs below {', '.join(args.folders)}", file=sys.stderr)
        return 1
    os.makedirs(out, exist_ok=True)
    plot_curves(groups, os.path.join(out, "curves.png"), args.tag)
    text = "\n".join(score_table(groups, args.frames, args.tag, args.window, args.digits) + [""] + speed_table(groups)
                     + ([""] + ["Skipped:"] + [f"- {p}: {r}" for p, r in skipped] if skipped else []))
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    print(f"wrote {os.path.join(out, 'curves.png')} and {os.path.join(out, 'table.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
