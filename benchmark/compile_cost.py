"""What `--compile` costs and gives on this machine: compilation seconds of the update's shapes, and milliseconds per
update eager against compiled, for the two batch sizes an ERL-TD run uses most (the dynamic batch of the population's
frames, about 33 below 1% of a full buffer, and the RL actor's 256), with 256 x 2 critics and K = 4. From those, the
number of updates (and frames) after which the compilation has paid for itself.

    python benchmark/compile_cost.py --threads 1
"""
import argparse
import datetime
import os
import platform
import sys
import time

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import erltd_continuous as erl  # noqa: E402


def learner(compile_: bool, bucket=32, obs_dim=11, act_dim=3, filled=50_000):
    torch.manual_seed(0)
    args = erl.Args(critic_hidden=256, critic_layers=2, compile=compile_, compile_bucket=bucket)
    buffer = erl.ReplayBuffer(1_000_000, obs_dim, act_dim, args.sigma_history_len, torch.device("cpu"))
    rng = np.random.default_rng(0)
    buffer.add(rng.normal(size=(filled, obs_dim)), rng.normal(size=(filled, obs_dim)),
               rng.uniform(-1, 1, (filled, act_dim)), rng.normal(size=filled), np.zeros(filled))
    return erl.EnsembleSAC(obs_dim, act_dim, -np.ones(act_dim), np.ones(act_dim), args, buffer, torch.device("cpu"))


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
    parser.add_argument("--bucket", type=int, default=32, help="--compile-bucket")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    eager, compiled = learner(False), learner(True, args.bucket)
    lines = [f"--compile on 256 x 2 critics, K = 4; {datetime.date.today()}, {platform.machine()}, "
             f"{os.cpu_count()} cores, {args.threads} torch thread(s), torch {torch.__version__}", "",
             "| batch (compiled: padded to) | compile s (critic + actor step) | eager ms/update | compiled ms/update |"
             " speed-up | updates to pay back |", "|-|-|-|-|-|-|"]
    for batch in args.batch_sizes:
        start = time.perf_counter()
        for _ in range(2):  # both steps of the shape: a critic update with the actor's, and one without
            compiled.update(batch)
        compile_s = time.perf_counter() - start
        ms_per_update(eager, batch, 20), ms_per_update(compiled, batch, 20)  # warm
        e, c = ms_per_update(eager, batch, args.updates), ms_per_update(compiled, batch, args.updates)
        rows = -(-batch // compiled.bucket) * compiled.bucket
        payback = f"{compile_s / ((e - c) / 1000):,.0f}" if e > c else "never"
        lines.append(f"| {batch} ({rows}) | {compile_s:.1f} | {e:.2f} | {c:.2f} | {e / c:.2f} | {payback} |")
        print(lines[-1], flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
