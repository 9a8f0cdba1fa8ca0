"""The published references of the pixel grid, as a CSV for `report.py --published`.

    python benchmark/drq_published.py --drq-dir /path/to/drq --env-id cartpole-swingup --max-frames 112000 \
        --out benchmark/results/pixels-100k/published.csv

Two references, read, not run: DrQ's own curve (denisyarats/drq, `data/dmc_planet_bench.csv`, agent DrQ: its
evaluations at every frame count all its seeds reached, mean and population std over the seeds; batch 512), and the
ERL-TD paper's Table 1 at 100k frames (DrQ and ERL-TD (DrQ), mean ± std over 10 runs). The CSV holds only the numbers
that are plotted, each row with its source.
"""

import argparse
import csv
import os
import subprocess
import sys
from collections import defaultdict

import numpy as np

# ERL-TD paper (AAAI 2024), Table 1, "100K step" rows: (mean, std) over 10 runs
PAPER_TABLE_1_100K = {
    "cartpole-swingup": {"DrQ": (759, 92), "ERL-TD (DrQ)": (789, 13)},
    "finger-spin": {"DrQ": (901, 104), "ERL-TD (DrQ)": (907, 53)},
    "reacher-easy": {"DrQ": (601, 213), "ERL-TD (DrQ)": (983, 14)},
    "cheetah-run": {"DrQ": (344, 67), "ERL-TD (DrQ)": (421, 53)},
    "walker-walk": {"DrQ": (612, 164), "ERL-TD (DrQ)": (475, 54)},
    "ball_in_cup-catch": {"DrQ": (913, 53), "ERL-TD (DrQ)": (972, 27)},
}
FIELDS = ("env", "label", "frames", "mean", "std", "seeds", "source")


def drq_curve(data_path, env_id, max_frames):
    """DrQ's rows for one task: {frames: [returns of its seeds]} at the frame counts every seed reached."""
    their_env = env_id.replace("-", "_")  # cartpole-swingup -> cartpole_swingup (ball_in_cup-catch keeps its _)
    by_frame = defaultdict(dict)
    with open(data_path, newline="") as f:
        for row in csv.DictReader(f):
            if row["agent"] == "DrQ" and row["env"] == their_env and int(row["step"]) <= max_frames:
                by_frame[int(row["step"])][row["seed"]] = float(row["episode_reward"])
    seeds = set.union(*(set(v) for v in by_frame.values())) if by_frame else set()
    return {frame: [returns[s] for s in sorted(seeds)] for frame, returns in sorted(by_frame.items()) if set(returns) == seeds}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--drq-dir", required=True, help="a checkout of denisyarats/drq (its data/ folder)")
    parser.add_argument("--env-id", default="cartpole-swingup", help="our DMC id, domain-task")
    parser.add_argument("--max-frames", type=int, default=112_000, help="DrQ's points up to this frame count")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    data_path = os.path.join(args.drq_dir, "data", "dmc_planet_bench.csv")
    if not os.path.isfile(data_path):
        parser.error(f"--drq-dir {args.drq_dir} holds no data/dmc_planet_bench.csv: give a checkout of denisyarats/drq")
    try:
        commit = subprocess.run(
            ["git", "-C", args.drq_dir, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown commit"
    curve = drq_curve(data_path, args.env_id, args.max_frames)
    paper = PAPER_TABLE_1_100K.get(args.env_id)
    if not curve and not paper:
        parser.error(f"--env-id {args.env_id}: neither DrQ's data nor the paper's Table 1 has it")
    source = (
        f"denisyarats/drq {commit}, data/dmc_planet_bench.csv (agent DrQ; batch 512, which their config.yaml "
        f"names for the paper's results)"
    )
    rows = [
        {
            "env": args.env_id,
            "label": "DrQ, their data",
            "frames": frame,
            "mean": round(float(np.mean(v)), 1),
            "std": round(float(np.std(v)), 1),
            "seeds": len(v),
            "source": source,
        }
        for frame, v in curve.items()
    ]
    rows += [
        {
            "env": args.env_id,
            "label": f"{label}, paper Table 1",
            "frames": 100_000,
            "mean": mean,
            "std": std,
            "seeds": 10,
            "source": "ERL-TD paper (AAAI 2024), Table 1, 100K step",
        }
        for label, (mean, std) in (paper or {}).items()
    ]
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    print(
        f"wrote {args.out}: {len(curve)} DrQ points ({len(next(iter(curve.values()), []))} seeds), "
        f"{len(paper or {})} paper entries"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
