"""What `--fast-render` changes in the pixels the agent sees: for each DMC task, two envs with the same seed (default
rendering and --fast-render) play the same random actions, and every agent step's newest 84 x 84 RGB frame is
compared: mean absolute difference in 0..255 levels, and the share of pixels that differ at all.

    python benchmark/fast_render_diff.py --steps 50
"""

import argparse
import datetime
import os
import platform
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TASKS = ["finger-spin", "cartpole-swingup", "reacher-easy", "cheetah-run", "walker-walk", "ball_in_cup-catch"]


def frame_difference(env_id: str, steps: int, seed: int = 0):
    """(mean |default - fast| of the first frame, of all frames, share of differing pixels over all frames)."""
    sys.path.insert(0, ROOT)
    import erltd_drq_pixels

    envs = [erltd_drq_pixels.DMCPixels(env_id, seed, fast_render=fast) for fast in (False, True)]
    frames = [[env.reset()[0][-3:].astype(np.int16)] for env in envs]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        action = rng.uniform(envs[0].action_low, envs[0].action_high)
        for env, seen in zip(envs, frames):
            seen.append(env.step(action)[0][-3:].astype(np.int16))
    default, fast = np.stack(frames[0]), np.stack(frames[1])
    diff = np.abs(default - fast)
    return float(diff[0].mean()), float(diff.mean()), float((diff.max(1) > 0).mean())


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=TASKS)
    parser.add_argument("--steps", type=int, default=50, help="agent steps after the reset")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    print(
        f"--fast-render against default rendering, 84 x 84 RGB, seed 0, {args.steps} random agent steps after the "
        f"reset; {datetime.date.today()}, {platform.machine()}, MUJOCO_GL={os.environ['MUJOCO_GL']}\n"
    )
    print("| task | first frame: mean abs. difference | all frames: mean abs. difference | pixels that differ |")
    print("|-|-|-|-|")
    for task in args.tasks:
        first, mean, share = frame_difference(task, args.steps)
        print(f"| {task} | {first:.2f} | {mean:.2f} | {100 * share:.1f}% |", flush=True)


if __name__ == "__main__":
    main()
