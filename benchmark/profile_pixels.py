"""Where the seconds of one pixel update go (erltd_drq_pixels.py's EnsembleDrQ.update, DrQ mode or ERL-TD(DrQ)),
at each batch size: the augmentation, the target encoder, the online encoder's forward (with and without gradient)
and backward, the critic heads (embedding and MLPs, forward and backward), the actor, the optimisers, the buffer's
sampling and the rest.

    python benchmark/profile_pixels.py --batch-sizes 32 128 512 --updates 20 --threads 1
    python benchmark/profile_pixels.py --erltd            # ERL-TD(DrQ)'s learner (K = 4 TV critics, mean-Q actor)
    python benchmark/profile_pixels.py --extra "--encoder-chunk 32"   # any flag of the script's Args
    python benchmark/profile_pixels.py --channels-last   # the encoders' weights and inputs in channels-last format

A learner of the script at its defaults (84 x 84, 3 stacked frames; DrQ mode: --num-q 2 --backup min) on a replay
buffer of random frames makes --warmup updates, then --updates timed ones. Every phase is timed by wrapping the
script's own functions and modules (wall clock, exclusive of the phases it calls: a head's time excludes the encoder
it runs), and the backward passes are split by torch.profiler: the convolution backward ops are the encoder's, the
rest of the critic's backward is its heads'. Prints a table of milliseconds per update and shares, and writes it
as JSON with --out.
"""

import argparse
import collections
import json
import os
import shlex
import sys
import time

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
os.environ.setdefault("MUJOCO_GL", "egl")

import erltd_drq_pixels as pixels  # noqa: E402


class PhaseClock:
    """Exclusive wall-clock seconds per phase: a phase called inside another is taken out of the outer one."""

    def __init__(self):
        self.seconds = collections.Counter()
        self.stack = []

    def wrap(self, label, fn):
        def timed(*args, **kwargs):
            name = label(*args, **kwargs) if callable(label) else label
            start = time.perf_counter()
            self.stack.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                inner = self.stack.pop()
                spent = time.perf_counter() - start
                self.seconds[name] += spent - inner
                if self.stack:
                    self.stack[-1] += spent

        return timed


def learner(batch_size: int, erltd: bool, extra: list):
    flags = ["--batch-size", str(batch_size), *extra]
    if not erltd:
        flags = ["--pop-size", "0", "--num-q", "2", "--backup", "min", *flags]
    import tyro

    args = tyro.cli(pixels.Args, args=flags)
    torch.manual_seed(0)
    cpu, rows = torch.device("cpu"), np.random.default_rng(0)
    shape = (3, args.image_size, args.image_size)
    n = max(2000, 2 * batch_size)
    buffer = pixels.FrameStackReplayBuffer(n, shape, args.frame_stack, 1, args.sigma_history_len, cpu, episode_steps=125)
    frames = lambda: rows.integers(0, 256, (n, *shape), dtype=np.uint8)
    buffer.add(frames(), frames(), rows.uniform(-1, 1, (n, 1)), rows.normal(size=n), np.zeros(n), [True] * n, [0] * n)
    stacked = (3 * args.frame_stack, args.image_size, args.image_size)
    return pixels.EnsembleDrQ(stacked, 1, -np.ones(1), np.ones(1), args, buffer, cpu)


def instrument(drq, clock: PhaseClock) -> None:
    """Wraps the learner's pieces in `clock`, in place."""
    online, target = drq.critic.encoder, drq.critic_target.encoder
    online.forward = clock.wrap(
        lambda obs: "online encoder, forward" + ("" if torch.is_grad_enabled() else " (no grad)"), online.forward
    )
    target.forward = clock.wrap("target encoder", target.forward)
    drq.critic.forward = clock.wrap("critic heads, forward", drq.critic.forward)
    drq.critic_target.forward = clock.wrap("critic heads, forward", drq.critic_target.forward)
    drq.actor.forward = clock.wrap("actor, forward", drq.actor.forward)
    pixels.random_shift = clock.wrap("augmentation", pixels.random_shift)
    drq.buffer.sample = clock.wrap("buffer sample", drq.buffer.sample)
    drq.buffer.push_sigma = clock.wrap("sigma history", drq.buffer.push_sigma)
    for name in ("critic_optimizer", "actor_optimizer", "alpha_optimizer"):
        optimizer = getattr(drq, name)
        optimizer.step = clock.wrap("optimisers", optimizer.step)
    drq.update = clock.wrap("rest of the update", drq.update)


def backward_split(drq, batch_size: int, updates: int) -> dict:
    """Seconds of the backward passes per update, by torch.profiler: convolution backward (the encoder's) and all."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(updates):
            drq.update(batch_size)
    conv, total = 0.0, 0.0
    for event in prof.key_averages():
        if event.key.startswith("autograd::engine::evaluate_function: "):
            total += event.cpu_time_total
            if "Convolution" in event.key:
                conv += event.cpu_time_total
    return {"conv backward": conv / 1e6 / updates, "all backward": total / 1e6 / updates}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 128, 512])
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--erltd", action="store_true", help="ERL-TD(DrQ)'s learner instead of DrQ mode")
    parser.add_argument("--extra", default="", help="more flags of the script's Args")
    parser.add_argument("--channels-last", action="store_true", help="the encoders in channels-last memory format")
    parser.add_argument("--out", help="write the table as JSON here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    results = {}
    for batch_size in args.batch_sizes:
        drq = learner(batch_size, args.erltd, shlex.split(args.extra))
        if args.channels_last:
            for encoder in (drq.critic.encoder, drq.critic_target.encoder):
                encoder.to(memory_format=torch.channels_last)  # in place: the optimiser keeps its parameters
                forward = encoder.forward
                encoder.forward = lambda obs, forward=forward: forward(obs.contiguous(memory_format=torch.channels_last))
        for _ in range(args.warmup):
            drq.update(batch_size)
        split = backward_split(drq, batch_size, max(2, args.updates // 4))
        clock, shift = PhaseClock(), pixels.random_shift
        instrument(drq, clock)
        start = time.perf_counter()
        for _ in range(args.updates):
            drq.update(batch_size)
        per_update = (time.perf_counter() - start) / args.updates
        pixels.random_shift = shift  # the module's own again (instrument wrapped it)
        phases = {name: seconds / args.updates for name, seconds in clock.seconds.items()}
        # the backward passes ran inside "rest of the update": split them out by the profiler's shares
        backward = min(split["all backward"], phases["rest of the update"])
        conv_share = split["conv backward"] / max(split["all backward"], 1e-12)
        phases["online encoder, backward (convolutions)"] = backward * conv_share
        phases["critic heads and actor, backward"] = backward * (1 - conv_share)
        phases["rest of the update"] -= backward
        results[batch_size] = {"ms_per_update": 1e3 * per_update, "ms": {k: 1e3 * v for k, v in phases.items()}}
        print(f"\nbatch {batch_size}: {1e3 * per_update:.1f} ms per update ({args.threads} thread(s))")
        for name, seconds in sorted(phases.items(), key=lambda item: -item[1]):
            print(f"  {name:42s} {1e3 * seconds:8.2f} ms  {100 * seconds / per_update:5.1f}%")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"argv": sys.argv[1:], "torch": torch.__version__, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
