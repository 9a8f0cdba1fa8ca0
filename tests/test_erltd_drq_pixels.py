"""The pixel script: augmentation, frame-stack buffer, action repeat, the components it shares with the state script,
and tiny end-to-end runs on cartpole-swingup."""

import glob
import json
import os
import signal
import subprocess
import sys
import time

import dm_env
import numpy as np
import pytest
import torch
import torch.nn.functional as F

pytest.importorskip("dm_control")
import erltd_drq_pixels as pixels  # noqa: E402
from conftest import (  # noqa: E402
    ROOT,
    assert_one_line_error,
    assert_provenance_of_a_resumed_run,
    assert_resumed_frames_per_second_are_its_own,
    assert_scalars_as_uninterrupted,
    kill_after_the_first_checkpoint,
    offline_wandb_record,
)


def test_random_shift_moves_each_sample_by_whole_pixels_within_4_and_differently():
    torch.manual_seed(0)
    images = torch.randint(0, 256, (16, 9, 84, 84), dtype=torch.uint8)
    shifted = pixels.random_shift(images)
    padded = F.pad(images.float(), (4, 4, 4, 4), mode="replicate")
    shifts = []
    for i in range(16):
        found = [
            (dx, dy)
            for dx in range(9)
            for dy in range(9)
            if torch.allclose(shifted[i], padded[i, :, dy : dy + 84, dx : dx + 84], atol=1e-2)
        ]
        assert len(found) == 1, f"sample {i} is not an integer crop of the padded image"
        shifts.append(found[0])
    assert len(set(shifts)) > 4  # drawn per sample
    assert all(0 <= dx <= 8 and 0 <= dy <= 8 for dx, dy in shifts)  # offsets -4..4 around the centre


def test_frame_stack_buffer_returns_exactly_the_stored_frames_across_episode_boundaries():
    stack, channels = 3, 3
    buffer = pixels.FrameStackReplayBuffer(12, (channels, 4, 4), stack, 1, 15, torch.device("cpu"), episode_steps=4)
    frame = lambda k: np.full((channels, 4, 4), k, dtype=np.uint8)  # frame k is filled with the value k
    expected = []  # (obs stack values, next obs stack values) per transition
    k = 0
    for episode, length in enumerate([4, 2, 5, 4]):  # 15 transitions > capacity 12: the ring wraps
        history = [k] * stack  # a new episode starts with its first frame repeated
        k += 1
        for t in range(length):
            obs = np.concatenate([frame(v) for v in history])
            history_next = history[1:] + [k]
            next_obs = np.concatenate([frame(v) for v in history_next])
            buffer.add(obs[None], next_obs[None], np.zeros((1, 1)), np.zeros(1), np.zeros(1), [t == 0], [7])
            expected.append((history, history_next))
            history, k = history_next, k + 1
    expected = expected[-12:]  # the ring keeps the last 12 transitions, at positions 3..11 then 0..2
    order = list(range(3, 12)) + list(range(0, 3))
    obs = buffer.stacked(buffer.obs_frames[order])
    next_obs = buffer.stacked(buffer.next_obs_frames[order])
    for row, (h, h_next) in enumerate(expected):
        assert obs[row, ::channels, 0, 0].tolist() == h
        assert next_obs[row, ::channels, 0, 0].tolist() == h_next


class TaggedFrames:
    """A DMCPixels stand-in whose every rendered frame carries a unique id (base-256 digits in its 2 x 2 pixels),
    so that a stack read back from the frame ring names exactly the frames it holds."""

    next_id = 0

    def __init__(self, episode_steps: int, frame_stack: int, channels: int):
        self.episode_steps, self.stack, self.channels = episode_steps, frame_stack, channels

    def render(self):
        TaggedFrames.next_id += 1
        digits = [(TaggedFrames.next_id >> (8 * b)) & 255 for b in range(4)]
        return np.broadcast_to(np.array(digits, dtype=np.uint8).reshape(1, 2, 2), (self.channels, 2, 2)).copy()

    def reset(self):
        self.t, frame = 0, self.render()
        self.frames = [frame] * self.stack
        return np.concatenate(self.frames), {}

    def step(self, action):
        self.t += 1
        self.frames = self.frames[1:] + [self.render()]
        return np.concatenate(self.frames), 0.0, False, self.t == self.episode_steps, {}


@pytest.mark.parametrize(
    "writers,stack,episodes_per_member",
    [(1, 3, 1), (2, 3, 1), (3, 3, 1), (5, 3, 1), (5, 1, 1), (5, 4, 1), (5, 3, 2), (4, 4, 3)],
)
def test_frame_ring_matches_a_naive_buffer_with_the_population_writing_side_by_side(writers, stack, episodes_per_member):
    """Generations of `writers` envs through play_episodes (streams 0..M-1) and RL episodes (stream -1), in main's
    order, for many turns of the ring: every live transition's stacks equal those a naive buffer stored whole."""
    capacity, episode_steps, channels = 60, 7, 3
    buffer = pixels.FrameStackReplayBuffer(
        capacity, (channels, 2, 2), stack, 1, 2, torch.device("cpu"), episode_steps, writers=writers
    )
    naive = []  # (obs, next_obs) of every transition, in the order added

    def record(env_ids, obs, next_obs, *rest):
        naive.extend(zip(obs, next_obs))

    pop_envs = [TaggedFrames(episode_steps, stack, channels) for _ in range(writers)]
    rl_env = TaggedFrames(episode_steps, stack, channels)
    policy = lambda obs: np.zeros((len(obs), 1), dtype=np.float32)
    rng = np.random.default_rng(0)
    for generation in range(30):  # at least 30 x 8 transitions: several turns of the 60-transition ring
        budget = None if generation < 29 else int(rng.integers(1, writers * episode_steps))  # the last one is cut
        pixels.play_episodes(pop_envs, policy, episodes_per_member, budget, buffer, on_step=record)
        obs, first, done = rl_env.reset()[0], True, False
        for _ in range(int(rng.integers(1, episode_steps + 1))):  # the RL episode, sometimes cut short
            next_obs, _, _, done, _ = rl_env.step(np.zeros(1))
            buffer.add(obs[None], next_obs[None], np.zeros((1, 1)), [0.0], [False], [first], [-1])
            naive.append((obs, next_obs))
            obs, first = next_obs, False
        live = naive[-capacity:]
        positions = [(buffer.ptr - len(live) + k) % capacity for k in range(len(live))]
        got_obs = buffer.stacked(buffer.obs_frames[positions]).numpy()
        got_next = buffer.stacked(buffer.next_obs_frames[positions]).numpy()
        wrong = sum(not (np.array_equal(o, got_obs[k]) and np.array_equal(n, got_next[k])) for k, (o, n) in enumerate(live))
        assert wrong == 0, f"generation {generation}: {wrong} of {len(live)} live transitions have wrong frames"
    assert len(naive) > 3 * capacity


def test_a_dmc_step_with_discount_0_is_terminal_and_a_time_out_is_not():
    env = pixels.DMCPixels("cartpole-swingup", seed=0, action_repeat=8, size=16, fast_render=True)
    env.reset()
    dmc_step = env.env.step
    env.env.step = lambda action: dmc_step(action)._replace(step_type=dm_env.StepType.LAST, discount=0.0)
    assert env.step(np.zeros(1))[2:4] == (True, False)
    env.env.step = dmc_step
    env.reset()
    ends = [env.step(np.zeros(1))[2:4] for _ in range(env.episode_steps)]
    assert ends[-1] == (False, True) and ends[:-1] == [(False, False)] * (env.episode_steps - 1)


def test_a_task_without_a_time_limit_is_cut_at_1000_physics_steps(monkeypatch):
    suite = pixels.import_suite()
    load = suite.load
    monkeypatch.setattr(
        suite,
        "load",
        lambda domain, task, task_kwargs: load(domain, task, task_kwargs={**task_kwargs, "time_limit": float("inf")}),
    )
    env = pixels.DMCPixels("cartpole-swingup", seed=0, action_repeat=8, size=16, fast_render=True)
    assert env.env._step_limit == float("inf") and env.episode_steps == 125
    env.reset()
    ends = [env.step(np.zeros(1))[3] for _ in range(125)]
    assert ends == [False] * 124 + [True]


def test_buffer_of_100k_transitions_of_84x84_rgb_stays_under_2_5_gb():
    # the real buffer, its tensors on the meta device (sizes without memory), counted by the script's own buffer_bytes
    buffer = pixels.FrameStackReplayBuffer(100_000, (3, 84, 84), 3, 1, 15, torch.device("meta"), 125, writers=5)
    assert buffer.frames.shape[0] >= 100_000 + 100_000 // 125  # a frame per transition, one more per episode start
    assert 2.0e9 < pixels.buffer_bytes(buffer) < 2.5e9


def test_action_repeat_sums_rewards_and_renders_once_per_agent_step():
    repeated = pixels.DMCPixels("cartpole-swingup", seed=3, action_repeat=4, size=32, fast_render=True)
    single = pixels.DMCPixels("cartpole-swingup", seed=3, action_repeat=1, size=32, fast_render=True)
    repeated.reset(), single.reset()
    renders = []
    single_render = single.render
    single.render = lambda: renders.append(1) or single_render()
    action = np.array([0.7])
    obs, reward, terminated, truncated, _ = repeated.step(action)
    rewards = [single.step(action)[1] for _ in range(4)]
    assert reward == pytest.approx(sum(rewards)) and reward > 0
    assert len(renders) == 4 and obs.shape == (9, 32, 32) and obs.dtype == np.uint8
    assert not terminated and repeated.episode_steps == 250 and single.episode_steps == 1000
    # PlaNet's action repeat per domain
    assert pixels.DMCPixels("cartpole-swingup", 0, size=32, fast_render=True).action_repeat == 8
    assert pixels.DMCPixels("walker-walk", 0, size=32, fast_render=True).action_repeat == 2


def tiny_learner(**overrides):
    args = pixels.Args(**{**dict(num_q=2, critic_hidden=16, critic_layers=1, actor_hidden=16, feature_dim=4), **overrides})
    buffer = pixels.FrameStackReplayBuffer(10, (3, 16, 16), 1, 2, 15, torch.device("cpu"), 100)
    return pixels.EnsembleDrQ((3, 16, 16), 2, -np.ones(2), np.ones(2), args, buffer, torch.device("cpu"))


@pytest.mark.parametrize("mode", [dict(pop_size=0, num_q=2, backup="min"), dict(num_q=4)], ids=["drq", "erltd"])
def test_an_update_in_encoder_pieces_is_the_whole_batch_update_up_to_the_order_of_float_sums(mode):
    """--encoder-chunk: one update's losses and every gradient (encoder, critic heads, actor, temperature) against
    the update of the batch in one piece, relative error at most 1e-5, from the same random draws."""
    updates = {}
    for chunk in (0, 8):
        torch.manual_seed(0)
        drq = tiny_learner(encoder_chunk=chunk, **mode)
        rows = np.random.default_rng(0)
        frames = lambda: rows.integers(0, 256, (10, 3, 16, 16), dtype=np.uint8)
        drq.buffer.add(
            frames(), frames(), rows.uniform(-1, 1, (10, 2)), np.ones(10), np.zeros(10), [True] * 10, list(range(10))
        )
        pieces = []
        drq.critic.encoder.convs.register_forward_pre_hook(lambda module, inputs: pieces.append(len(inputs[0])))
        torch.manual_seed(1)
        drq.update(32)  # the critic step, then (update 0 of --policy-frequency 2) the actor and temperature step
        assert set(pieces) == ({8} if chunk else {32})
        grads = {name: p.grad for name, p in [*drq.critic.named_parameters(), *drq.actor.named_parameters()]}
        updates[chunk] = {**{k: v[0] for k, v in drq.stats.items()}, **grads, "log_alpha": drq.log_alpha.grad}
    whole, pieces = updates[0], updates[8]
    assert set(whole) == set(pieces) and len(whole) > 20
    for name, value in whole.items():
        assert (pieces[name] - value).norm() <= 1e-5 * value.norm(), name


def test_the_pixel_temperature_steps_on_its_own_loss_and_the_actor_on_its_own():
    """Alg. 1 l.21 with DrQ's actor: one backward pass, each parameter gets exactly its own loss's gradient."""
    torch.manual_seed(0)
    drq = tiny_learner(max_grad_norm=0.0)
    obs = torch.rand(6, 3, 16, 16) * 255
    alpha = drq.log_alpha.detach().exp()
    torch.manual_seed(1)
    actor_loss, log_prob = drq.actor_loss(obs, alpha)
    expected = torch.autograd.grad(actor_loss, list(drq.actor.parameters()))
    expected_alpha_grad = alpha * (-log_prob - drq.target_entropy).mean()
    torch.manual_seed(1)  # the same action noise again
    stats = drq.actor_and_alpha_step(obs)
    for p, g in zip(drq.actor.parameters(), expected):
        assert torch.allclose(p.grad, g, atol=1e-6)
    assert drq.log_alpha.grad.item() == pytest.approx(expected_alpha_grad.item(), rel=1e-5)
    assert stats["losses/alpha_loss"].item() == pytest.approx(expected_alpha_grad.item(), rel=1e-5)
    assert all(p.grad is None for p in drq.critic.parameters())  # critic and encoder are only read


@pytest.mark.parametrize(
    "overrides, takes_min",
    [
        (dict(backup="min"), True),
        (dict(backup="tv"), False),
        (dict(backup="min", actor_q="mean"), False),
        (dict(backup="tv", actor_q="min"), True),
    ],
)
def test_drq_mode_actor_maximises_the_min_of_the_heads_and_erltd_their_mean(overrides, takes_min):
    """With head 0 lifted by 6 over head 1, min_k Q = Q_1 and mean_k Q = Q_1 + 3: the loss tells which one the
    actor maximises (DrQ: the min of its two heads, for --backup min; the authors' ERL-TD: the mean)."""
    learner = tiny_learner(**overrides)
    with torch.no_grad():
        for layer in [*learner.critic.hidden, learner.critic.out]:  # head 0 := head 1
            layer.weight[0].copy_(layer.weight[1]), layer.bias[0].copy_(layer.bias[1])
        learner.critic.out.bias[0] += 6.0
    obs = torch.randint(0, 256, (8, 3, 16, 16), dtype=torch.uint8)
    torch.manual_seed(0)
    loss = learner.actor_loss(obs, torch.tensor(0.1))[0]
    learner.critic.out.bias.data[0] = learner.critic.out.bias.data[1]  # both heads equal: min = mean
    torch.manual_seed(0)
    equal_heads = learner.actor_loss(obs, torch.tensor(0.1))[0]
    assert (loss - equal_heads).item() == pytest.approx(0.0 if takes_min else -3.0, abs=1e-4)


def test_the_critic_loss_sums_the_heads_and_the_shifts_as_drq():
    learner = tiny_learner(num_q=3, num_augmentations=2)
    obs, actions = torch.randint(0, 256, (8, 3, 16, 16), dtype=torch.uint8), torch.rand(8, 2) * 2 - 1
    target = torch.randn(8)
    torch.manual_seed(0)
    loss = learner.critic_loss(obs, actions, target)[0]
    torch.manual_seed(0)
    expected = 0.0
    for _ in range(2):  # DrQ: mse(Q1, y) + mse(Q2, y) for each shift of s
        q = learner.critic(pixels.random_shift(obs), actions)
        expected = expected + sum(F.mse_loss(q[k], target) for k in range(3))
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)


def test_the_target_averages_the_bellman_targets_of_every_shift_of_the_next_observation_as_drq():
    """DrQ's K: each shift of s' gets its own a' and target; the critic regresses on their mean (min backup here, so
    that no sigma history enters)."""
    learner = tiny_learner(num_q=2, num_augmentations=3, backup="min")
    obs, next_obs = (torch.randint(0, 256, (8, 3, 16, 16), dtype=torch.uint8) for _ in range(2))
    actions, rewards, terminated = torch.rand(8, 2) * 2 - 1, torch.randn(8), (torch.rand(8) < 0.3).float()
    alpha = learner.log_alpha.detach().exp()
    torch.manual_seed(3)
    with torch.no_grad():
        q_next, log_prob = learner.target_values(next_obs)
    assert q_next.shape == (3, 2, 8) and log_prob.shape == (3, 8)
    per_shift = [
        rewards + learner.args.gamma * (1 - terminated) * (q.min(0).values - alpha * lp) for q, lp in zip(q_next, log_prob)
    ]
    seen = []
    critic_loss = learner.critic_loss
    learner.critic_loss = lambda o, a, target: seen.append(target) or critic_loss(o, a, target)
    torch.manual_seed(3)
    learner.critic_step(obs, actions, rewards, next_obs, terminated, torch.arange(8), None)
    assert torch.allclose(seen[0], torch.stack(per_shift).mean(0), atol=1e-5)
    assert not torch.allclose(seen[0], per_shift[0], atol=1e-3)  # the shifts do differ


def test_drq_initialisation_is_orthogonal_with_zero_biases_and_delta_orthogonal_convs():
    learner = tiny_learner(num_q=3)
    for name, m in learner.critic.named_modules():
        if isinstance(m, torch.nn.Conv2d):
            centre = m.weight[:, :, 1, 1].reshape(m.weight.shape[0], -1)
            rows = centre if centre.shape[0] <= centre.shape[1] else centre.T
            assert torch.allclose(rows @ rows.T, 2.0 * torch.eye(len(rows)), atol=1e-4), name  # ReLU gain sqrt 2
            off_centre = m.weight.detach().clone()
            off_centre[:, :, 1, 1] = 0
            assert off_centre.abs().sum() == 0 and m.bias.abs().sum() == 0, name
    for module in (learner.critic, learner.actor):
        for name, m in module.named_modules():
            if isinstance(m, (pixels.EnsembleLinear, torch.nn.Linear)):
                for weight in m.weight if isinstance(m, pixels.EnsembleLinear) else [m.weight]:
                    small = weight if weight.shape[0] <= weight.shape[1] else weight.T
                    assert torch.allclose(small @ small.T, torch.eye(len(small)), atol=1e-4), name
                assert m.bias.abs().sum() == 0, name
    assert all(torch.equal(a, b) for a, b in zip(learner.critic.parameters(), learner.critic_target.parameters()))
    torch_init = tiny_learner(num_q=3, init="torch")
    assert torch_init.critic.out.bias.abs().sum() > 0


def test_distillation_encodes_one_batch_per_step_for_all_students_and_no_next_observations():
    buffer = pixels.FrameStackReplayBuffer(50, (3, 16, 16), 1, 1, 15, torch.device("cpu"), 100)
    frames = np.random.default_rng(0).integers(0, 256, (40, 3, 16, 16), dtype=np.uint8)
    buffer.add(frames, frames, np.zeros((40, 1)), np.zeros(40), np.zeros(40), [True] * 40, list(range(40)))
    encoded, stacked = [], buffer.stacked
    buffer.stacked = lambda indices: stacked(indices) if not encoded.append(len(indices)) else None
    population = pixels.Actor(5, 8, 1, 16, [-1.0], [1.0], feature_dim=4)
    rl_actor = pixels.Actor(1, 8, 1, 16, [-1.0], [1.0], feature_dim=4)
    encode = lambda obs: obs.float().flatten(1)[:, :8] / 255
    first, last = pixels.distill(
        population,
        [1, 2, 3, 4],
        np.zeros(4, dtype=bool),
        0,
        rl_actor,
        buffer,
        pixels.PerMemberAdam(population.parameters(), 1e-3),
        pixels.Args(distill_steps=3, distill_batch_size=16),
        encode,
    )
    assert encoded == [16] * 4  # steps + 1 batches of 16 observations, shared by the 4 students
    assert first.shape == (4,) and (population.fc1.weight.grad[1:].abs().sum((1, 2)) > 0).all()


def tiny_args(**overrides):
    base = dict(
        env_id="cartpole-swingup",
        total_timesteps=2400,
        learning_starts=800,
        image_size=48,
        batch_size=8,
        buffer_size=1000,
        actor_hidden=16,
        critic_hidden=16,
        feature_dim=8,
        num_q=3,
        pop_size=2,
        distill_steps=1,
        distill_batch_size=4,
        eval_freq=0,
        eval_episodes=1,
        print_freq=0,
        fast_render=True,
        threads=2,
        cuda=False,
        log_dir=os.path.join(ROOT, "runs", "tests"),
    )
    base.update(overrides)
    return pixels.Args(**base)


def test_smoke_run_with_population_counts_env_frames(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # --capture-video writes under ./videos
    s = pixels.main(tiny_args(save_model=True, capture_video=True, bias_eval_freq=1600))
    assert s["action_repeat"] == 8 and s["frames"] == 2400
    assert s["population_frames"] > 0 and s["rl_frames"] + s["population_frames"] == s["frames"]
    assert s["generations"] >= 1 and np.isfinite(s["final_return"])
    rl_actor, elite, critic, saved = pixels.load_checkpoint(s["model_path"])
    assert elite is not None and saved["env_id"] == "cartpole-swingup" and critic.num_q == 3
    path = os.path.abspath(s["model_path"])  # the state script names the script that wrote it
    assert_one_line_error("erltd_continuous.py", ["--evaluate-checkpoint", path], "is a checkpoint of erltd_drq_pixels.py")
    evaluation = pixels.main(pixels.Args(evaluate_checkpoint=path, eval_episodes=1, fast_render=True))
    assert set(evaluation) == {"rl_return", "elite_return"} and all(np.isfinite(list(evaluation.values())))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(os.path.dirname(path))
    events.Reload()
    bias = [e.step for e in events.Scalars("q/bias")]
    assert bias and all(step >= 1600 for step in bias) and "q/normalized_bias" in events.Tags()["scalars"]
    videos = list((tmp_path / "videos").glob("*/eval-episode-*.mp4"))
    assert len(videos) == 2 and all(v.stat().st_size > 1000 for v in videos)  # the RL actor's and the elite's


def test_track_keeps_the_pixel_scalars_in_an_offline_wandb_run(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    s = pixels.main(
        tiny_args(
            track=True,
            log_dir=str(tmp_path),
            pop_size=0,
            num_q=2,
            backup="min",
            total_timesteps=1200,
            eval_freq=1000,
            bias_eval_freq=0,
        )
    )
    assert b"eval/return" in offline_wandb_record(str(tmp_path / s["run_name"]))
    assert_one_line_error(
        "erltd_drq_pixels.py",
        ["--track", "--total-timesteps", "10"],
        "--track needs wandb",
        PYTHONPATH=os.path.join(ROOT, "tests", "no_wandb"),
    )


@pytest.mark.parametrize("chunk", [128, 3], ids=["one-piece", "encoder-in-pieces"])
def test_smoke_run_plain_drq_is_deterministic(chunk):
    """Same seed, same run, with the encoder's batch of 8 in one piece and in pieces of 3 (--encoder-chunk)."""
    flags = dict(pop_size=0, num_q=2, backup="min", total_timesteps=1600, seed=2, encoder_chunk=chunk)
    runs = [pixels.main(tiny_args(**flags)) for _ in range(2)]
    assert runs[0]["population_frames"] == 0 and runs[0]["updates"] == (1600 - 800) // 8 + 1
    assert runs[0]["eval_history"] == runs[1]["eval_history"]


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--env-id", "nosuch-swingup"], "unknown DMC domain 'nosuch'"),
        (["--env-id", "cartpole-fly"], "tasks: balance, balance_sparse"),
        (["--num-q", "1"], "--backup tv needs an ensemble"),
        (["--pop-size", "1"], "leaves no student"),
        (["--batch-size", "0"], "--batch-size is 0"),
    ],
)
def test_bad_input_exits_with_one_line(flags, message):
    assert_one_line_error("erltd_drq_pixels.py", flags, message, MUJOCO_GL="egl")


def test_unusable_opengl_says_what_to_install_or_set():
    assert_one_line_error(
        "erltd_drq_pixels.py", ["--total-timesteps", "100"], "set MUJOCO_GL=egl or osmesa", MUJOCO_GL="nonsense"
    )


# ---------------------------------------------------------------- long runs: checkpoints, resume, signals, NaN guard
PIXEL_SCRIPT = os.path.join(ROOT, "erltd_drq_pixels.py")
TINY_PIXEL_FLAGS = [
    "--env-id",
    "cartpole-swingup",
    "--total-timesteps",
    "2400",
    "--learning-starts",
    "800",
    "--image-size",
    "48",
    "--batch-size",
    "8",
    "--buffer-size",
    "1000",
    "--actor-hidden",
    "16",
    "--critic-hidden",
    "16",
    "--feature-dim",
    "8",
    "--num-q",
    "3",
    "--pop-size",
    "2",
    "--distill-steps",
    "1",
    "--distill-batch-size",
    "4",
    "--eval-freq",
    "800",
    "--eval-episodes",
    "1",
    "--print-freq",
    "0",
    "--fast-render",
    "--threads",
    "1",
    "--no-cuda",
    "--save-model",
]


def pixel_script(*flags):
    return subprocess.Popen(
        [sys.executable, "-W", "ignore", PIXEL_SCRIPT, *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def summary_line(stdout):
    return json.loads(next(l for l in stdout.splitlines() if l.startswith("summary "))[len("summary ") :])


def test_a_pixel_run_killed_after_its_first_checkpoint_and_resumed_ends_bitwise_as_the_uninterrupted_run(tmp_path):
    whole = pixel_script(*TINY_PIXEL_FLAGS, "--checkpoint-freq", "1000", "--log-dir", str(tmp_path / "whole"))
    out, err = whole.communicate(timeout=600)
    assert whole.returncode == 0, err
    assert "checkpoint at frame " in out and " bytes)" in out  # the checkpoint's size is printed
    reference = summary_line(out)
    killed = pixel_script(*TINY_PIXEL_FLAGS, "--checkpoint-freq", "1000", "--log-dir", str(tmp_path / "killed"))
    run_dir = kill_after_the_first_checkpoint(killed, tmp_path / "killed")
    resumed_at = torch.load(os.path.join(run_dir, "checkpoint.pt"), weights_only=True)["loop"]["frames"]
    resumed = pixel_script("--resume", run_dir)
    out, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err
    summary = summary_line(out)
    assert summary["eval_history"] == reference["eval_history"] and summary["updates"] == reference["updates"]
    mine = torch.load(summary["model_path"], weights_only=True)
    theirs = torch.load(reference["model_path"], weights_only=True)
    for part in ("rl_actor", "critic", "population"):
        assert all(torch.equal(mine[part][k], theirs[part][k]) for k in theirs[part]), part
    assert_scalars_as_uninterrupted(run_dir, glob.glob(str(tmp_path / "whole" / "*"))[0], resumed_at)
    assert_resumed_frames_per_second_are_its_own(run_dir, resumed_at)
    assert_provenance_of_a_resumed_run(run_dir, "erltd_drq_pixels.py", resumed_at)


def test_sigterm_checkpoints_a_pixel_run_in_one_line(tmp_path):
    """Resuming is the exactness test's; here the signal path: checkpoint, one line, exit 143."""
    proc = pixel_script(
        *TINY_PIXEL_FLAGS,
        "--total-timesteps",
        "200000",
        "--checkpoint-freq",
        "0",
        "--eval-freq",
        "0",
        "--log-dir",
        str(tmp_path),
    )
    while not glob.glob(str(tmp_path / "*" / "events.*")):
        time.sleep(0.05)
    time.sleep(3)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    lines = [l for l in err.splitlines() if l.strip()]
    assert proc.returncode == 143 and "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith("interrupted at frame ") and "python erltd_drq_pixels.py --resume " in lines[0]
    run_dir = lines[0].split("--resume ")[1]
    ckpt = pixels.read_checkpoint(os.path.join(run_dir, "checkpoint.pt"), "--resume")
    assert ckpt["loop"]["frames"] == int(lines[0].split()[3].rstrip(";"))


def test_non_finite_pixel_losses_stop_the_run_in_one_line(tmp_path):
    proc = pixel_script(*TINY_PIXEL_FLAGS, "--q-lr", "1e30", "--policy-lr", "1e30", "--log-dir", str(tmp_path))
    out, err = proc.communicate(timeout=600)
    lines = [l for l in err.splitlines() if l.strip()]
    assert proc.returncode != 0 and "Traceback" not in err and len(lines) == 1, err
    assert "losses/" in lines[0] and "by frame" in lines[0] and "summary " not in out


@pytest.mark.parametrize(
    "kind, message",
    [
        ("empty", "is not a readable checkpoint"),
        ("garbage", "is not a readable checkpoint"),
        ("state", "is a checkpoint of erltd_continuous.py"),
        ("foreign", "is not a checkpoint of erltd_drq_pixels.py"),
    ],
)
def test_pixel_checkpoint_errors_are_one_line(tmp_path, kind, message):
    path = tmp_path / "checkpoint.pt"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "garbage":
        path.write_bytes(b"no checkpoint\n" * 50)
    elif kind == "state":
        torch.save({"script": "erltd_continuous.py", "weights": torch.randn(3)}, path)
    else:
        torch.save({"weights": torch.randn(3)}, path)
    assert_one_line_error("erltd_drq_pixels.py", ["--resume", str(path)], message)


def test_a_resumed_pixel_run_frees_the_checkpoint_it_loaded_once_restored(tmp_path, monkeypatch):
    from test_erltd_continuous import assert_the_loaded_checkpoint_is_freed_once_restored

    first = tiny_args(log_dir=str(tmp_path), total_timesteps=1200, checkpoint_freq=1200)
    resume_with = lambda run_dir: pixels.Args(resume=run_dir, total_timesteps=1600, cuda=False)
    assert_the_loaded_checkpoint_is_freed_once_restored(pixels, first, resume_with, tmp_path, monkeypatch)
