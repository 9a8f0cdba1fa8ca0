"""Frames per second of erltd_continuous.py in its learning phase, for three configurations run one after another
on the same machine, optionally beside CleanRL's sac_continuous_action.py as the reference:

  (a) ERL-TD defaults with --critic-hidden 256 --critic-layers 2
  (b) SAC mode: (a) with --pop-size 0 --num-q 2 --backup min
  (c) REDQ mode: (a) with --num-q 10 --backup redq

Each run plays --learning-starts random frames, then a window of --window frames of learning; frames/s is measured
over that window only (evaluation is off). Rounds are interleaved (a, b, c, CleanRL, a, b, c, ...) so that machine
noise hits every configuration alike; the table reports the median over rounds, and each ratio per round and
its median over rounds.

    python benchmark/speed.py --rounds 2
    python benchmark/speed.py --cleanrl-python /path/venv/bin/python --cleanrl-script /path/cleanrl/sac_continuous_action.py

    python benchmark/speed.py --with-compile --against /path/to/old/checkout   # --compile before and after a change
    python benchmark/speed.py --with-compile --against /path/to/old/checkout --only d d0 --rounds 5   # that pair only

    python benchmark/speed.py --pixels   # erltd_drq_pixels.py: ERL-TD(DrQ) against DrQ mode, and rendering
    python benchmark/speed.py --pixels --drq-python ~/drq-venv/bin/python --drq-dir ~/src/drq --pixel-window 2000

adds DrQ's own code (denisyarats/drq through benchmark/drq_compat.py) as the pixel reference: our DrQ mode and their
code, both at MuJoCo's default rendering (their code has no --fast-render), over the same learning window after the
same 1000 random agent steps. Their frames/s comes from their own train.csv: the frames of the learning episodes
over those episodes' durations (their timer runs from one episode's end to the next), so the window is whole
episodes (1,000 frames each on DMC).

CleanRL's script needs gymnasium 0.29.1 (its own virtual environment); it is never part of this repository. Its
frames/s over the same window is recovered from the cumulative "SPS:" lines it prints every 100 frames.

    python benchmark/speed.py --flops [--cleanrl-python ... --cleanrl-script ...]   # [--pixels]

runs every configuration once more under benchmark/count_flops.py (torch's FlopCounterMode: matrix products and
convolutions, forward and backward) over the same window, and reports the arithmetic per learning frame and the
frames/s ratio that arithmetic alone would allow (the reference's FLOPs per frame over a configuration's): the
ceiling of a ratio if both ran their arithmetic equally fast and had no other cost.
"""

import argparse
import csv
import datetime
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIZE = ["--critic-hidden", "256", "--critic-layers", "2"]
CONFIGS = {
    "(a) ERL-TD": SIZE,
    "(b) SAC mode": SIZE + ["--pop-size", "0", "--num-q", "2", "--backup", "min"],
    "(c) REDQ mode": SIZE + ["--num-q", "10", "--backup", "redq"],
}


def write_table(lines, out: str) -> None:
    """Print the table and write it to `out`."""
    text = "\n".join(lines)
    print(text)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        f.write(text + "\n")


COUNT_FLOPS = os.path.join(ROOT, "benchmark", "count_flops.py")


def counts_of(stdout: str, frames: int = 1) -> dict:
    """The FLOPs and dispatched ops that benchmark/count_flops.py printed after the script's own output, per frame."""
    counts = json.loads(next(line for line in stdout.splitlines() if line.startswith("flops "))[len("flops ") :])
    return {"flops": counts["total"] / frames, "ops": counts["ops"] / frames}


def run_ours(flags, env_id, learning_starts, window, seed, copies=1, cuda=False, flops=False, checkout=ROOT):
    """Learning-phase frames/s of erltd_continuous.py (of `checkout`, this one by default); with `copies` > 1, that many
    identical runs side by side (a loaded machine, as a grid of two jobs), and their mean. With `flops`: one run's FLOPs
    and ops per learning frame instead (the random phase does no matrix product and few ops)."""
    cmd = [
        sys.executable,
        "-W",
        "ignore",
        *([COUNT_FLOPS] if flops else []),
        os.path.join(checkout, "erltd_continuous.py"),
        "--env-id",
        env_id,
        "--seed",
        str(seed),
        "--learning-starts",
        str(learning_starts),
        "--total-timesteps",
        str(learning_starts + window),
        "--eval-freq",
        "0",
        "--eval-episodes",
        "1",
        "--bias-eval-freq",
        "0",
        "--print-freq",
        "0",
        "--checkpoint-freq",
        "0",
        "--log-dir",
        os.path.join(ROOT, "benchmark", "out", "runs"),
        "--cuda" if cuda else "--no-cuda",
        *flags,
    ]
    runs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=checkout) for _ in range(copies)
    ]
    sps = []
    for run in runs:
        out, err = run.communicate()
        if run.returncode:
            raise RuntimeError(f"{' '.join(cmd)} failed: {err.strip()[-500:]}")
        if flops:
            return counts_of(out, window)
        summary = json.loads(next(line for line in out.splitlines() if line.startswith("summary "))[len("summary ") :])
        sps.append(summary["learning_sps"])
    return statistics.mean(sps)


THREAD_SIZES = {"256x2": SIZE, "3x512": []}  # critics: the CPU choice and the script's default


def threads_main(args):
    """--threads 0 (torch's default), 1 and 2, at two critic sizes, alone and as two jobs side by side."""
    results = {}
    for round_ in range(args.rounds):
        for size in args.thread_sizes:
            flags = THREAD_SIZES[size]
            for copies in args.thread_jobs:
                for threads in (0, 1, 2):
                    sps = run_ours(
                        flags + ["--threads", str(threads)], args.env_id, args.learning_starts, args.window, args.seed, copies
                    )
                    results.setdefault((size, copies, threads), []).append(sps)
                    print(f"round {round_ + 1}: {size}, {copies} job(s), --threads {threads}: {sps:.1f} frames/s", flush=True)
    lines = [
        f"{args.env_id} ERL-TD, {args.window} learning frames after {args.learning_starts} random ones, "
        f"{args.rounds} round(s), median learning frames/s per job; {datetime.date.today()}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "",
        "| critics | jobs at once | --threads 0 (torch default) | --threads 1 | --threads 2 |",
        "|-|-|-|-|-|",
    ]
    for size in args.thread_sizes:
        for copies in args.thread_jobs:
            cells = [f"{statistics.median(results[(size, copies, t)]):.1f}" for t in (0, 1, 2)]
            lines.append(f"| {size} | {copies} | " + " | ".join(cells) + " |")
    write_table(lines, args.out)


PIXEL_CONFIGS = {
    "(p1) ERL-TD(DrQ)": [],
    "(p2) DrQ mode": ["--pop-size", "0", "--num-q", "2", "--backup", "min"],
}


PIXEL_REFERENCE = {"(p3) DrQ mode, default rendering": PIXEL_CONFIGS["(p2) DrQ mode"]}  # with --drq-dir


def run_pixels(flags, env_id, batch_size, window, seed, threads=1, flops=False, fast_render=True):
    """Learning-phase frames/s of erltd_drq_pixels.py (--fast-render unless told) after DrQ's 1000 random agent
    steps; with `flops`, its FLOPs and ops per learning frame instead."""
    cmd = [
        sys.executable,
        "-W",
        "ignore",
        os.path.join(ROOT, "erltd_drq_pixels.py"),
        "--env-id",
        env_id,
        "--seed",
        str(seed),
        "--batch-size",
        str(batch_size),
        *(["--fast-render"] if fast_render else []),
        "--eval-freq",
        "0",
        "--eval-episodes",
        "1",
        "--print-freq",
        "0",
        "--bias-eval-freq",
        "0",
        "--checkpoint-freq",
        "0",
        "--threads",
        str(threads),
        "--log-dir",
        os.path.join(ROOT, "benchmark", "out", "runs"),
        *flags,
    ]
    probe = subprocess.run(cmd + ["--total-timesteps", "1"], capture_output=True, text=True, check=True, cwd=ROOT)
    summary = json.loads(next(l for l in probe.stdout.splitlines() if l.startswith("summary "))[len("summary ") :])
    learning_starts = 1000 * summary["action_repeat"]
    if flops:
        cmd = cmd[:3] + [COUNT_FLOPS] + cmd[3:]
    out = subprocess.run(
        cmd + ["--total-timesteps", str(learning_starts + window)], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout
    if flops:
        return counts_of(out, window)
    summary = json.loads(next(l for l in out.splitlines() if l.startswith("summary "))[len("summary ") :])
    return summary["learning_sps"]


def action_repeat_of(env_id) -> int:
    sys.path.insert(0, ROOT)
    import erltd_drq_pixels

    return erltd_drq_pixels.DMCPixels(env_id, seed=0).action_repeat  # the pixel script's own default repeat


def learning_frames_per_second(train_csv: str, seed_frames: int, end_frame: int) -> float:
    """DrQ's code's learning-phase frames/s from its train.csv: a row is an episode's end at `step` (frames) with the
    episode's `duration` (seconds). Their logger writes only the episodes that end past the `seed_frames` random ones,
    and with PlaNet's action repeats the random phase ends at an episode's end: the first row's episode starts at
    `seed_frames`, each next one where the row before ended. The rows must reach `end_frame`, the window's end: a
    log that stops short would time a shorter window than ours."""
    with open(train_csv) as f:
        rows = sorted((float(r["step"]), float(r["duration"])) for r in csv.DictReader(f))
    if not rows:
        raise RuntimeError(f"{train_csv}: no learning episode after frame {seed_frames}")
    if rows[-1][0] != end_frame:
        raise RuntimeError(
            f"{train_csv}: its learning episodes end at frame {rows[-1][0]:.0f}, not at the window's end {end_frame}"
        )
    return (rows[-1][0] - seed_frames) / sum(duration for _, duration in rows)


def run_drq(python, drq_dir, env_id, batch_size, window, seed, threads=1):
    """Learning-phase frames/s of DrQ's code through benchmark/drq_compat.py: the same 1000 random agent steps and
    `window` learning frames as run_pixels, no evaluation but their own at step 0 (before the window), no
    checkpoint, in a temporary folder."""
    repeat = action_repeat_of(env_id)
    # their loop writes an episode's row when the next episode starts: one agent step past the window writes its last
    seed_frames, total = 1000 * repeat, 1000 * repeat + window + repeat
    os.makedirs(os.path.join(ROOT, "benchmark", "out"), exist_ok=True)  # a fresh clone has no out folder yet
    work = tempfile.mkdtemp(prefix="drq-speed-", dir=os.path.join(ROOT, "benchmark", "out"))
    try:
        cmd = [
            python,
            os.path.join(ROOT, "benchmark", "drq_compat.py"),
            "--drq-dir",
            drq_dir,
            "--env-id",
            env_id,
            "--seed",
            str(seed),
            "--total-timesteps",
            str(total),
            "--action-repeat",
            str(repeat),
            "--batch-size",
            str(batch_size),
            "--eval-freq",
            str((total // repeat + 1) * repeat),
            "--eval-episodes",
            "1",
            "--checkpoint-freq",
            "0",
            "--threads",
            str(threads),
            "--work-dir",
            os.path.join(work, "drq_workspace"),
            "--log-dir",
            os.path.join(work, "runs"),
        ]
        subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=work)
        return learning_frames_per_second(os.path.join(work, "drq_workspace", "train.csv"), seed_frames, seed_frames + window)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def render_ms(env_id, fast, frames=200):
    sys.path.insert(0, ROOT)
    import time

    import erltd_drq_pixels

    env = erltd_drq_pixels.DMCPixels(env_id, seed=0, fast_render=fast)
    env.reset()
    start = time.perf_counter()
    for _ in range(frames):
        env.render()
    return (time.perf_counter() - start) / frames * 1000


def run_cleanrl(python, script, env_id, learning_starts, window, seed, threads=1, cuda=False, flops=False):
    """CleanRL's frames/s over the window (or, with `flops`, its FLOPs and ops per learning frame)."""
    cmd = [
        python,
        *([COUNT_FLOPS] if flops else []),
        script,
        "--env-id",
        env_id,
        "--seed",
        str(seed),
        "--learning-starts",
        str(learning_starts),
        "--total-timesteps",
        str(learning_starts + window),
        "--cuda" if cuda else "--no-cuda",
    ]
    env = dict(
        os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.abspath(script))), OMP_NUM_THREADS=str(threads)
    )  # torch's CPU threads, as --threads for ours
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=os.path.dirname(script), env=env).stdout
    if flops:
        return counts_of(out, window)
    sps = [int(v) for v in re.findall(r"^SPS: (\d+)", out, flags=re.M)]
    # the k-th line is printed at frame learning_starts + 100 k with SPS = frames / seconds since the start
    steps = [learning_starts + 100 * (k + 1) for k in range(len(sps))]
    (s0, v0), (s1, v1) = (steps[0], sps[0]), (steps[-1], sps[-1])
    return (s1 - s0) / (s1 / v1 - s0 / v0)


def gpu_name() -> str:
    import torch

    return torch.cuda.get_device_name(0)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="Hopper-v4")
    parser.add_argument("--learning-starts", type=int, default=5000, help="random frames before the window")
    parser.add_argument("--window", type=int, default=3000, help="learning frames measured")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cleanrl-python", help="python of a venv with CleanRL's dependencies (gymnasium 0.29.1)")
    parser.add_argument("--cleanrl-script", help="path of CleanRL's cleanrl/sac_continuous_action.py")
    parser.add_argument("--out", default=os.path.join(ROOT, "benchmark", "out", "speed.md"))
    parser.add_argument("--pixels", action="store_true", help="time erltd_drq_pixels.py instead (and rendering)")
    parser.add_argument("--pixel-env-id", default="cartpole-swingup")
    parser.add_argument("--pixel-batch-size", type=int, default=32)
    parser.add_argument("--pixel-window", type=int, default=800, help="learning frames measured (env frames)")
    parser.add_argument("--drq-python", help="with --pixels: python of DrQ's venv (benchmark/drq_compat.py)")
    parser.add_argument("--drq-dir", help="with --pixels: a checkout of denisyarats/drq, timed as the reference")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads of every run (ours: --threads; CleanRL: OMP_NUM_THREADS)"
    )
    parser.add_argument("--cuda", action="store_true", help="run everything on the GPU (CleanRL too)")
    parser.add_argument("--with-compile", action="store_true", help="add (d): (a) with --compile")
    parser.add_argument(
        "--only",
        nargs="+",
        metavar="KEY",
        help="run only these configurations, by their key: a b c d d0 (CleanRL runs if given); with "
        "--pixels: p1 p2, and p3 r with --drq-dir",
    )
    parser.add_argument(
        "--against",
        metavar="DIR",
        help="with --with-compile, add (d0): (d) run by DIR's erltd_continuous.py (another checkout: "
        "the code before a change), interleaved in the same rounds",
    )
    parser.add_argument(
        "--threads-table",
        action="store_true",
        help="frames/s at --threads 0/1/2 for 256x2 and 3x512 critics, alone and two jobs at once",
    )
    parser.add_argument(
        "--thread-sizes",
        nargs="+",
        choices=list(THREAD_SIZES),
        default=list(THREAD_SIZES),
        help="the critic sizes of --threads-table",
    )
    parser.add_argument(
        "--flops", action="store_true", help="count each configuration's FLOPs per learning frame (one run each, no timing)"
    )
    parser.add_argument(
        "--thread-jobs",
        nargs="+",
        type=int,
        choices=[1, 2],
        default=[1, 2],
        help="--threads-table alone (1) and/or two identical jobs side by side (2)",
    )
    args = parser.parse_args()
    if bool(args.cleanrl_python) != bool(args.cleanrl_script):
        parser.error("--cleanrl-python and --cleanrl-script go together")
    if args.against and not (args.with_compile and os.path.isfile(os.path.join(args.against, "erltd_continuous.py"))):
        parser.error("--against DIR goes with --with-compile, and DIR must be a checkout holding erltd_continuous.py")
    if (
        bool(args.drq_python) != bool(args.drq_dir)
        or args.drq_dir
        and not (args.pixels and os.path.isfile(os.path.join(args.drq_dir, "train.py")) and args.pixel_window % 1000 == 0)
    ):
        parser.error(
            "--drq-python and --drq-dir go together, with --pixels and a --pixel-window of whole episodes "
            "(a multiple of 1000 frames); --drq-dir must be a checkout of denisyarats/drq"
        )
    if args.flops:
        return flops_main(args)
    if args.pixels:
        return pixel_main(args, parser)
    if args.threads_table:
        return threads_main(args)
    if args.cuda:
        import torch

        if not torch.cuda.is_available():
            parser.error("--cuda: torch sees no CUDA GPU on this machine")
    configs = {name: flags + ["--threads", str(args.threads)] for name, flags in CONFIGS.items()}
    if args.with_compile:
        configs["(d) ERL-TD --compile"] = configs["(a) ERL-TD"] + ["--compile"]
    checkouts = {name: ROOT for name in configs}
    if args.against:
        configs["(d0) (d) from --against"] = configs["(d) ERL-TD --compile"]
        checkouts["(d0) (d) from --against"] = os.path.abspath(args.against)
    if args.only:
        unknown = set(args.only) - {name[1 : name.index(")")] for name in configs}
        if unknown:
            parser.error(
                f"--only {' '.join(sorted(unknown))}: no such configuration here (a b c, d with "
                f"--with-compile, d0 with --against)"
            )
        configs = {name: flags for name, flags in configs.items() if name[1 : name.index(")")] in args.only}
    results = {name: [] for name in configs}
    if args.cleanrl_script:
        results["CleanRL SAC"] = []
    for round_ in range(args.rounds):
        for name, flags in configs.items():
            results[name].append(
                run_ours(
                    flags, args.env_id, args.learning_starts, args.window, args.seed, cuda=args.cuda, checkout=checkouts[name]
                )
            )
            print(f"round {round_ + 1}: {name}: {results[name][-1]:.1f} frames/s", flush=True)
        if args.cleanrl_script:
            results["CleanRL SAC"].append(
                run_cleanrl(
                    args.cleanrl_python,
                    args.cleanrl_script,
                    args.env_id,
                    args.learning_starts,
                    args.window,
                    args.seed,
                    args.threads,
                    args.cuda,
                )
            )
            print(f"round {round_ + 1}: CleanRL SAC: {results['CleanRL SAC'][-1]:.1f} frames/s", flush=True)

    median = {name: statistics.median(v) for name, v in results.items()}
    lines = [
        f"{args.env_id}, {args.window} learning frames after {args.learning_starts} random ones, "
        f"{args.rounds} round(s), median frames/s; {datetime.date.today()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, {args.threads} torch thread(s) per run, "
        f"{'CUDA: ' + gpu_name() if args.cuda else 'CPU'}",
        "",
        "| configuration | frames/s | per round |",
        "|-|-|-|",
    ]
    for name, value in median.items():
        lines.append(f"| {name} | {value:.1f} | {', '.join(f'{v:.1f}' for v in results[name])} |")
    lines += ["", "| ratio | median over rounds | per round |", "|-|-|-|"]
    for label, top, bottom in [
        ("(a) / CleanRL SAC", "(a) ERL-TD", "CleanRL SAC"),
        ("(b) / CleanRL SAC", "(b) SAC mode", "CleanRL SAC"),
        ("(a) / (c): how much slower REDQ mode is", "(a) ERL-TD", "(c) REDQ mode"),
        ("(a) / (b): ERL-TD against its SAC mode", "(a) ERL-TD", "(b) SAC mode"),
        ("(d) / (a): what --compile gives", "(d) ERL-TD --compile", "(a) ERL-TD"),
        (f"(d) / (d0): this checkout's --compile against {args.against}'s", "(d) ERL-TD --compile", "(d0) (d) from --against"),
    ]:
        if top in results and bottom in results:  # per round, since the runs of one round share the machine's mood
            per_round = [t / b for t, b in zip(results[top], results[bottom])]
            lines.append(f"| {label} | {statistics.median(per_round):.2f} | {', '.join(f'{r:.2f}' for r in per_round)} |")
    write_table(lines, args.out)


def flops_main(args):
    """FLOPs per learning frame of each configuration over the window, and the frames/s ratios they allow."""
    threads = ["--threads", str(args.threads)]
    if args.pixels:
        per_frame = {
            name: run_pixels(
                flags, args.pixel_env_id, args.pixel_batch_size, args.pixel_window, args.seed, args.threads, flops=True
            )
            for name, flags in PIXEL_CONFIGS.items()
        }
        window = f"{args.pixel_env_id} from pixels, batch {args.pixel_batch_size}, {args.pixel_window} learning frames"
        ceilings = [("(p1) / (p2)", "(p2) DrQ mode", "(p1) ERL-TD(DrQ)")]
    else:
        per_frame = {
            name: run_ours(flags + threads, args.env_id, args.learning_starts, args.window, args.seed, flops=True)
            for name, flags in CONFIGS.items()
        }
        window = f"{args.env_id}, {args.window} learning frames after {args.learning_starts} random ones"
        ceilings = [
            ("(a) / (c): how much slower REDQ mode is", "(c) REDQ mode", "(a) ERL-TD"),
            ("(a) / (b)", "(b) SAC mode", "(a) ERL-TD"),
        ]
        if args.cleanrl_script:
            per_frame["CleanRL SAC"] = run_cleanrl(
                args.cleanrl_python,
                args.cleanrl_script,
                args.env_id,
                args.learning_starts,
                args.window,
                args.seed,
                args.threads,
                flops=True,
            )
            ceilings = [
                ("(a) / CleanRL SAC", "CleanRL SAC", "(a) ERL-TD"),
                ("(b) / CleanRL SAC", "CleanRL SAC", "(b) SAC mode"),
            ] + ceilings
    lines = [
        f"{window}, seed {args.seed}: FLOPs counted by torch's FlopCounterMode (matrix products and "
        f"convolutions, forward and backward); {datetime.date.today()}",
        "",
        "| configuration | MFLOP per learning frame | ops per learning frame |",
        "|-|-|-|",
    ]
    lines += [f"| {name} | {c['flops'] / 1e6:.0f} | {c['ops']:.0f} |" for name, c in per_frame.items()]
    lines += ["", "| frames/s ratio | what the arithmetic allows | ratio of ops |", "|-|-|-|"]
    lines += [
        f"| {name} | {per_frame[top]['flops'] / per_frame[bottom]['flops']:.2f} | "
        f"{per_frame[top]['ops'] / per_frame[bottom]['ops']:.2f} |"
        for name, top, bottom in ceilings
    ]
    write_table(lines, args.out)


DRQ_CODE = "(r) DrQ's code, default rendering"


def pixel_main(args, parser):
    """(p1), (p2) with --fast-render; with --drq-dir, (p3) and DrQ's code (r) at default rendering; rounds
    interleaved, ratios per round; and the time to render a frame either way."""
    configs = {name: (flags, True) for name, flags in PIXEL_CONFIGS.items()}
    if args.drq_dir:
        configs.update({name: (flags, False) for name, flags in PIXEL_REFERENCE.items()}, **{DRQ_CODE: None})
    if args.only:
        keys = {name[1 : name.index(")")]: name for name in configs}
        if set(args.only) - set(keys):
            parser.error(f"--only with --pixels takes {' '.join(keys)} (p3 and r with --drq-dir)")
        configs = {keys[key]: configs[keys[key]] for key in args.only}
    results = {name: [] for name in configs}
    renders = {"default rendering": [], "--fast-render": []}
    for round_ in range(args.rounds):
        for name, config in configs.items():
            if config is None:
                results[name].append(
                    run_drq(
                        args.drq_python,
                        args.drq_dir,
                        args.pixel_env_id,
                        args.pixel_batch_size,
                        args.pixel_window,
                        args.seed,
                        args.threads,
                    )
                )
            else:
                results[name].append(
                    run_pixels(
                        config[0],
                        args.pixel_env_id,
                        args.pixel_batch_size,
                        args.pixel_window,
                        args.seed,
                        args.threads,
                        fast_render=config[1],
                    )
                )
            print(f"round {round_ + 1}: {name}: {results[name][-1]:.2f} frames/s", flush=True)
        for name, fast in (("default rendering", False), ("--fast-render", True)):
            renders[name].append(render_ms(args.pixel_env_id, fast))
            print(f"round {round_ + 1}: {name}: {renders[name][-1]:.1f} ms per 84x84 frame", flush=True)
    fast = ", ".join(name[: name.index(")") + 1] for name, config in configs.items() if config and config[1])
    fast = f"{fast} with --fast-render, " if fast else ""
    lines = [
        f"{args.pixel_env_id} from pixels, batch {args.pixel_batch_size}, {args.pixel_window} learning frames "
        f"after 1000 random agent steps, {fast}seed {args.seed}, {args.threads} torch thread(s), {args.rounds} "
        f"round(s), median; {datetime.date.today()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, MUJOCO_GL={os.environ.get('MUJOCO_GL', 'egl')}",
        "",
        "| configuration | frames/s | per round |",
        "|-|-|-|",
    ]
    for name, values in results.items():
        lines.append(f"| {name} | {statistics.median(values):.2f} | {', '.join(f'{v:.2f}' for v in values)} |")
    for label, top, bottom in [
        ("(p1) / (p2): ERL-TD(DrQ) against DrQ mode, --fast-render", "(p1) ERL-TD(DrQ)", "(p2) DrQ mode"),
        ("(p3) / (r): our DrQ mode against DrQ's code, default rendering", "(p3) DrQ mode, default rendering", DRQ_CODE),
    ]:
        if top in results and bottom in results:
            ratios = [a / b for a, b in zip(results[top], results[bottom])]
            lines.append(f"| {label} | {statistics.median(ratios):.2f} | {', '.join(f'{r:.2f}' for r in ratios)} |")
    lines += ["", "| rendering | ms per frame | per round |", "|-|-|-|"]
    for name, values in renders.items():
        lines.append(f"| {name} | {statistics.median(values):.1f} | {', '.join(f'{v:.1f}' for v in values)} |")
    write_table(lines, args.out)


if __name__ == "__main__":
    main()
