"""Does the ant walk? What a checkpoint's actors earn their return with, not only the return.

Ant-v4 pays 1 per frame alive, so an ant that only stands earns about 1,000 per episode; the return alone cannot say
whether a policy walks. This plays the RL actor and, where the run had a population, the elite of an
erltd_continuous.py checkpoint (a run's checkpoint.pt or a --save-model erltd.pt), deterministically, one episode on
each of the script's evaluation seeds (--seed + 10,000 + j: the start states of a run's first evaluation and of
--evaluate-checkpoint; the run's later evaluations reset the same envs unseeded and meet new ones, so these returns
are not the run's last evaluation's), and records per episode the distance moved along x
(metres, the torso's x from reset to the last frame), every reward term the environment reports in its info
(Ant-v4: reward_forward, reward_survive, reward_ctrl; HalfCheetah-v4: reward_run, reward_ctrl), the length and the
return.

    python benchmark/walk.py RUN/checkpoint.pt --out JOB/walk.json           # one checkpoint
    python benchmark/walk.py --table benchmark/results/mujoco-300k           # every JOB/walk.json: GRID/walk.md
"""

import argparse
import glob
import json
import os
import sys

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import erltd_continuous as erl  # noqa: E402


def play(actor: erl.Actor, env_id: str, seeds) -> list:
    """One deterministic episode of `actor` per seed: its x distance, the sum of each reward term, length, return."""
    episodes = []
    for seed in seeds:
        env = gym.make(env_id)
        obs = env.reset(seed=seed)[0]
        x_start = float(env.unwrapped.data.qpos[0])
        terms, total, length, done = {}, 0.0, 0, False
        while not done:
            with torch.no_grad():
                action = actor.deterministic_action(torch.as_tensor(obs, dtype=torch.float32)[None, None])[0, 0]
            obs, reward, terminated, truncated, info = env.step(action.numpy())
            for key, value in info.items():
                if key.startswith("reward_"):
                    terms[key] = terms.get(key, 0.0) + float(value)
            total += float(reward)
            length += 1
            done = terminated or truncated
        episodes.append(
            {"seed": seed, "x_distance": float(env.unwrapped.data.qpos[0]) - x_start, "length": length, "return": total}
        )
        episodes[-1].update(terms)
        env.close()
    return episodes


def walk(checkpoint: str, episodes: int) -> dict:
    """Each actor of the checkpoint (rl, and elite where there is one) played on the run's evaluation seeds."""
    rl_actor, elite_actor, _, saved = erl.load_checkpoint(checkpoint, flag="walk.py")
    seeds = [saved["seed"] + 10_000 + j for j in range(episodes)]
    actors = {"rl": rl_actor} if elite_actor is None else {"rl": rl_actor, "elite": elite_actor}
    return {
        "env_id": saved["env_id"],
        "frames": torch.load(checkpoint, map_location="cpu", weights_only=True).get("loop", {}).get("frames"),
        "actors": {name: play(actor, saved["env_id"], seeds) for name, actor in actors.items()},
    }


def table(grid: str) -> str:
    """Markdown: per env, variant and actor, each seed's episode means, and the mean ± std over the seeds."""
    rows = {}
    for path in sorted(glob.glob(os.path.join(grid, "*", "*", "seed*", "walk.json"))):
        env_id, variant, seed = path.split(os.sep)[-4:-1]
        with open(path) as f:
            record = json.load(f)
        for actor, episodes in record["actors"].items():
            means = {key: float(np.mean([e[key] for e in episodes])) for key in episodes[0] if key != "seed"}
            rows.setdefault((env_id, variant, actor), []).append((seed, record["frames"], means))
    lines = []
    for (env_id, variant, actor), seeds in rows.items():
        keys = list(seeds[0][2])
        lines += [f"\n### {env_id} · {variant} · {actor} actor\n", "| seed | frames | " + " | ".join(keys) + " |"]
        lines.append("|" + "---|" * (len(keys) + 2))
        for seed, frames, means in seeds:
            lines.append(f"| {seed} | {frames} | " + " | ".join(f"{means[k]:.1f}" for k in keys) + " |")
        if len(seeds) > 1:
            cells = [f"{np.mean([s[2][k] for s in seeds]):.1f} ± {np.std([s[2][k] for s in seeds]):.1f}" for k in keys]
            lines.append(f"| mean ± std ({len(seeds)}) | | " + " | ".join(cells) + " |")
    return "\n".join(lines).lstrip("\n") + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", nargs="?", help="a run's checkpoint.pt or a --save-model erltd.pt")
    parser.add_argument("--out", help="where to write the JSON (default: print it)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per actor, one per evaluation seed")
    parser.add_argument("--table", metavar="GRID", help="write GRID/walk.md from every GRID/ENV/VARIANT/seedN/walk.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.table:
        text = table(args.table)
        with open(os.path.join(args.table, "walk.md"), "w") as f:
            f.write(
                "Episode means per seed of `benchmark/walk.py` (deterministic actors of each job's last checkpoint, "
                "x_distance in metres), then mean ± std over the seeds.\n\n" + text
            )
        print(text)
        return
    if args.checkpoint is None:
        parser.error("give a checkpoint, or --table GRID")
    record = walk(args.checkpoint, args.episodes)
    text = json.dumps(record, indent=1)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
