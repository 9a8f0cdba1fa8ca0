"""Run DrQ's own code (github.com/denisyarats/drq, HEAD dd040f1) unmodified on today's stack, resumably, and log it.

    python benchmark/drq_compat.py --drq-dir ~/src/drq --env-id cartpole-swingup --seed 1 \
        --total-timesteps 100000 --batch-size 32 --eval-freq 10000

Their `train.py` (the `Workspace`) and `drq.py` (the agent) run as they are, from a checkout outside this
repository; this file owns only what they need to run here, and nothing here changes what their code learns:
  - `dmc2gym`: a module of our own with dmc2gym's semantics (github.com/denisyarats/dmc2gym, HEAD 06f7e33) over
    dm_control: `suite.load(domain, task, task_kwargs={"random": seed})`, pixels rendered from the camera they pass
    (0; 2 for quadruped) after the repeat, channels first; `frame_skip` physics steps per step with the rewards
    summed (stopping at the episode's last step); actions mapped from [-1, 1] to the task's bounds; and old gym's
    TimeLimit at (1000 + frame_skip - 1) // frame_skip steps, as `gym.make` of their registration gave it.
  - `gym`: old gym's `Wrapper` (attributes forwarded to the env, as gym 0.17 did) for their FrameStack, with
    gymnasium's `spaces` (so the warm-up's `action_space.sample()` draws from gymnasium's Box, seeded by their
    `env.seed(seed)`, not from old gym's RandomState stream).
  - `hydra`: hydra 0.11 does not install on Python 3.11, so it is bypassed: their `config.yaml` is read with
    OmegaConf (struct mode, as `strict=True` set; the `hydra:` section, hydra's own, dropped as hydra did), the
    overrides below are applied to it, and `hydra.utils.instantiate` is hydra 0.11's (`class` + `params`, called
    with the params as keyword arguments). The compat builds their `Workspace(cfg)` in `--work-dir` (their
    `os.getcwd()`) and calls its `run()`, as their `main` did.
  - `torchvision`: their logger imports it for one call, `utils.make_grid`, which tiles the encoder's feature maps
    into an image for their TensorBoard at step 10,000; PyPI's torchvision does not import beside the CPU torch of
    this machine, so a dozen lines here tile them the same way (logging only).
The overrides (`env`, `action_repeat` as their README gives it per task, `num_train_steps` = frames / repeat,
`batch_size`, `device`, `seed`, `eval_frequency` = frames / repeat, `num_eval_episodes`); `--set KEY=VALUE` adds
others (tests only). Evaluations: theirs run at episode starts when `step % eval_frequency == 0`, so their loop
never evaluates at its last step; this file adds one evaluation after `run()` returns at a multiple of the
schedule (as our scripts end on one). Their `eval/episode_reward` lines become `eval/return` at environment frames
(their steps x action repeat) with `charts/SPS` (frames/s of this process) in a TensorBoard run
`runs/<env>__<exp-name>__<seed>__<time>` that benchmark/report.py reads.

Their code has no checkpoint; this file adds one. At the start of an episode (their logger's `train/duration`
line, the first thing their loop does at an episode's end, before its dump and evaluation) every `--checkpoint-freq`
frames, on SIGINT/SIGTERM (then it exits 128 + signal) and at the end, `<work-dir>/checkpoint.pt` holds the agent
(actor, critics, log alpha, the three Adam states), the replay buffer's filled part, the environment (physics,
the task's RandomState, dm_control's step count, the TimeLimit's, the frame stack, the spaces' generators), the
torch, numpy and Python generators, `step`, and run()'s episode count and last episode's reward (columns of their
logs). `--resume` rebuilds their Workspace with the same config, restores all of it and re-enters `run()`, which
starts with an episode's end, exactly where the checkpoint was taken: the run and their CSV logs go on bitwise as
if never stopped (tested).
"""

import argparse
import os
import random
import signal
import sys
import time
import types

os.environ.setdefault("MUJOCO_GL", "egl")  # as our pixel script: software rendering without a display

CONFIG_OVERRIDES = (
    "env",
    "action_repeat",
    "num_train_steps",
    "batch_size",
    "device",
    "seed",
    "eval_frequency",
    "num_eval_episodes",
)


# ---------------------------------------------------------------- dmc2gym, over dm_control
class DMCWrapper:
    """dmc2gym's DMCWrapper from pixels: obs uint8 [3, height, width], reward summed over `frame_skip` steps."""

    def __init__(
        self, domain_name, task_name, task_kwargs, from_pixels, height, width, camera_id, frame_skip, channels_first=True
    ):
        import gymnasium
        import numpy as np
        from dm_control import suite

        assert from_pixels and channels_first, "DrQ's train.py asks for pixels, channels first"
        self._env = suite.load(domain_name=domain_name, task_name=task_name, task_kwargs=task_kwargs)
        self._height, self._width, self._camera_id, self._frame_skip = height, width, camera_id, frame_skip
        spec = self._env.action_spec()
        self._true_action_space = gymnasium.spaces.Box(
            spec.minimum.astype(np.float32), spec.maximum.astype(np.float32), dtype=np.float32
        )
        self._norm_action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=spec.shape, dtype=np.float32)
        self._observation_space = gymnasium.spaces.Box(0, 255, shape=(3, height, width), dtype=np.uint8)
        self.seed(task_kwargs["random"])

    action_space = property(lambda self: self._norm_action_space)
    observation_space = property(lambda self: self._observation_space)
    reward_range = property(lambda self: (0, self._frame_skip))
    metadata = {"render.modes": ["rgb_array"]}

    def seed(self, seed):
        for space in (self._true_action_space, self._norm_action_space, self._observation_space):
            space.seed(seed)

    def _convert_action(self, action):
        import numpy as np

        low, high = self._true_action_space.low, self._true_action_space.high
        action = (action.astype(np.float64) + 1.0) / 2.0 * (high - low) + low  # [-1, 1] -> the task's bounds
        return action.astype(np.float32)

    def _get_obs(self):
        return self.render(height=self._height, width=self._width, camera_id=self._camera_id).transpose(2, 0, 1).copy()

    def step(self, action):
        assert self._norm_action_space.contains(action)
        action = self._convert_action(action)
        extra = {"internal_state": self._env.physics.get_state().copy()}
        reward = 0
        for _ in range(self._frame_skip):
            time_step = self._env.step(action)
            reward += time_step.reward or 0
            done = time_step.last()
            if done:
                break
        extra["discount"] = time_step.discount
        return self._get_obs(), reward, done, extra

    def reset(self):
        self._env.reset()
        return self._get_obs()

    def render(self, mode="rgb_array", height=None, width=None, camera_id=0):
        assert mode == "rgb_array", f"only support rgb_array mode, given {mode}"
        return self._env.physics.render(
            height=height or self._height, width=width or self._width, camera_id=camera_id or self._camera_id
        )

    def close(self):
        self._env.close()


class TimeLimit:
    """Old gym's TimeLimit, which `gym.make` put around a registered env: done after `max_episode_steps` steps."""

    def __init__(self, env, max_episode_steps):
        self.env, self._max_episode_steps, self._elapsed_steps = env, max_episode_steps, None
        self._episode_reward = None  # their run()'s sum, the same adds: a checkpoint keeps what run() cannot

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.env, name)

    def step(self, action):
        assert self._elapsed_steps is not None, "Cannot call env.step() before calling reset()"
        obs, reward, done, info = self.env.step(action)
        self._elapsed_steps += 1
        self._episode_reward += reward
        if self._elapsed_steps >= self._max_episode_steps:
            info["TimeLimit.truncated"] = not done
            done = True
        return obs, reward, done, info

    def reset(self, **kwargs):
        self._elapsed_steps, self._episode_reward = 0, 0
        return self.env.reset(**kwargs)


def dmc2gym_make(
    domain_name,
    task_name,
    seed=1,
    visualize_reward=True,
    from_pixels=False,
    height=84,
    width=84,
    camera_id=0,
    frame_skip=1,
    episode_length=1000,
    environment_kwargs=None,
    time_limit=None,
    channels_first=True,
):
    assert not (from_pixels and visualize_reward), "cannot use visualize reward when learning from pixels"
    assert environment_kwargs is None and time_limit is None, "DrQ's train.py passes neither"
    env = DMCWrapper(
        domain_name, task_name, {"random": seed}, from_pixels, height, width, camera_id, frame_skip, channels_first
    )
    return TimeLimit(env, (episode_length + frame_skip - 1) // frame_skip)


# ---------------------------------------------------------------- gym, hydra and torchvision, as their code calls them
class OldGymWrapper:
    """gym 0.17's Wrapper: the env's spaces, attributes not found here forwarded to the env."""

    def __init__(self, env):
        self.env = env
        self.action_space, self.observation_space = env.action_space, env.observation_space
        self.reward_range, self.metadata = env.reward_range, env.metadata

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(f"attempted to get missing private attribute '{name}'")
        return getattr(self.env, name)

    def step(self, action):
        return self.env.step(action)

    def reset(self, **kwargs):
        return self.env.reset(**kwargs)

    def render(self, mode="rgb_array", **kwargs):
        return self.env.render(mode, **kwargs)

    def close(self):
        return self.env.close()


def get_class(path):
    module, _, name = path.rpartition(".")
    return getattr(__import__(module, fromlist=[name]), name)


def instantiate(config, *args, **kwargs):
    """hydra 0.11's instantiate: `config.class` called with `config.params` (merged with kwargs) as keywords."""
    from omegaconf import OmegaConf

    params = config.params if "params" in config else OmegaConf.create()
    params.merge_with(OmegaConf.create(kwargs))
    return get_class(config["class"])(*args, **params)


def make_grid(tensor, nrow=8, padding=2):
    """torchvision.utils.make_grid of [N, 1, H, W] maps: an RGB image [3, rows*(H+p)+p, nrow*(W+p)+p]."""
    count, _, height, width = tensor.shape
    columns, rows = min(nrow, count), (count + nrow - 1) // nrow
    grid = tensor.new_zeros(3, rows * (height + padding) + padding, columns * (width + padding) + padding)
    for k in range(count):
        top, left = padding + (k // columns) * (height + padding), padding + (k % columns) * (width + padding)
        grid[:, top : top + height, left : left + width] = tensor[k].expand(3, height, width)
    return grid


def install_modules():
    """Our `dmc2gym`, `gym`, `hydra` and `torchvision` in sys.modules, where their imports find them."""
    import gymnasium

    modules = {
        name: types.ModuleType(name) for name in ("dmc2gym", "gym", "hydra", "hydra.utils", "torchvision", "torchvision.utils")
    }
    modules["dmc2gym"].make = dmc2gym_make
    modules["gym"].Wrapper, modules["gym"].spaces = OldGymWrapper, gymnasium.spaces
    modules["hydra.utils"].instantiate, modules["hydra.utils"].get_class = instantiate, get_class
    modules["hydra"].utils = modules["hydra.utils"]
    modules["hydra"].main = lambda config_path=None, strict=None: lambda function: function  # never called here
    modules["torchvision.utils"].make_grid = make_grid
    modules["torchvision"].utils = modules["torchvision.utils"]
    sys.modules.update(modules)


# ---------------------------------------------------------------- their config, and their run driven resumably
def their_env_name(env_id):
    """Our `domain-task` as their `domain_task` (their make_env splits at the first underscore)."""
    return env_id.replace("-", "_", 1)


def load_config(drq_dir, overrides, total_timesteps, saved=None):
    """Their config.yaml with the overrides applied, in struct mode (no new keys), without hydra's own section; or,
    on --resume, the checkpoint's config (`saved`) with only the budget taken from `overrides` (a larger one
    extends the run)."""
    from omegaconf import OmegaConf

    if saved is not None:
        cfg = OmegaConf.create(saved)
        overrides = {"num_train_steps": total_timesteps // cfg.action_repeat}
    else:
        cfg = OmegaConf.load(os.path.join(drq_dir, "config.yaml"))
        cfg.pop("hydra", None)
    OmegaConf.set_struct(cfg, True)
    for key, value in overrides.items():
        OmegaConf.update(cfg, key, value, merge=False)
    return cfg


def env_state(env):
    """The FrameStack(TimeLimit(DMCWrapper)) env's state: physics, task RNG, step counters, frames, space RNGs."""
    limit, wrapper = env.env, env.env.env
    dm = wrapper._env
    spaces = (wrapper._true_action_space, wrapper._norm_action_space, wrapper._observation_space)
    return {
        "physics": dm.physics.get_state().copy(),
        "task_random": dm.task.random.get_state(),
        "step_count": dm._step_count,
        "reset_next_step": dm._reset_next_step,
        "elapsed": limit._elapsed_steps,
        "episode_reward": limit._episode_reward,
        "frames": [f.copy() for f in env._frames],
        "spaces": [s.np_random.bit_generator.state for s in spaces],
    }


def set_env_state(env, state):
    limit, wrapper = env.env, env.env.env
    dm = wrapper._env
    dm.physics.set_state(state["physics"])
    dm.task.random.set_state(state["task_random"])
    dm._step_count, dm._reset_next_step, limit._elapsed_steps = (
        state["step_count"],
        state["reset_next_step"],
        state["elapsed"],
    )
    limit._episode_reward = state.get("episode_reward")
    env._frames.clear()
    env._frames.extend(state["frames"])
    spaces = (wrapper._true_action_space, wrapper._norm_action_space, wrapper._observation_space)
    for space, generator_state in zip(spaces, state["spaces"]):
        space.np_random.bit_generator.state = generator_state


BUFFER_ARRAYS = ("obses", "next_obses", "actions", "rewards", "not_dones", "not_dones_no_max")


def workspace_state(workspace):
    """Everything their run() carries from one episode to the next."""
    import numpy as np
    import torch

    agent, buffer = workspace.agent, workspace.replay_buffer
    filled = buffer.capacity if buffer.full else buffer.idx
    return {
        "step": workspace.step,
        "agent": {
            "actor": agent.actor.state_dict(),
            "critic": agent.critic.state_dict(),
            "critic_target": agent.critic_target.state_dict(),
            "log_alpha": agent.log_alpha.detach().clone(),
            "actor_optimizer": agent.actor_optimizer.state_dict(),
            "critic_optimizer": agent.critic_optimizer.state_dict(),
            "log_alpha_optimizer": agent.log_alpha_optimizer.state_dict(),
        },
        "buffer": {
            "idx": buffer.idx,
            "full": buffer.full,
            **{name: getattr(buffer, name)[:filled].copy() for name in BUFFER_ARRAYS},
        },
        "env": env_state(workspace.env),
        "random": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},
    }


def set_workspace_state(workspace, state):
    import numpy as np
    import torch

    agent, buffer = workspace.agent, workspace.replay_buffer
    for name in ("actor", "critic", "critic_target", "actor_optimizer", "critic_optimizer", "log_alpha_optimizer"):
        getattr(agent, name).load_state_dict(state["agent"][name])
    with torch.no_grad():
        agent.log_alpha.copy_(state["agent"]["log_alpha"])
    buffer.idx, buffer.full = state["buffer"]["idx"], state["buffer"]["full"]
    for name in BUFFER_ARRAYS:
        saved = state["buffer"][name]
        getattr(buffer, name)[: len(saved)] = saved
    set_env_state(workspace.env, state["env"])
    torch.set_rng_state(state["random"]["torch"])
    np.random.set_state(state["random"]["numpy"])
    random.setstate(state["random"]["python"])
    workspace.step = state["step"]


def at_episode_end(env):
    """True when the last step ended an episode: their run() restarts only at an episode's end."""
    return env.env._elapsed_steps >= env._max_episode_steps or env.env.env._env._reset_next_step


def meters_state(logger):
    """Their logger's running averages (train and eval), which the next dump writes: a resumed run dumps the same."""
    return {
        group: {key: (meter._sum, meter._count) for key, meter in getattr(logger, group)._meters.items()}
        for group in ("_train_mg", "_eval_mg")
    }


def keep_their_logs(work_dir, frame):
    """Their Logger deletes train.csv, eval.csv and tb/ when it starts: before a resumed Workspace starts, keep the
    CSV rows written before the checkpoint's frame (returned, to be written back; the resumed run writes the later
    ones again) and move tb/ aside."""
    import csv

    rows = {}
    for name in ("train", "eval"):
        path = os.path.join(work_dir, f"{name}.csv")
        if os.path.isfile(path):
            with open(path, newline="") as f:
                table = list(csv.reader(f))
            if table:
                step = table[0].index("step")
                rows[name] = [table[0]] + [row for row in table[1:] if float(row[step]) < frame]
    tb, kept = os.path.join(work_dir, "tb"), os.path.join(work_dir, f"tb-until-frame-{frame}")
    if os.path.isdir(tb):  # `kept` exists where a resume from this frame failed: its files join the earlier ones
        os.makedirs(kept, exist_ok=True)
        for name in os.listdir(tb):
            os.replace(os.path.join(tb, name), os.path.join(kept, name))
        os.rmdir(tb)
    return rows


def restore_logs(logger, meters, rows):
    """The running averages back, and the CSV rows written before the stop ahead of the new ones, same columns."""
    import csv

    for group, saved in meters.items():
        for key, (total, count) in saved.items():
            getattr(logger, group)._meters[key].update(total, count)
    for name, table in rows.items():
        if len(table) > 1:  # a header from a dump of their loop; with no row before the checkpoint, theirs anew
            group = logger._train_mg if name == "train" else logger._eval_mg
            csv.writer(group._csv_file).writerows(table)
            group._csv_file.flush()
            group._csv_writer = csv.DictWriter(group._csv_file, fieldnames=table[0], restval=0.0)


def weights_digest(agent):
    """sha256 of the agent's weights (actor, critic, target critic, log alpha): the same run, the same digest."""
    import hashlib

    digest = hashlib.sha256()
    for module in (agent.actor, agent.critic, agent.critic_target):
        for name, tensor in module.state_dict().items():
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    digest.update(agent.log_alpha.detach().cpu().numpy().tobytes())
    return digest.hexdigest()


class Stop(Exception):
    """Raised from their logger's hook once a signal's checkpoint is written: leaves their run() at that point."""


class StopRequest:
    """SIGINT/SIGTERM from the start on: noted here, acted on at the next episode start (checkpoint, then exit)."""

    def __init__(self):
        self.signum = None
        self.previous = {s: signal.signal(s, self.ask) for s in (signal.SIGINT, signal.SIGTERM)}

    def ask(self, signum, frame):
        self.signum = signum
        print(f"[drq_compat] signal {signum}: checkpoint at the next episode start, then exit", flush=True)

    def restore(self):
        for s, handler in self.previous.items():
            signal.signal(s, handler)


class Driver:
    """Their Workspace, with the hooks: checkpoints at episode starts, eval/return to our TensorBoard run."""

    def __init__(self, workspace, writer, args, state, stop):
        import torch

        self.workspace, self.writer, self.args, self.torch = workspace, writer, args, torch
        self.repeat = workspace.cfg.action_repeat
        self.checkpoint_path = os.path.join(workspace.work_dir, "checkpoint.pt")
        self.next_checkpoint = state.get("next_checkpoint", args.checkpoint_freq)
        self.run_name = state["run_name"]
        self.start = (workspace.step, time.time())
        self.stop = stop
        # run()'s own counters restart at 0 when it is re-entered: their logs get the checkpoint's instead
        loop = state.get("loop", {"episode": 0, "episode_reward": None})
        self.episodes_before, self.reward_before = loop["episode"], loop["episode_reward"]
        self.episode = self.episodes_before
        their_log = workspace.logger.log

        def log(key, value, step, n=1, log_frequency=1):
            if key == "train/duration":  # their loop at an episode's end: the one point where run() can restart
                self.episode_start(step)
            if key in ("train/episode", "eval/episode"):
                value += self.episodes_before
                self.episode = value
            if key == "train/episode_reward" and self.reward_before is not None:
                value, self.reward_before = self.reward_before, None
            their_log(key, value, step, n, log_frequency)
            if key == "eval/episode_reward":
                self.write_eval(float(value), step)

        workspace.logger.log = log  # the instance's, so that the agent's log calls pass here too

    def episode_start(self, step):
        frames = step * self.repeat
        if self.stop.signum is not None or (self.args.checkpoint_freq and frames >= self.next_checkpoint):
            while self.args.checkpoint_freq and self.next_checkpoint <= frames:
                self.next_checkpoint += self.args.checkpoint_freq
            self.save()
        if self.stop.signum is not None:
            raise Stop()

    def write_eval(self, value, step):
        frames = step * self.repeat
        self.writer.add_scalar("eval/return", value, frames)
        elapsed = max(time.time() - self.start[1], 1e-9)
        if step > self.start[0]:
            self.writer.add_scalar("charts/SPS", int((step - self.start[0]) * self.repeat / elapsed), frames)
        self.writer.flush()

    def save(self):
        from omegaconf import OmegaConf

        loop = {"episode": self.episode, "episode_reward": self.workspace.env.env._episode_reward}
        state = {
            **workspace_state(self.workspace),
            "next_checkpoint": self.next_checkpoint,
            "loop": loop,
            "run_name": self.run_name,
            "cfg": OmegaConf.to_container(self.workspace.cfg, resolve=False),
            "meters": meters_state(self.workspace.logger),
        }
        temporary = self.checkpoint_path + ".tmp"
        self.torch.save(state, temporary)
        os.replace(temporary, self.checkpoint_path)  # a kill while writing keeps the last whole checkpoint
        print(
            f"[drq_compat] checkpoint at frame {self.workspace.step * self.repeat}: {self.checkpoint_path} "
            f"({os.path.getsize(self.checkpoint_path):,} bytes)",
            flush=True,
        )


def parse_sets(pairs):
    import yaml

    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"drq_compat.py: error: --set {pair!r} is not KEY=VALUE")
        if key in CONFIG_OVERRIDES:
            raise SystemExit(f"drq_compat.py: error: --set {key}=... is one of this file's own flags: use the flag")
        out[key] = yaml.safe_load(value)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--drq-dir", required=True, help="a checkout of denisyarats/drq (holds train.py, drq.py)")
    parser.add_argument("--env-id", default="cartpole-swingup", help="our DMC id, domain-task")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--total-timesteps", type=int, required=True, help="environment frames (their steps x repeat)")
    parser.add_argument("--action-repeat", type=int, default=8, help="their README: 8 for cartpole (config: 4)")
    parser.add_argument("--batch-size", type=int, default=128, help="their config's 128 (their paper: 512)")
    parser.add_argument("--eval-freq", type=int, default=10_000, help="frames between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    parser.add_argument("--checkpoint-freq", type=int, default=10_000, help="frames between checkpoints (0: none)")
    parser.add_argument("--resume", action="store_true", help="continue from <work-dir>/checkpoint.pt")
    parser.add_argument("--exp-name", default="drq-authors", help="the variant's name in the TensorBoard run's name")
    parser.add_argument("--log-dir", default="runs")
    parser.add_argument("--work-dir", default="drq_workspace", help="their Workspace's folder (their os.getcwd())")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="another config.yaml key (tests: num_seed_steps=20, ...)",
    )
    args = parser.parse_args(argv)
    drq_dir = os.path.abspath(args.drq_dir)
    if not os.path.isfile(os.path.join(drq_dir, "train.py")) or not os.path.isfile(os.path.join(drq_dir, "drq.py")):
        parser.error(f"--drq-dir {args.drq_dir} holds no train.py and drq.py: give a checkout of denisyarats/drq")
    for flag, value in (("--action-repeat", args.action_repeat), ("--eval-freq", args.eval_freq)):
        if value <= 0 or (flag == "--eval-freq" and value % args.action_repeat):
            parser.error(f"{flag} {value} must be positive (and --eval-freq a multiple of --action-repeat)")
    work_dir, log_dir = os.path.abspath(args.work_dir), os.path.abspath(args.log_dir)
    checkpoint_path = os.path.join(work_dir, "checkpoint.pt")
    if args.resume and not os.path.isfile(checkpoint_path):
        parser.error(f"--resume: {checkpoint_path} does not exist (start without --resume)")

    stop = StopRequest()
    import torch
    from torch.utils.tensorboard import SummaryWriter

    if args.threads:
        torch.set_num_threads(args.threads)
    saved = torch.load(checkpoint_path, weights_only=False) if args.resume else {}
    overrides = {
        "env": their_env_name(args.env_id),
        "action_repeat": args.action_repeat,
        "num_train_steps": args.total_timesteps // args.action_repeat,
        "batch_size": args.batch_size,
        "device": args.device,
        "seed": args.seed,
        "eval_frequency": args.eval_freq // args.action_repeat,
        "num_eval_episodes": args.eval_episodes,
        **parse_sets(args.set),
    }
    install_modules()
    sys.path.insert(0, drq_dir)
    cfg = load_config(drq_dir, overrides, args.total_timesteps, saved.get("cfg"))
    repeat = cfg.action_repeat  # the checkpoint's, on --resume
    os.makedirs(work_dir, exist_ok=True)
    os.chdir(work_dir)  # their Workspace works in os.getcwd()
    import train as their_train  # noqa: E402 (their module, found on the path just set)

    run_name = saved.get("run_name") or f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
    writer = SummaryWriter(os.path.join(log_dir, run_name), purge_step=saved["step"] * repeat if saved else None)
    if not saved:
        writer.add_text("drq", f"config.yaml with {overrides}")
    rows = keep_their_logs(work_dir, saved["step"] * repeat) if saved else {}
    workspace = their_train.Workspace(cfg)
    if saved:
        set_workspace_state(workspace, saved)
        restore_logs(workspace.logger, saved["meters"], rows)
        print(f"[drq_compat] resumed {run_name} at frame {workspace.step * repeat}", flush=True)
    driver = Driver(workspace, writer, args, {"run_name": run_name, **saved}, stop)
    started = time.time()
    try:
        workspace.run()
    except Stop:
        writer.close()
        print(
            f"[drq_compat] interrupted at frame {workspace.step * repeat}; resume with --resume", file=sys.stderr, flush=True
        )
        sys.exit(128 + stop.signum)
    stop.restore()
    if args.checkpoint_freq and at_episode_end(workspace.env):
        while driver.next_checkpoint <= workspace.step * repeat:
            driver.next_checkpoint += args.checkpoint_freq
        driver.save()  # before the last evaluation: a larger --total-timesteps resumes from here
    if workspace.step % cfg.eval_frequency == 0:  # their loop stops before its evaluation at the last step
        workspace.evaluate()
    writer.add_scalar("charts/wall_seconds", time.time() - started, workspace.step * repeat)
    writer.close()
    print(
        f"[drq_compat] finished {run_name} at frame {workspace.step * repeat} in "
        f"{time.time() - started:.0f} s; weights sha256 {weights_digest(workspace.agent)}",
        flush=True,
    )


if __name__ == "__main__":
    main()
