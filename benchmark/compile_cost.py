"""What `--compile` costs and gives on this machine: compilation seconds of the update's shapes, and milliseconds per
update eager against compiled, for the two batch sizes an ERL-TD run uses most (the dynamic batch of the population's
frames, about 33 below 1% of a full buffer, and the RL actor's 256), with 256 x 2 critics and K = 4. From those, the
number of updates (and frames) after which the compilation has paid for itself.

    python benchmark/compile_cost.py --threads 1

With --against DIR, the compiled update of DIR's erltd_continuous.py (another checkout: the code before a change)
runs in the same process, interleaved in blocks with this checkout's, so that the machine's mood hits both alike;
the table gives each one's median ms per update over the blocks and the ratio (this checkout's speed over DIR's).

    python benchmark/compile_cost.py --threads 1 --against /path/to/old/checkout --rounds 10
"""

import argparse
import datetime
import importlib.util
import os
import platform
import statistics
import sys
import time

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import erltd_continuous as erl  # noqa: E402


def learner(compile_: bool, obs_dim=11, act_dim=3, filled=50_000, erl=erl):
    torch.manual_seed(0)
    args = erl.Args(critic_hidden=256, critic_layers=2, compile=compile_)
    buffer = erl.ReplayBuffer(1_000_000, obs_dim, act_dim, args.sigma_history_len, torch.device("cpu"))
    rng = np.random.default_rng(0)
    buffer.add(
        rng.normal(size=(filled, obs_dim)),
        rng.normal(size=(filled, obs_dim)),
        rng.uniform(-1, 1, (filled, act_dim)),
        rng.normal(size=filled),
        np.zeros(filled),
    )
    sac = erl.EnsembleSAC(obs_dim, act_dim, -np.ones(act_dim), np.ones(act_dim), args, buffer, torch.device("cpu"))
    if compile_ and hasattr(erl, "compile_learner"):  # checkouts before 2026-12-17 compiled from below the ruler
        erl.compile_learner(sac)
    return sac


def against(args):
    """This checkout's compiled update against DIR's, interleaved blocks of --updates // --rounds updates."""
    spec = importlib.util.spec_from_file_location("erltd_reference", os.path.join(args.against, "erltd_continuous.py"))
    reference = sys.modules["erltd_reference"] = importlib.util.module_from_spec(spec)  # dataclasses look it up
    spec.loader.exec_module(reference)
    ours, theirs = learner(True), learner(True, erl=reference)
    block = max(args.updates // args.rounds, 1)
    lines = [
        f"compiled update, this checkout against {args.against}; 256 x 2 critics, K = 4; "
        f"{datetime.date.today()}, {platform.machine()}, {os.cpu_count()} cores, {args.threads} torch "
        f"thread(s), torch {torch.__version__}; {args.rounds} interleaved blocks of {block} updates",
        "",
        "| batch | first 2 updates, s: ours / reference | ms/update: ours / reference (median) | speed ratio "
        "(median of blocks) | per block |",
        "|-|-|-|-|-|",
    ]
    for batch in args.batch_sizes:
        first = []
        for sac in (ours, theirs):
            start = time.perf_counter()
            for _ in range(2):
                sac.update(batch)
            first.append(time.perf_counter() - start)
            ms_per_update(sac, batch, 20)  # warm
        times = [(ms_per_update(ours, batch, block), ms_per_update(theirs, batch, block)) for _ in range(args.rounds)]
        ratios = [t / o for o, t in times]
        lines.append(
            f"| {batch} | {first[0]:.1f} / {first[1]:.1f} | {statistics.median(o for o, _ in times):.2f} / "
            f"{statistics.median(t for _, t in times):.2f} | {statistics.median(ratios):.3f} | "
            f"{', '.join(f'{r:.2f}' for r in ratios)} |"
        )
        print(lines[-1], flush=True)
    print("\n".join(lines))


def ms_per_update(sac, batch_size, updates):
    start = time.perf_counter()
    for _ in range(updates):
        sac.update(batch_size)
    return (time.perf_counter() - start) / updates * 1000


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--updates", type=int, default=300, help="timed updates per batch size")
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=[33, 256])
    parser.add_argument("--against", metavar="DIR", help="a checkout whose compiled update is the reference")
    parser.add_argument("--rounds", type=int, default=10, help="--against: interleaved blocks per batch size")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.against:
        if not os.path.isfile(os.path.join(args.against, "erltd_continuous.py")):
            parser.error(f"--against {args.against}: no erltd_continuous.py there; give a checkout of this project")
        return against(args)
    eager, compiled = learner(False), learner(True)
    lines = [
        f"--compile on 256 x 2 critics, K = 4; {datetime.date.today()}, {platform.machine()}, "
        f"{os.cpu_count()} cores, {args.threads} torch thread(s), torch {torch.__version__}",
        "",
        "| batch | first 2 updates, s (compiling the steps if the graph is new) | eager ms/update |"
        " compiled ms/update |"
        " speed-up | updates to pay back |",
        "|-|-|-|-|-|-|",
    ]
    for batch in args.batch_sizes:
        start = time.perf_counter()
        for _ in range(2):  # both steps of the shape: a critic update with the actor's, and one without
            compiled.update(batch)
        compile_s = time.perf_counter() - start
        ms_per_update(eager, batch, 20), ms_per_update(compiled, batch, 20)  # warm
        e, c = ms_per_update(eager, batch, args.updates), ms_per_update(compiled, batch, args.updates)
        payback = f"{compile_s / ((e - c) / 1000):,.0f}" if e > c else "never"
        lines.append(f"| {batch} | {compile_s:.1f} | {e:.2f} | {c:.2f} | {e / c:.2f} | {payback} |")
        print(lines[-1], flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
