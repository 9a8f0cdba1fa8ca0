"""Run the authors' ERL-TD code (github.com/2019cyf/ERL-TD, HEAD 5b1330f) unmodified on gymnasium, and log it.

    python benchmark/authors_compat.py --authors-dir ~/src/ERL-TD --total-timesteps 50000 -- -env Hopper-v4 -seed 1

Their `run_re2.py` is executed as it is (`runpy`, as `__main__`) from a checkout outside this repository; this
file owns only what it needs to run on today's stack, and nothing here changes what their code learns:
  - `gym`: a module of our own in `sys.modules` whose `make` gives gymnasium's env with the old gym API they call
    (`seed(s)` then `reset()` -> obs; `step(a)` -> (obs, reward, terminated or truncated, info);
    `_max_episode_steps`). Stepping after the end of an episode is allowed, as old gym allowed it: their test
    episode resets the training env in the middle of a training episode, which then goes on stepping it.
    The action space is seeded with the run's seed (their warm-up's `action_space.sample()` was unseeded in gym).
  - numpy: their code needs numpy 1 (`np.array(x, copy=False)` on a float, a 1-element array stored into a float
    slot), so it runs in a venv of its own with numpy<2 (`--authors-python` of benchmark/run.py); this file refuses
    numpy 2 in one line. The real `fastrand` package (PyPI) is used as it is.
  - the frame budget: their `Parameters` fixes 1,000,000 frames; `--total-timesteps` replaces that number (their
    loop checks it between generations, so a run ends up to one generation past it).
  - the log: their logger's test line (`evaluate_num k, the ep_r is R`: the RL agent's one test episode every 2,000
    frames of all actors, played on the training env) is read by a logging handler and written as `eval/rl_return`
    at frame 2,000*k into a TensorBoard run `runs/<env>__<exp-name>__<seed>__<time>`, which benchmark/report.py
    reads, with `charts/SPS` (frames/s since the start, as ours) beside it. The elite's return is not logged: their
    code never tests it.
"""

import argparse
import logging
import os
import re
import runpy
import sys
import time
import types

import gymnasium
import numpy


class OldGymEnv:
    """gymnasium's env behind the gym<=0.21 API that the authors' code calls."""

    def __init__(self, env: gymnasium.Env):
        self.env = env
        self.action_space, self.observation_space = env.action_space, env.observation_space
        self._max_episode_steps = env.spec.max_episode_steps
        self._seed = None

    def seed(self, seed=None):
        self._seed = seed
        self.action_space.seed(seed)
        return [seed]

    def reset(self):
        obs, _ = self.env.reset(seed=self._seed)  # the seed on the first reset only, as gym's env.seed did
        self._seed = None
        return obs

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if truncated and not terminated:
            info = dict(info, **{"TimeLimit.truncated": True})
        return obs, float(reward), bool(terminated or truncated), info

    def close(self):
        self.env.close()


def gym_module():
    """The `gym` their code imports: make() and the ActionWrapper base that core/mod_utils.py subclasses."""
    gym = types.ModuleType("gym")
    # disable_env_checker: old gym had no checker; its PassiveEnvChecker would refuse a step after the episode's end
    gym.make = lambda env_id, **kw: OldGymEnv(gymnasium.make(env_id, disable_env_checker=True, **kw))
    gym.ActionWrapper = gymnasium.ActionWrapper
    gym.Wrapper = gymnasium.Wrapper
    return gym


def numpy_major():
    return int(numpy.__version__.split(".")[0])


TEST_LINE = re.compile(r"evaluate_num \t(\d+), the ep_r is \t(\S+),")


class TestReturnToTensorBoard(logging.Handler):
    """Turns the authors' test lines into `eval/rl_return` scalars at their frame count (2,000 frames a line), and
    `charts/SPS` beside them: frames per second since the process started, as our scripts log it."""

    def __init__(self, writer, frames_per_line=2000, clock=time.time):
        super().__init__()
        self.writer, self.frames_per_line, self.clock, self.started = writer, frames_per_line, clock, clock()

    def emit(self, record):
        match = TEST_LINE.search(record.getMessage())
        if match:
            frames = int(match.group(1)) * self.frames_per_line
            self.writer.add_scalar("eval/rl_return", float(match.group(2)), frames)
            self.writer.add_scalar("charts/SPS", int(frames / max(self.clock() - self.started, 1e-9)), frames)
            self.writer.flush()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--authors-dir", required=True, help="a checkout of 2019cyf/ERL-TD (holds run_re2.py)")
    parser.add_argument("--total-timesteps", type=int, required=True, help="frames of all actors (theirs: 1e6)")
    parser.add_argument("--exp-name", default="authors", help="the variant's name in the TensorBoard run's name")
    parser.add_argument("--log-dir", default="runs")
    parser.add_argument("authors_args", nargs=argparse.REMAINDER, help="after --: run_re2.py's own flags")
    args = parser.parse_args(argv)
    script = os.path.join(os.path.abspath(args.authors_dir), "run_re2.py")
    if not os.path.isfile(script):
        parser.error(f"--authors-dir {args.authors_dir} holds no run_re2.py: give a checkout of 2019cyf/ERL-TD")
    their = [a for a in args.authors_args if a != "--"]
    flags = dict(re.match(r"-(\w+)=?(.*)", a).groups() for a in their if re.match(r"-\w+=", a))
    pairs = {their[i].lstrip("-"): their[i + 1] for i in range(len(their) - 1) if re.fullmatch(r"-\w+", their[i])}
    flags.update(pairs)
    env_id, seed = flags.get("env", "Swimmer-v2"), flags.get("seed", "7")  # run_re2.py's own defaults
    if numpy_major() >= 2:
        parser.error(
            f"the authors' code needs numpy<2 (this python has {numpy.__version__}): run it from a venv with "
            "pip install 'numpy<2' gymnasium[mujoco] torch scipy fastrand tensorboard"
        )

    sys.modules["gym"] = gym_module()
    sys.path.insert(0, os.path.dirname(script))
    import parameters as their_parameters  # noqa: E402 (their module, found on the path just set)

    original_init = their_parameters.Parameters.__init__

    def init_with_budget(self, cla, init=True):
        original_init(self, cla, init)
        if init:
            self.num_frames = args.total_timesteps

    their_parameters.Parameters.__init__ = init_with_budget

    from torch.utils.tensorboard import SummaryWriter

    run_name = f"{env_id}__{args.exp_name}__{seed}__{int(time.time())}"
    writer = SummaryWriter(os.path.join(args.log_dir, run_name))
    writer.add_text("authors", f"run_re2.py {' '.join(their)} (frames {args.total_timesteps})")
    logging.getLogger().addHandler(TestReturnToTensorBoard(writer))  # their logger propagates to the root
    sys.argv = [script, *their]
    started = time.time()
    runpy.run_path(script, run_name="__main__")
    writer.add_scalar("charts/wall_seconds", time.time() - started, args.total_timesteps)
    writer.close()
    print(f"[authors_compat] finished {run_name} in {time.time() - started:.0f} s", flush=True)


if __name__ == "__main__":
    main()
