"""benchmark/drq_compat.py (DrQ's own code on today's stack, resumable) and the variant `drq-authors` of
benchmark/run.py. The layer's environment is checked against dm_control stepped directly and against our pixel
script's; the driver (budget, seed, evaluations at frames, checkpoint and exact resume) runs on a stand-in checkout
that calls the same modules and has the same Workspace shape as their train.py; a tiny real run of their code
runs where a checkout and its venv are given (ERLTD_DRQ_DIR, ERLTD_DRQ_PYTHON)."""

import csv
import glob
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from conftest import ROOT

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import drq_compat  # noqa: E402
import run  # noqa: E402

pytest.importorskip("omegaconf")  # the layer reads their config.yaml with OmegaConf (benchmark/requirements.txt)


def test_dmc2gym_repeats_the_action_sums_the_rewards_and_renders_after_the_repeat():
    from dm_control import suite

    env = drq_compat.dmc2gym_make(
        "cartpole", "swingup", seed=3, visualize_reward=False, from_pixels=True, height=84, width=84, frame_skip=8, camera_id=0
    )
    direct = suite.load("cartpole", "swingup", task_kwargs={"random": 3})
    np.testing.assert_array_equal(
        env.reset(), direct.reset() and direct.physics.render(84, 84, camera_id=0).transpose(2, 0, 1)
    )
    assert env._max_episode_steps == 125 and env.observation_space.shape == (3, 84, 84)
    rng = np.random.default_rng(0)
    for t in range(125):
        action = rng.uniform(-1, 1, size=(1,)).astype(np.float32)
        obs, reward, done, info = env.step(action)
        summed = sum(direct.step(action).reward for _ in range(8))
        assert reward == pytest.approx(summed, abs=1e-12) and done == (t == 124)
        np.testing.assert_array_equal(obs, direct.physics.render(84, 84, camera_id=0).transpose(2, 0, 1))
    assert info["TimeLimit.truncated"] is False  # dm_control's own limit (1000 physics steps) ended it too
    with pytest.raises(AssertionError):
        env.step(np.array([1.5], dtype=np.float32))  # dmc2gym refuses actions outside [-1, 1]


def test_dmc2gym_maps_actions_to_the_tasks_bounds_and_seeds_its_spaces():
    env = drq_compat.dmc2gym_make("cartpole", "swingup", seed=5, visualize_reward=False, from_pixels=True, frame_skip=2)
    wrapper = env.env
    wrapper._true_action_space.low[:], wrapper._true_action_space.high[:] = -2.0, 6.0
    np.testing.assert_allclose(wrapper._convert_action(np.array([-1.0, 0.0, 1.0], dtype=np.float32)), [-2, 2, 6])
    env.seed(5)
    first = [env.action_space.sample() for _ in range(3)]
    env.seed(5)
    np.testing.assert_array_equal(first, [env.action_space.sample() for _ in range(3)])


def test_the_layers_frames_are_our_pixel_scripts_frames():
    import erltd_drq_pixels as pixels

    ours = pixels.DMCPixels("cartpole-swingup", seed=2, frame_stack=3, size=84)  # default rendering, as the grid's
    theirs = drq_compat.dmc2gym_make(
        "cartpole", "swingup", seed=2, visualize_reward=False, from_pixels=True, frame_skip=ours.action_repeat
    )
    np.testing.assert_array_equal(ours.reset()[0][-3:], theirs.reset())
    for _ in range(5):
        action = np.array([0.7], dtype=np.float32)
        obs, reward, *_ = ours.step(action)
        their_obs, their_reward, _, _ = theirs.step(action)
        np.testing.assert_array_equal(obs[-3:], their_obs)
        assert reward == their_reward


def test_hydra_0_11_instantiate_calls_the_class_with_its_params(tmp_path):
    from omegaconf import OmegaConf

    (tmp_path / "made.py").write_text(
        "class Thing:\n    def __init__(self, size, inner):\n        self.size, self.inner = size, inner\n"
    )
    sys.path.insert(0, str(tmp_path))
    try:
        cfg = OmegaConf.create({"size": 3, "thing": {"class": "made.Thing", "params": {"size": "${size}", "inner": {"a": 1}}}})
        made = drq_compat.instantiate(cfg.thing)
        assert made.size == 3 and made.inner.a == 1
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("made", None)


def test_config_overrides_only_existing_keys_and_resume_keeps_the_checkpoints_config(tmp_path):
    (tmp_path / "config.yaml").write_text(
        "env: cartpole_swingup\nbatch_size: 128\nlr: 1e-3\nnum_train_steps: 9\n"
        "action_repeat: 4\nhydra:\n  run:\n    dir: ./runs/${now:%H}\n"
    )
    cfg = drq_compat.load_config(str(tmp_path), {"batch_size": 32, "num_train_steps": 5}, 40)
    assert cfg.batch_size == 32 and cfg.lr == 1e-3 and "hydra" not in cfg and cfg.num_train_steps == 5
    with pytest.raises(Exception):
        drq_compat.load_config(str(tmp_path), {"no_such_key": 1}, 40)  # struct mode, as hydra's strict=True
    resumed = drq_compat.load_config(
        str(tmp_path),
        {"batch_size": 512, "num_train_steps": 99},
        800,
        saved={"env": "cartpole_swingup", "batch_size": 32, "lr": 1e-3, "num_train_steps": 5, "action_repeat": 8},
    )
    assert resumed.batch_size == 32 and resumed.num_train_steps == 100  # only the budget: 800 frames / repeat 8
    with pytest.raises(SystemExit, match="one of this file's own flags"):
        drq_compat.parse_sets(["batch_size=64"])


# A stand-in for their checkout: train.py's Workspace (make_env with dmc2gym and utils.FrameStack, the logger's
# log/dump with its meters and CSV files, the agent's networks, log alpha and three Adam optimisers, the replay
# buffer's arrays, run() with its episode-end branch and evaluate()), small enough to run in a second.
STAND_IN = {
    "config.yaml": textwrap.dedent("""\
        env: cartpole_swingup
        action_repeat: 4
        num_train_steps: 1000
        num_seed_steps: 10
        replay_buffer_capacity: 500
        seed: 1
        eval_frequency: 50
        num_eval_episodes: 1
        device: cuda
        batch_size: 128
        agent:
          class: agent.Agent
          params:
            obs_dim: ???
            batch_size: ${batch_size}
        hydra:
          run:
            dir: ./runs/${now:%Y}
        """),
    "agent.py": textwrap.dedent("""\
        import numpy as np, torch
        class Agent:
            def __init__(self, obs_dim, batch_size):
                self.batch_size = batch_size
                self.actor, self.critic = torch.nn.Linear(obs_dim, 1), torch.nn.Linear(obs_dim + 1, 1)
                self.critic_target = torch.nn.Linear(obs_dim + 1, 1)
                self.log_alpha = torch.tensor(-2.0, requires_grad=True)
                self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=1e-3)
                self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=1e-3)
                self.log_alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=1e-3)
            def features(self, obs):
                return torch.as_tensor(np.asarray(obs, dtype=np.float32)[..., ::16, ::16].reshape(len(obs), -1) / 255)
            def act(self, obs):
                with torch.no_grad():
                    mean = torch.tanh(self.actor(self.features(obs[None])))[0]
                return (mean + 0.1 * torch.randn_like(mean)).clamp(-1, 1).numpy()
            def update(self, buffer, logger, step):
                idx = np.random.randint(0, buffer.capacity if buffer.full else buffer.idx, size=self.batch_size)
                x = self.features(buffer.obses[idx])
                a = torch.as_tensor(buffer.actions[idx])
                loss = (self.critic(torch.cat([x, a], 1)) - torch.as_tensor(buffer.rewards[idx])).pow(2).mean()
                self.critic_optimizer.zero_grad(); loss.backward(); self.critic_optimizer.step()
                actor_loss = -self.critic(torch.cat([x, torch.tanh(self.actor(x))], 1)).mean()
                self.actor_optimizer.zero_grad(); actor_loss.backward(); self.actor_optimizer.step()
                alpha_loss = self.log_alpha * 0.1
                self.log_alpha_optimizer.zero_grad(); alpha_loss.backward(); self.log_alpha_optimizer.step()
                for p, q in zip(self.critic.parameters(), self.critic_target.parameters()):
                    q.data.mul_(0.9).add_(0.1 * p.data)
                logger.log('train_critic/loss', loss, step)
        """),
    "utils.py": textwrap.dedent("""\
        from collections import deque
        import numpy as np, gym
        class FrameStack(gym.Wrapper):
            def __init__(self, env, k):
                gym.Wrapper.__init__(self, env)
                self._k, self._frames = k, deque([], maxlen=k)
                self._max_episode_steps = env._max_episode_steps
            def reset(self):
                obs = self.env.reset()
                for _ in range(self._k):
                    self._frames.append(obs)
                return np.concatenate(list(self._frames), axis=0)
            def step(self, action):
                obs, reward, done, info = self.env.step(action)
                self._frames.append(obs)
                return np.concatenate(list(self._frames), axis=0), reward, done, info
        """),
    "drq.py": "",
    "train.py": textwrap.dedent("""\
        import csv, os, random
        from collections import defaultdict
        import numpy as np, torch
        import dmc2gym, hydra, utils, torchvision
        class Meter:
            def __init__(self):
                self._sum, self._count = 0, 0
            def update(self, value, n=1):
                self._sum += value; self._count += n
        class Group:
            def __init__(self, name):
                self._meters, self._csv_writer = defaultdict(Meter), None
                self._csv_file = open(name + '.csv', 'w')
            def dump(self, step):
                if not self._meters:
                    return
                data = {k.split('/')[-1]: m._sum / max(1, m._count) for k, m in self._meters.items()}
                data['step'] = step
                if self._csv_writer is None:
                    self._csv_writer = csv.DictWriter(self._csv_file, fieldnames=sorted(data), restval=0.0)
                    self._csv_writer.writeheader()
                self._csv_writer.writerow(data); self._csv_file.flush(); self._meters.clear()
        class Logger:
            def __init__(self, action_repeat):
                self._train_mg, self._eval_mg, self.repeat = Group('train'), Group('eval'), action_repeat
            def log(self, key, value, step, n=1, log_frequency=1):
                value = value.item() if torch.is_tensor(value) else value
                (self._train_mg if key.startswith('train') else self._eval_mg)._meters[key].update(value, n)
            def dump(self, step, save=True, ty=None):
                self._train_mg.dump(step * self.repeat); self._eval_mg.dump(step * self.repeat)
        class Buffer:
            def __init__(self, obs_shape, capacity):
                self.capacity, self.idx, self.full = capacity, 0, False
                self.obses = np.empty((capacity, *obs_shape), dtype=np.uint8)
                self.next_obses = np.empty((capacity, *obs_shape), dtype=np.uint8)
                self.actions = np.empty((capacity, 1), dtype=np.float32)
                self.rewards = np.empty((capacity, 1), dtype=np.float32)
                self.not_dones = np.empty((capacity, 1), dtype=np.float32)
                self.not_dones_no_max = np.empty((capacity, 1), dtype=np.float32)
            def add(self, obs, action, reward, next_obs, done, done_no_max):
                for name, value in (('obses', obs), ('actions', action), ('rewards', reward),
                                    ('next_obses', next_obs), ('not_dones', not done),
                                    ('not_dones_no_max', not done_no_max)):
                    np.copyto(getattr(self, name)[self.idx], value)
                self.idx = (self.idx + 1) % self.capacity
                self.full = self.full or self.idx == 0
        class Workspace:
            def __init__(self, cfg):
                self.work_dir, self.cfg = os.getcwd(), cfg
                self.logger = Logger(cfg.action_repeat)
                torch.manual_seed(cfg.seed); np.random.seed(cfg.seed); random.seed(cfg.seed)
                domain, task = cfg.env.split('_', 1)
                self.env = utils.FrameStack(dmc2gym.make(domain_name=domain, task_name=task, seed=cfg.seed,
                                                         visualize_reward=False, from_pixels=True, height=32,
                                                         width=32, frame_skip=cfg.action_repeat), k=2)
                self.env.seed(cfg.seed)
                cfg.agent.params.obs_dim = 6 * 2 * 2
                self.agent = hydra.utils.instantiate(cfg.agent)
                self.replay_buffer = Buffer((6, 32, 32), cfg.replay_buffer_capacity)
                self.step = 0
            def evaluate(self):
                total = 0
                for _ in range(self.cfg.num_eval_episodes):
                    obs, done = self.env.reset(), False
                    while not done:
                        obs, reward, done, _ = self.env.step(self.agent.act(obs))
                        total += reward
                self.logger.log('eval/episode_reward', total / self.cfg.num_eval_episodes, self.step)
                self.logger.dump(self.step)
            def run(self):
                episode, episode_reward, episode_step, done = 0, 0, 1, True
                while self.step < self.cfg.num_train_steps:
                    if done:
                        if self.step > 0:
                            self.logger.log('train/duration', 0.0, self.step)
                            self.logger.dump(self.step)
                        if self.step % self.cfg.eval_frequency == 0:
                            self.logger.log('eval/episode', episode, self.step)
                            self.evaluate()
                        self.logger.log('train/episode_reward', episode_reward, self.step)
                        obs, done, episode_reward, episode_step = self.env.reset(), False, 0, 0
                        episode += 1
                        self.logger.log('train/episode', episode, self.step)
                    if self.step < self.cfg.num_seed_steps:
                        action = self.env.action_space.sample()
                    else:
                        action = self.agent.act(obs)
                        self.agent.update(self.replay_buffer, self.logger, self.step)
                    next_obs, reward, done, info = self.env.step(action)
                    done_no_max = 0 if episode_step + 1 == self.env._max_episode_steps else float(done)
                    episode_reward += reward
                    self.replay_buffer.add(obs, action, reward, next_obs, float(done), done_no_max)
                    obs = next_obs
                    episode_step += 1
                    self.step += 1
        @hydra.main(config_path='config.yaml', strict=True)
        def main(cfg):
            Workspace(cfg).run()
        """),
}


@pytest.fixture
def stand_in_checkout(tmp_path):
    folder = tmp_path / "drq"
    folder.mkdir()
    for name, text in STAND_IN.items():
        (folder / name).write_text(text)
    return folder


def compat(checkout, workdir, *flags, background=False, env=None):
    """drq_compat.py in a subprocess (their modules are imported into sys.modules: one process per run)."""
    cmd = [
        sys.executable,
        "-W",
        "ignore",
        os.path.join(ROOT, "benchmark", "drq_compat.py"),
        "--drq-dir",
        str(checkout),
        "--env-id",
        "cartpole-swingup",
        "--action-repeat",
        "50",
        "--eval-freq",
        "1000",
        "--eval-episodes",
        "1",
        "--batch-size",
        "8",
        "--checkpoint-freq",
        "1000",
        *flags,
    ]
    os.makedirs(workdir, exist_ok=True)
    if background:
        return subprocess.Popen(cmd, cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    result = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def eval_returns(workdir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs = glob.glob(os.path.join(workdir, "runs", "*"))
    assert len(runs) == 1
    events = EventAccumulator(runs[0])
    events.Reload()
    return os.path.basename(runs[0]), [(s.step, s.value) for s in events.Scalars("eval/return")]


def their_log(workdir, name):
    return open(os.path.join(workdir, "drq_workspace", name)).read().splitlines()


def digest(stdout):
    return stdout.strip().splitlines()[-1].split("weights sha256 ")[1]


def test_the_budget_seed_and_evaluations_at_frames_reach_their_workspace(stand_in_checkout, tmp_path):
    out = compat(stand_in_checkout, tmp_path / "a", "--total-timesteps", "3000", "--seed", "4")
    name, points = eval_returns(tmp_path / "a")
    assert name.startswith("cartpole-swingup__drq-authors__4__")
    # 60 of their steps at repeat 50; evaluations every 20 steps from step 0, and the compat's one at the end
    assert [frame for frame, _ in points] == [0, 1000, 2000, 3000]
    assert "finished" in out and "at frame 3000" in out
    again = compat(stand_in_checkout, tmp_path / "b", "--total-timesteps", "3000", "--seed", "4")
    assert digest(again) == digest(out) and eval_returns(tmp_path / "b")[1] == points  # the seed decides the run
    other = compat(stand_in_checkout, tmp_path / "c", "--total-timesteps", "3000", "--seed", "5")
    assert digest(other) != digest(out)


def test_a_killed_run_resumes_bitwise_and_a_finished_one_extends(stand_in_checkout, tmp_path):
    whole = compat(stand_in_checkout, tmp_path / "whole", "--total-timesteps", "4000")
    _, whole_points = eval_returns(tmp_path / "whole")
    job = compat(stand_in_checkout, tmp_path / "killed", "--total-timesteps", "4000", background=True)
    checkpoint = tmp_path / "killed" / "drq_workspace" / "checkpoint.pt"
    deadline = time.time() + 120
    while not checkpoint.exists() and job.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    job.send_signal(signal.SIGKILL)  # no chance to save: the last periodic checkpoint is all there is
    job.wait()
    assert checkpoint.exists()
    resumed = compat(stand_in_checkout, tmp_path / "killed", "--total-timesteps", "4000", "--resume")
    assert "resumed" in resumed and digest(resumed) == digest(whole)
    assert eval_returns(tmp_path / "killed")[1] == whole_points
    for name in ("train.csv", "eval.csv"):  # their logs too, episode counts and the first reward after the restart
        assert their_log(tmp_path / "killed", name) == their_log(tmp_path / "whole", name), name
    assert [row.split(",")[-1] for row in their_log(tmp_path / "killed", "eval.csv")[1:]] == [
        "0",
        "1000",
        "2000",
        "3000",
        "4000",
    ]
    compat(stand_in_checkout, tmp_path / "short", "--total-timesteps", "2000")
    extended = compat(stand_in_checkout, tmp_path / "short", "--total-timesteps", "4000", "--resume")
    assert digest(extended) == digest(whole) and eval_returns(tmp_path / "short")[1] == whole_points
    for name in ("train.csv", "eval.csv"):
        assert their_log(tmp_path / "short", name) == their_log(tmp_path / "whole", name), name


def test_it_renders_where_mujoco_gl_is_unset_as_our_pixel_script_does(stand_in_checkout, tmp_path):
    unset = {key: value for key, value in os.environ.items() if key != "MUJOCO_GL"}
    out = compat(stand_in_checkout, tmp_path / "a", "--total-timesteps", "1000", env=unset)
    assert "finished" in out


def test_a_failed_resume_can_be_resumed_again_keeping_their_tensorboard_files(tmp_path):
    work = tmp_path / "drq_workspace"
    (work / "tb").mkdir(parents=True)
    (work / "tb" / "events.before").write_text("a")
    (work / "eval.csv").write_text("episode,episode_reward,step\n0,1.5,0\n1,2.5,1000\n2,3.5,2000\n")
    rows = drq_compat.keep_their_logs(str(work), 2000)
    (work / "tb").mkdir()  # the resumed run's logger, which then failed (a missing OpenGL, say)
    (work / "tb" / "events.failed").write_text("b")
    assert drq_compat.keep_their_logs(str(work), 2000) == rows
    assert sorted(os.listdir(work / "tb-until-frame-2000")) == ["events.before", "events.failed"]
    assert rows["eval"] == [["episode", "episode_reward", "step"], ["0", "1.5", "0"], ["1", "2.5", "1000"]]


def test_a_signal_checkpoints_at_the_next_episode_start_and_exits(stand_in_checkout, tmp_path):
    job = compat(stand_in_checkout, tmp_path, "--total-timesteps", "100000", "--checkpoint-freq", "0", background=True)
    while not glob.glob(str(tmp_path / "runs" / "*" / "events.*")) and job.poll() is None:
        time.sleep(0.05)  # the TensorBoard run opens just before their run() starts
    time.sleep(1.0)
    job.send_signal(signal.SIGTERM)
    out, _ = job.communicate(timeout=120)
    assert job.returncode == 128 + signal.SIGTERM and "checkpoint at frame" in out, out
    assert (tmp_path / "drq_workspace" / "checkpoint.pt").exists()


def test_bad_input_is_one_line(stand_in_checkout, tmp_path):
    for flags, message in (
        (["--drq-dir", str(tmp_path)], "holds no train.py and drq.py"),
        (["--drq-dir", str(stand_in_checkout), "--resume"], "does not exist"),
        (["--drq-dir", str(stand_in_checkout), "--eval-freq", "12"], "multiple of"),
    ):
        result = subprocess.run(
            [sys.executable, os.path.join(ROOT, "benchmark", "drq_compat.py"), "--total-timesteps", "100", *flags],
            capture_output=True,
            text=True,
            cwd=tmp_path,
        )
        assert result.returncode != 0 and "Traceback" not in result.stderr and message in result.stderr


def test_run_py_variant_drq_authors_needs_its_venv_and_checkout(tmp_path, capsys):
    with pytest.raises(SystemExit):
        run.main(
            [
                "--env-ids",
                "cartpole-swingup",
                "--variants",
                "drq-authors",
                "--drq-python",
                sys.executable,
                "--drq-dir",
                str(tmp_path),
                "--out",
                str(tmp_path),
            ]
        )
    assert "needs --drq-python and a --drq-dir that holds train.py" in capsys.readouterr().err


def test_run_py_runs_resumes_and_records_the_drq_job(stand_in_checkout, tmp_path):
    import json

    grid = [
        "--env-ids",
        "cartpole-swingup",
        "--seeds",
        "1",
        "--variants",
        "drq-authors",
        "--extra",
        "--batch-size 8",
        "--drq-python",
        sys.executable,
        "--drq-dir",
        str(stand_in_checkout),
        "--drq-extra",
        "--action-repeat 50 --eval-freq 1000 --eval-episodes 1 --checkpoint-freq 1000",
        "--out",
        str(tmp_path / "grid"),
    ]
    job = tmp_path / "grid" / "cartpole-swingup" / "drq-authors" / "seed1"
    assert run.main(grid + ["--total-timesteps", "2000"]) == 0
    assert (job / "done.json").exists() and (job / "drq_workspace" / "checkpoint.pt").exists()
    [record] = json.load(open(job / "provenance.json"))
    assert record["code_dir"] == str(stand_in_checkout) and record["code_commit"] is None  # not a git checkout
    assert record["python"] and record["packages_sha256"] and record["threads"] == 1
    assert "kornia" in record and record["resumed_from"] is None  # DrQ's code shifts with kornia: its version named
    (job / "done.json").unlink()  # as if stopped: the same command with more frames resumes it
    assert run.main(grid + ["--total-timesteps", "3000"]) == 0
    assert "[benchmark/run.py] resuming from drq_workspace/checkpoint.pt" in open(job / "log.txt").read()
    start, resume = json.load(open(job / "provenance.json"))  # the resume's record is added, the start's kept
    assert start == record and resume["resumed_from"] == "drq_workspace/checkpoint.pt"
    assert resume["started"] >= record["started"] and resume["packages_sha256"] == record["packages_sha256"]
    assert [frame for frame, _ in eval_returns(job)[1]] == [0, 1000, 2000, 3000]


REAL_DIR, REAL_PYTHON = os.environ.get("ERLTD_DRQ_DIR"), os.environ.get("ERLTD_DRQ_PYTHON")


@pytest.mark.skipif(
    not (REAL_DIR and REAL_PYTHON),
    reason="their code runs where ERLTD_DRQ_DIR (a checkout of "
    "denisyarats/drq) and ERLTD_DRQ_PYTHON (its venv's python) are set",
)
def test_their_real_code_runs_tiny_and_resumes_bitwise(tmp_path):
    tiny = [
        "--set",
        "num_seed_steps=20",
        "--set",
        "critic.params.hidden_dim=32",
        "--set",
        "actor.params.hidden_dim=32",
        "--set",
        "encoder.params.feature_dim=8",
        "--set",
        "replay_buffer_capacity=200",
    ]

    def real(workdir, *flags):
        cmd = [
            REAL_PYTHON,
            "-W",
            "ignore",
            os.path.join(ROOT, "benchmark", "drq_compat.py"),
            "--drq-dir",
            REAL_DIR,
            "--action-repeat",
            "50",
            "--eval-freq",
            "1000",
            "--eval-episodes",
            "1",
            "--batch-size",
            "8",
            "--checkpoint-freq",
            "1000",
            *tiny,
            *flags,
        ]
        os.makedirs(workdir, exist_ok=True)
        result = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, result.stdout + result.stderr
        return result.stdout

    whole = real(tmp_path / "whole", "--total-timesteps", "3000", "--seed", "2")
    assert [f for f, _ in eval_returns(tmp_path / "whole")[1]] == [0, 1000, 2000, 3000]
    real(tmp_path / "short", "--total-timesteps", "2000", "--seed", "2")
    extended = real(tmp_path / "short", "--total-timesteps", "3000", "--resume")
    assert digest(extended) == digest(whole)
    assert eval_returns(tmp_path / "short")[1] == eval_returns(tmp_path / "whole")[1]
    assert their_log(tmp_path / "short", "eval.csv") == their_log(tmp_path / "whole", "eval.csv")
    assert without_durations(tmp_path / "short") == without_durations(tmp_path / "whole")


def without_durations(workdir):
    """Their train.csv less its wall-clock column."""
    table = [row.split(",") for row in their_log(workdir, "train.csv")]
    column = table[0].index("duration")
    return [row[:column] + row[column + 1 :] for row in table]


def test_speed_times_their_whole_window_their_log_written_to_its_end(stand_in_checkout, monkeypatch):
    """benchmark/speed.py's run of their code: their loop writes an episode's row when the next episode starts, so
    the run goes one agent step past the window and their train.csv reaches the window's end (without it, a window of
    one episode left no row at all: a 50-minute round at batch 512 lost, 2026-12-22)."""
    sys.path.insert(0, os.path.join(ROOT, "benchmark"))
    import speed

    seen = {}

    def rows_of(train_csv, seed_frames, end_frame):
        seen["steps"] = [float(row["step"]) for row in csv.DictReader(open(train_csv))]
        seen["window"] = (seed_frames, end_frame)
        return 1.0

    monkeypatch.setattr(speed, "learning_frames_per_second", rows_of)
    assert speed.run_drq(sys.executable, str(stand_in_checkout), "cartpole-swingup", 8, 1000, seed=1) == 1.0
    assert seen["window"] == (8000, 9000) and max(seen["steps"]) == 9000
