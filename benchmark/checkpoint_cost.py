"""Size and write time of erltd_continuous.py's training checkpoint at the default networks (K = 4 critics of
3 x 512, population 5) with a replay buffer filled to each of --filled transitions (random rows of Hopper-v4's
dimensions), written three times each with the script's own atomic `write_checkpoint`.

    python benchmark/checkpoint_cost.py --filled 100000 1000000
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


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--filled", nargs="+", type=int, default=[100_000, 1_000_000])
    parser.add_argument("--obs-dim", type=int, default=11)
    parser.add_argument("--act-dim", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config, obs_dim, act_dim, cpu = erl.Args(), args.obs_dim, args.act_dim, torch.device("cpu")
    low, high = -np.ones(act_dim), np.ones(act_dim)
    for filled in args.filled:
        buffer = erl.ReplayBuffer(max(config.buffer_size, filled), obs_dim, act_dim, config.var_history, cpu)
        buffer.add(np.random.randn(filled, obs_dim), np.random.randn(filled, obs_dim),
                   np.random.randn(filled, act_dim), np.random.randn(filled), np.zeros(filled))
        sac = erl.EnsembleSAC(obs_dim, act_dim, low, high, config, buffer, cpu)
        sac.update(256)  # the optimisers hold their moments
        population = erl.Actor(config.pop_size, obs_dim, act_dim, config.actor_hidden, low, high)
        state = {**erl.model_state(sac, population, 0, obs_dim, act_dim, config), "sac": sac.state_dict(),
                 "buffer": buffer.state_dict(),
                 "distill_optimizer": erl.PerMemberAdam(population.parameters(), 1e-4).state_dict()}
        path = os.path.join(tempfile.mkdtemp(), "checkpoint.pt")
        seconds = []
        for _ in range(3):
            start = time.perf_counter()
            erl.write_checkpoint(path, state)
            seconds.append(time.perf_counter() - start)
        print(f"{filled} transitions: {os.path.getsize(path) / 2 ** 20:.1f} MiB, written in "
              f"{min(seconds):.2f}-{max(seconds):.2f} s", flush=True)
        os.remove(path)


if __name__ == "__main__":
    main()
