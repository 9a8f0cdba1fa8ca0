"""Size and write time of erltd_continuous.py's training checkpoint at the default networks (K = 4 critics of
3 x 512, population 5) with a replay buffer filled to each of --filled transitions (random rows of Hopper-v4's
dimensions), written three times each with the script's own atomic `write_checkpoint`.

    python benchmark/checkpoint_cost.py --filled 100000 1000000
    python benchmark/checkpoint_cost.py --pixels --filled 100000   # erltd_drq_pixels.py: 84x84 RGB, stack 3

With --pixels: erltd_drq_pixels.py's checkpoint at its defaults (K = 4 critic heads of 1024 x 2 on the shared
encoder, population 5), the frame ring filled to its capacity with random frames of cartpole's episode length.
"""

import argparse
import os
import sys
import tempfile
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import erltd_continuous as erl  # noqa: E402
import erltd_drq_pixels as pixels  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--filled", nargs="+", type=int, default=[100_000, 1_000_000])
    parser.add_argument("--obs-dim", type=int, default=11)
    parser.add_argument("--act-dim", type=int, default=3)
    parser.add_argument("--pixels", action="store_true")
    args = parser.parse_args()
    if args.pixels:
        return pixel_cost(args.filled)
    torch.set_num_threads(1)
    config, obs_dim, act_dim, cpu = erl.Args(), args.obs_dim, args.act_dim, torch.device("cpu")
    low, high = -np.ones(act_dim), np.ones(act_dim)
    for filled in args.filled:
        buffer = erl.ReplayBuffer(max(config.buffer_size, filled), obs_dim, act_dim, config.sigma_history_len, cpu)
        buffer.add(
            np.random.randn(filled, obs_dim),
            np.random.randn(filled, obs_dim),
            np.random.randn(filled, act_dim),
            np.random.randn(filled),
            np.zeros(filled),
        )
        sac = erl.EnsembleSAC(obs_dim, act_dim, low, high, config, buffer, cpu)
        sac.update(256)  # the optimisers hold their moments
        population = erl.Actor(config.pop_size, obs_dim, act_dim, config.actor_hidden, low, high)
        objects = {
            "learner": sac,
            "buffer": buffer,
            "population": population,
            "distill_optimizer": erl.PerMemberAdam(population.parameters(), 1e-4),
        }
        owned = erl.owned_by_saved(objects.values())  # what RunMachinery.save writes
        state = {
            **erl.model_state(sac, population, 0, obs_dim, act_dim, config),
            "training_state": {name: erl.training_state(obj, owned, name) for name, obj in objects.items()},
        }
        path = os.path.join(tempfile.mkdtemp(), "checkpoint.pt")
        seconds = []
        for _ in range(3):
            start = time.perf_counter()
            erl.write_checkpoint(path, state)
            seconds.append(time.perf_counter() - start)
        print(
            f"{filled} transitions: {os.path.getsize(path) / 2**20:.1f} MiB, written in "
            f"{min(seconds):.2f}-{max(seconds):.2f} s",
            flush=True,
        )
        os.remove(path)


def pixel_cost(filled_counts):
    torch.set_num_threads(1)
    config, act_dim, cpu = pixels.Args(), 1, torch.device("cpu")
    low, high = -np.ones(act_dim, dtype=np.float32), np.ones(act_dim, dtype=np.float32)
    obs_shape = (3 * config.frame_stack, config.image_size, config.image_size)
    for filled in filled_counts:
        buffer = pixels.FrameStackReplayBuffer(
            filled,
            (3, config.image_size, config.image_size),
            config.frame_stack,
            act_dim,
            config.sigma_history_len,
            cpu,
            episode_steps=125,
        )
        buffer.frames.random_(0, 256)  # every frame and transition in use, as after `filled` stored transitions
        buffer.obs_frames.random_(0, buffer.frame_capacity)
        buffer.next_obs_frames.random_(0, buffer.frame_capacity)
        buffer.size, buffer.frames_filled = filled, buffer.frame_capacity
        drq = pixels.EnsembleDrQ(obs_shape, act_dim, low, high, config, buffer, cpu)
        population = pixels.Actor(
            config.pop_size, drq.critic.encoder.out_dim, act_dim, config.actor_hidden, low, high, config.feature_dim
        )
        objects = {
            "learner": drq,
            "buffer": buffer,
            "population": population,
            "distill_optimizer": pixels.PerMemberAdam(population.parameters(), 1e-4),
        }
        owned = pixels.owned_by_saved(objects.values())  # what RunMachinery.save writes
        state = {
            **pixels.model_state(drq, population, 0, obs_shape, act_dim, config),
            "training_state": {name: pixels.training_state(obj, owned, name) for name, obj in objects.items()},
        }
        path = os.path.join(tempfile.mkdtemp(), "checkpoint.pt")
        start = time.perf_counter()
        pixels.write_checkpoint(path, state)
        seconds = time.perf_counter() - start
        print(
            f"pixels, {filled} transitions ({buffer.frames_filled} frames): {os.path.getsize(path) / 2**30:.2f} "
            f"GiB, written in {seconds:.1f} s",
            flush=True,
        )
        os.remove(path)


if __name__ == "__main__":
    main()
