"""The specification of ERL-TD on SAC that the state script alone meets, as tests: hand-computed expectations for its
pieces, then tiny end-to-end runs of the script (what both scripts meet is in test_both_scripts.py)."""

import glob
import json
import math
import os
import signal
import subprocess
import sys
import time
import typing

import numpy as np
import pytest
import torch
import torch.nn as nn

import erltd_continuous as erl
import erltd_drq_pixels as pixels
from conftest import (
    ROOT,
    assert_one_line_error,
    assert_provenance_of_a_resumed_run,
    assert_resumed_frames_per_second_are_its_own,
    assert_scalars_as_uninterrupted,
    kill_after_the_first_checkpoint,
    offline_wandb_record,
)


# Helpers of either script (`script` is erl or pixels) serve test_both_scripts.py too.
def new_actor(script, n, obs_dim, act_dim, hidden):
    """n stacked policies; on pixels, heads on conv features of size obs_dim."""
    low, high = [-1.0] * act_dim, [1.0] * act_dim
    if script is pixels:
        return pixels.Actor(n, obs_dim, act_dim, hidden, low, high, feature_dim=8)
    return erl.Actor(n, obs_dim, act_dim, hidden, low, high)


def new_buffer(script, capacity, obs_dim, act_dim, history_len):
    """The script's replay buffer; on pixels, observations are one stacked frame of obs_dim channels of 1 x 1."""
    if script is pixels:
        return pixels.FrameStackReplayBuffer(
            capacity, (obs_dim, 1, 1), 1, act_dim, history_len, torch.device("cpu"), episode_steps=1000
        )
    return erl.ReplayBuffer(capacity, obs_dim, act_dim, history_len, torch.device("cpu"))


def add_rows(script, buffer, obs, next_obs, actions, rewards, terminated):
    if script is pixels:
        frames = lambda x: np.clip(np.asarray(x) * 10 + 128, 0, 255).astype(np.uint8)[:, :, None, None]
        n = len(obs)
        return buffer.add(frames(obs), frames(next_obs), actions, rewards, terminated, [True] * n, list(range(n)))
    return buffer.add(obs, next_obs, actions, rewards, terminated)


def run_distill(
    script,
    population,
    students,
    teacher_is_elite,
    elite,
    rl_actor,
    buffer,
    optimizer,
    steps,
    batch_size,
    noise_sharing="independent",
):
    encode = dict(encode=lambda obs: obs.float().flatten(1) / 25.5 - 5) if script is pixels else {}
    args = script.Args(distill_steps=steps, distill_batch_size=batch_size, distill_noise=noise_sharing)
    return script.distill(population, students, teacher_is_elite, elite, rl_actor, buffer, optimizer, args, **encode)


# ---------------------------------------------------------------- replay buffer and sigma histories
def filled_buffer(script, n=6, history_len=3):
    buffer = new_buffer(script, 10, obs_dim=2, act_dim=1, history_len=history_len)
    rows = np.arange(n, dtype=np.float32)
    add_rows(script, buffer, np.stack([rows, rows], 1), np.stack([rows, rows], 1) + 1, rows[:, None], rows, np.zeros(n))
    return buffer


def small_learner(script, **sizes):
    """A learner of either script with small networks and ten stored transitions (pixels: 16 x 16 RGB, stack 1)."""
    torch.manual_seed(0)
    sizes = dict(critic_hidden=8, critic_layers=1, actor_hidden=8, **sizes)
    cpu, rows = torch.device("cpu"), np.random.default_rng(0)
    if script is pixels:
        args = pixels.Args(**sizes, feature_dim=4)
        buffer = pixels.FrameStackReplayBuffer(20, (3, 16, 16), 1, 2, args.sigma_history_len, cpu, episode_steps=100)
        frames = lambda: rows.integers(0, 256, (10, 3, 16, 16), dtype=np.uint8)
        buffer.add(frames(), frames(), rows.uniform(-1, 1, (10, 2)), np.ones(10), np.zeros(10), [True] * 10, list(range(10)))
        return pixels.EnsembleDrQ((3, 16, 16), 2, -np.ones(2), np.ones(2), args, buffer, cpu)
    args = erl.Args(**sizes)
    buffer = erl.ReplayBuffer(20, 3, 2, args.sigma_history_len, cpu)
    buffer.add(rows.normal(size=(10, 3)), rows.normal(size=(10, 3)), rows.uniform(-1, 1, (10, 2)), np.ones(10), np.zeros(10))
    return erl.EnsembleSAC(3, 2, -np.ones(2), np.ones(2), args, buffer, cpu)


# ---------------------------------------------------------------- networks
@pytest.mark.parametrize("norm, activation", [("layernorm", "leaky_relu"), ("none", "relu")])  # authors', CleanRL's
def test_batched_ensemble_equals_k_independent_mlps(norm, activation):
    torch.manual_seed(0)
    k, obs_dim, act_dim, hidden = 3, 5, 2, 16
    critic = erl.EnsembleCritic(k, obs_dim, act_dim, hidden, layers=2, norm=norm, activation=activation)
    with torch.no_grad():  # give the LayerNorms non-trivial affine parameters
        for p in list(critic.norm_weight) + list(critic.norm_bias):
            p.normal_()
    obs, action = torch.randn(7, obs_dim), torch.randn(7, act_dim)
    q = critic(obs, action)
    assert q.shape == (k, 7)
    for i in range(k):
        mlp = []
        for layer, w, b in zip(critic.hidden, critic.norm_weight, critic.norm_bias):
            linear = nn.Linear(layer.weight.shape[1], layer.weight.shape[2])
            layer_norm = nn.LayerNorm(layer.weight.shape[2])
            with torch.no_grad():
                linear.weight.copy_(layer.weight[i].T), linear.bias.copy_(layer.bias[i, 0])
                layer_norm.weight.copy_(w[i, 0]), layer_norm.bias.copy_(b[i, 0])
            mlp += [linear] + ([layer_norm] if norm == "layernorm" else [])
            mlp += [nn.LeakyReLU() if activation == "leaky_relu" else nn.ReLU()]
        out = nn.Linear(hidden, 1)
        with torch.no_grad():
            out.weight.copy_(critic.out.weight[i].T), out.bias.copy_(critic.out.bias[i, 0])
        expected = nn.Sequential(*mlp, out)(torch.cat([obs, action], -1)).squeeze(-1)
        assert torch.allclose(q[i], expected, atol=1e-5)


@pytest.mark.parametrize("low, high", [([-2.0, -2.0], [2.0, 2.0]), ([-1.0, 0.0], [3.0, 0.5])])
def test_actor_draws_noise_per_sample_and_corrects_the_log_prob_for_tanh(low, high):
    torch.manual_seed(0)
    actor = erl.Actor(1, 3, 2, 16, action_low=low, action_high=high)
    low, high = torch.tensor(low), torch.tensor(high)
    scale, bias = (high - low) / 2, (high + low) / 2
    obs = torch.randn(1, 1, 3).expand(1, 500, 3)  # the same state 500 times
    action, log_prob = actor.sample(obs)
    assert action.std(1).min() > 0  # per-sample noise (the authors share one z across the batch)
    assert (action >= low).all() and (action <= high).all()
    # density of a = scale tanh(u) + bias, u ~ N(m, s): check against torch's transformed distribution
    mean, log_std = actor(obs)
    base = torch.distributions.Normal(mean, log_std.exp())
    u = torch.atanh(((action - bias) / scale).clamp(-0.999999, 0.999999))
    expected = (base.log_prob(u) - torch.log(scale * (1 - torch.tanh(u) ** 2))).sum(-1)
    assert torch.allclose(log_prob, expected, atol=1e-3)
    assert torch.allclose(actor.deterministic_action(obs), scale * torch.tanh(mean) + bias)


@pytest.mark.parametrize("correction", ["exact", "epsilon"])
def test_log_prob_tanh_correction_exact_or_bounded_as_the_authors(correction):
    """log pi(a|s) = log N(u; m, s) - log(scale (1 - tanh(u)^2)); --tanh-correction epsilon adds the authors' 1e-7
    inside the log, which bounds the correction of a saturated action at -log 1e-7 (exact: it keeps growing)."""
    actor = erl.Actor(1, 3, 2, 16, [-2, -2], [2, 2], tanh_correction=correction)
    with torch.no_grad():  # mean 0.5 (dim 0) and 12 (dim 1, saturated), std 1, whatever the state
        actor.mean_head.weight.zero_(), actor.log_std_head.weight.zero_(), actor.log_std_head.bias.zero_()
        actor.mean_head.bias.copy_(torch.tensor([0.5, 12.0]).view(1, 1, 2))
    _, log_prob = actor.sample(torch.randn(1, 4, 3), noise=torch.zeros(1, 4, 2))  # u = the mean
    eps = 1e-7 if correction == "epsilon" else 0.0
    expected = sum(-0.5 * math.log(2 * math.pi) - math.log(2 * (1 - math.tanh(u) ** 2) + eps) for u in (0.5, 12.0))
    # (float32: tanh(12) is 1, so the epsilon case is log 1e-7 there, 3e-3 from float64)
    assert log_prob.shape == (1, 4) and torch.allclose(log_prob, torch.full((1, 4), expected), atol=5e-3)
    args = erl.Args(num_q=2, critic_hidden=8, actor_hidden=16, tanh_correction=correction)
    sac = erl.EnsembleSAC(
        3, 2, -2 * np.ones(2), 2 * np.ones(2), args, erl.ReplayBuffer(10, 3, 2, 15, "cpu"), torch.device("cpu")
    )
    for net in (sac.actor, sac.actor_target):  # the flag reaches the actors whose log pi the losses use
        net.load_state_dict(actor.state_dict())
        assert torch.allclose(net.sample(torch.randn(1, 4, 3), torch.zeros(1, 4, 2))[1], log_prob)


def test_tanh_log_std_lies_in_cleanrl_bounds_and_starts_at_its_midpoint():
    torch.manual_seed(0)
    actor = erl.Actor(1, 3, 2, 16, [-1, -1], [1, 1], log_std="tanh")
    with torch.no_grad():
        actor.log_std_head.weight.mul_(1000.0)  # push the pre-activations far out on both sides
    log_std = actor(torch.randn(1, 200, 3))[1]
    assert log_std.min() >= -5.0 and log_std.max() <= 2.0 and log_std.min() < -4.9 and log_std.max() > 1.9
    with torch.no_grad():
        actor.log_std_head.weight.zero_(), actor.log_std_head.bias.zero_()
    assert torch.allclose(actor(torch.randn(1, 4, 3))[1], torch.tensor(-1.5))  # CleanRL: std 0.22 at zero
    clamped = erl.Actor(1, 3, 2, 16, [-1, -1], [1, 1])
    with torch.no_grad():
        clamped.log_std_head.weight.zero_(), clamped.log_std_head.bias.zero_()
    assert torch.allclose(clamped(torch.randn(1, 4, 3))[1], torch.tensor(0.0))  # authors': std 1 at zero


# ---------------------------------------------------------------- population
def make_population(script=erl, n=4, obs_dim=3, act_dim=2, hidden=32, seed=0):
    torch.manual_seed(seed)
    population, rl_actor = new_actor(script, n, obs_dim, act_dim, hidden), new_actor(script, 1, obs_dim, act_dim, hidden)
    buffer = new_buffer(script, 500, obs_dim, act_dim, 15)
    add_rows(
        script,
        buffer,
        np.random.randn(500, obs_dim),
        np.random.randn(500, obs_dim),
        np.zeros((500, act_dim)),
        np.zeros(500),
        np.zeros(500),
    )
    return population, rl_actor, buffer


def member_params(actor, m):
    return [p[m].detach().clone() for p in actor.parameters()]


def distance(population, m, teacher, teacher_member, states, noise):
    """Mean squared distance of the two policies' actions under the same noise (deterministic when noise is 0)."""
    with torch.no_grad():
        a = population.sample(states, noise, members=[m])[0]
        b = teacher.sample(states, noise, members=[teacher_member])[0]
    return (a - b).pow(2).mean().item()


# A population of two 1 x 1 policies; member 1 is the student. Per weight matrix: its weight w, its gradient g, and
# the standard normal z that the mutation draws for it (the draws come in weight-matrix order).
KNOWN = {
    "embed": (0.5, 1.0, 2.0),
    "fc1": (1.0, 0.5, 1.0),
    "fc2": (-3.0, -2.0, -0.5),
    "mean_head": (0.0, 0.0, 3.0),
    "log_std_head": (2.0, 4.0, -2.0),
}
# The student's weights after mutate(scale=0.1), worked by hand from the paper's and the authors' formulas:
# distill: w + sign(g) |0.1 g z|; distill-authors (log-std head only): w + g + |0.1 g z|; gaussian: w + 0.1 |w| z.
MUTATED = {
    "distill": {"embed": 0.7, "fc1": 1.05, "fc2": -3.1, "mean_head": 0.0, "log_std_head": 2.8},
    "distill-authors": {"embed": 0.5, "fc1": 1.0, "fc2": -3.0, "mean_head": 0.0, "log_std_head": 6.8},
    "gaussian": {"embed": 0.6, "fc1": 1.1, "fc2": -3.15, "mean_head": 0.0, "log_std_head": 1.6},
    "none": {name: w for name, (w, _, _) in KNOWN.items()},
}


class ConstantRewardEnv:
    """Reward 1 every step; terminates after `terminate_at` steps, or is truncated after `truncate_at`."""

    def __init__(self, terminate_at=None, truncate_at=None):
        self.terminate_at, self.truncate_at, self.t = terminate_at, truncate_at, 0

    def reset(self):
        self.t = 0
        return np.zeros(3, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        return (np.full(3, self.t, dtype=np.float32), 1.0, self.t == self.terminate_at, self.t == self.truncate_at, {})


def test_play_episodes_steps_envs_side_by_side_and_respects_the_budget():
    envs = [ConstantRewardEnv(terminate_at=3), ConstantRewardEnv(terminate_at=5)]
    seen = []
    policy = lambda obs: np.zeros((len(obs), 2))
    returns, frames, _ = erl.play_episodes(envs, policy, episodes_per_env=2, on_step=lambda ids, *rest: seen.append(list(ids)))
    assert returns == [[3.0, 3.0], [5.0, 5.0]] and frames == 16
    assert seen[:3] == [[0, 1]] * 3 and seen[-1] == [1]  # env 0 finishes its two episodes first
    returns, frames, _ = erl.play_episodes(envs, policy, episodes_per_env=2, frame_budget=7)
    # 3 joint steps, then 1 frame left for env 0; env 1 finished nothing and counts with its partial return
    assert frames == 7 and returns == [[3.0], [3.0]]


def constant_critic(value):
    critic = erl.EnsembleCritic(2, 3, 2, 8, layers=1)
    with torch.no_grad():
        critic.out.weight.zero_()
        critic.out.bias.fill_(value)
    return critic


# ---------------------------------------------------------------- one generation's wiring (run_generation)
def generation_setup(pop_size=5, seed=0, **overrides):
    """Real learner, population, buffer and envs, tiny: the envs end after 5, 6, ... steps (distinct returns)."""
    base = dict(
        pop_size=pop_size,
        num_q=3,
        critic_hidden=16,
        critic_layers=1,
        actor_hidden=16,
        distill_steps=3,
        distill_batch_size=16,
        seed=seed,
    )
    args = erl.Args(**{**base, **overrides})
    torch.manual_seed(seed)
    buffer = erl.ReplayBuffer(5000, 3, 2, args.sigma_history_len, torch.device("cpu"))
    buffer.add(
        np.random.randn(300, 3), np.random.randn(300, 3), np.random.uniform(-1, 1, (300, 2)), np.ones(300), np.zeros(300)
    )
    sac = erl.EnsembleSAC(3, 2, -np.ones(2), np.ones(2), args, buffer, torch.device("cpu"))
    population = erl.Actor(pop_size, 3, 2, 16, [-1, -1], [1, 1])
    optimizer = erl.PerMemberAdam(population.parameters(), args.distill_lr)
    envs = [ConstantRewardEnv(terminate_at=5 + i) for i in range(pop_size)]
    return args, sac, population, optimizer, envs, buffer, np.random.default_rng(seed)


def generation(args, sac, population, optimizer, envs, buffer, rng):
    return erl.run_generation(args, population, sac, optimizer, envs, rng, 10_000)


def test_a_generation_leaves_the_elite_alone_and_teaches_and_moves_every_other_member():
    for seed in range(6):
        setup = generation_setup(seed=seed)
        population = setup[2]
        before = [member_params(population, m) for m in range(5)]
        gen = generation(*setup)
        elite = gen.elites[0]
        assert elite == int(np.argmax(gen.fitness))
        assert sorted(gen.students) == sorted(set(range(5)) - set(gen.elites))  # exactly all members but the elite
        assert all(torch.equal(a, b) for a, b in zip(before[elite], member_params(population, elite)))
        assert gen.mutation_size.shape == (4,) and (gen.mutation_size > 0).all()  # every student moved
        for m in gen.students:
            assert not all(torch.equal(a, b) for a, b in zip(before[m], member_params(population, m)))


def test_a_new_mutation_is_one_function_and_one_table_entry(monkeypatch):
    calls = []

    def nudge(w, g, scale):  # a toy operator: every student weight up by `scale`, no distillation
        calls.append(w.shape)
        return torch.full_like(w, scale)

    monkeypatch.setitem(erl.MUTATIONS, "nudge", erl.Mutation(nudge, distills=False))
    setup = generation_setup(seed=2, mutation="nudge", mutation_scale=0.25)
    population = setup[2]
    before = dict((name, p.detach().clone()) for name, p in population.named_parameters())
    gen = generation(*setup)
    assert gen.distill_loss_last is None and len(calls) == len(population.weight_matrices())
    assert gen.survivors  # students that kept their own weights up to the mutation (the replaced became copies)
    for name, p in population.named_parameters():
        moved = p.detach()[gen.survivors] - before[name][gen.survivors]
        if name.endswith("weight") and p.dim() == 3:  # every weight matrix of every survivor, by exactly 0.25
            assert torch.allclose(moved, torch.full_like(moved, 0.25)), name
        assert torch.equal(p.detach()[gen.elites], before[name][gen.elites])  # the elite never


def test_a_new_backup_is_one_function_and_one_table_entry(monkeypatch):
    seen = []

    def optimistic(q_next, sigma, history_std, args, subset):  # a toy backup: the ensemble's max
        seen.append(q_next.shape)
        return q_next.max(0).values, torch.zeros_like(sigma)

    monkeypatch.setitem(erl.BACKUPS, "optimistic", optimistic)
    s = erl.main(tiny_args(backup="optimistic", total_timesteps=700, eval_freq=0, bias_eval_freq=0))
    assert len(seen) == s["updates"] > 0 and all(shape[0] == 3 for shape in seen)  # K = 3 target values each
    assert s["generations"] > 0 and math.isfinite(s["final_return"])


def test_shared_distillation_noise_leaves_a_copy_of_its_own_teacher_unmutated():
    """Why the default is independent noise: a fresh copy of the RL actor taught by the RL actor gets g = 0."""
    sizes = {"independent": [], "shared": []}
    for noise in sizes:
        for seed in range(4):
            gen = generation(*generation_setup(seed=seed, distill_noise=noise, teacher_elite_prob=0.0))
            rl_copies = [gen.students.index(m) for m, src in zip(gen.replaced, gen.sources) if src == "rl"]
            sizes[noise] += gen.mutation_size[rl_copies].tolist()
    assert sizes["shared"] and min(sizes["shared"]) == 0.0
    assert sizes["independent"] and min(sizes["independent"]) > 0.0


def test_the_teacher_is_the_elite_with_probability_teacher_elite_prob():
    fractions = []
    for seed in range(30):
        gen = generation(*generation_setup(seed=seed, teacher_elite_prob=0.2, mutation="none", distill_steps=0))
        fractions += gen.teacher_is_elite.tolist()
    assert 0.1 < np.mean(fractions) < 0.3  # 120 draws: its complement (0.8) is far outside
    # and distillation follows that choice: members act near -0.76, the RL actor near +0.76
    means = {}
    for prob in (0.0, 1.0):
        setup = generation_setup(seed=1, teacher_elite_prob=prob, mutation="none", distill_steps=40, distill_lr=1e-2)
        sac, population = setup[1], setup[2]
        with torch.no_grad():
            population.mean_head.weight.zero_(), population.mean_head.bias.fill_(-1.0)
            sac.actor.mean_head.weight.zero_(), sac.actor.mean_head.bias.fill_(1.0)
        gen = generation(*setup)
        obs = torch.randn(1, 256, 3).expand(5, -1, -1)
        means[prob] = population.deterministic_action(obs)[gen.students].mean().item()
    assert means[0.0] > means[1.0] + 0.3  # taught by the RL actor: up; taught by the elite: down


def test_q_augmented_fitness_happens_with_probability_q_fitness_prob():
    drawn = []
    for prob in (1.0, 0.0, 0.3):
        for seed in range(30 if prob == 0.3 else 3):
            setup = generation_setup(seed=seed, q_fitness_prob=prob, mutation="none", distill_steps=0)
            with torch.no_grad():  # every critic says Q = 100 everywhere
                setup[1].critic.out.weight.zero_(), setup[1].critic.out.bias.fill_(100.0)
            gen = generation(*setup)
            returns = np.array([np.mean(r) for r in gen.returns])
            assert np.allclose(gen.fitness - returns, 100.0 if gen.q_fitness else 0.0)
            if prob != 0.3:
                assert gen.q_fitness == (prob == 1.0)
            else:
                drawn.append(gen.q_fitness)
    assert 0.1 < np.mean(drawn) < 0.55  # 30 draws at 0.3; the complement (0.7) is outside


def test_the_q_part_of_the_fitness_is_the_mean_over_the_k_critics_and_over_every_pair_the_member_played(monkeypatch):
    """SPEC: the fitness adds the ensemble's Q averaged over its K critics and over every (s, a) of the member's
    episodes (the paper's "both evaluation methods simultaneously", Alg. 1 l.23), not their min or sum."""
    setup = generation_setup(seed=3, q_fitness_prob=1.0, mutation="none", distill_steps=0)
    sac, buffer = setup[1], setup[5]
    scales = torch.tensor([1.0, 4.0, 16.0]).view(3, 1)  # critic k says scale_k (1 + s_0^2 + a_0): each its own Q
    monkeypatch.setattr(sac.critic, "forward", lambda obs, actions, **_: scales * (1 + obs[:, 0] ** 2 + actions[:, 0]))
    played, real = [], erl.play_episodes
    monkeypatch.setattr(erl, "play_episodes", lambda *a, **k: played.append(real(*a, **k)) or played[-1])
    gen = generation(*setup)
    returns, _, rows = played[0]
    for member, member_rows in enumerate(rows):
        assert len(member_rows) == 5 + member  # every step of its episode (its env ends after 5 + member)
        obs, actions = buffer.obs[torch.stack(member_rows)].numpy(), buffer.actions[torch.stack(member_rows)].numpy()
        q = np.array([scale * (1 + obs[:, 0] ** 2 + actions[:, 0]) for scale in (1.0, 4.0, 16.0)])
        assert np.isclose(gen.fitness[member] - np.mean(returns[member]), q.mean(), rtol=1e-5)


def test_the_tournament_runs_over_the_whole_ranking_as_erl_and_pderl():
    """ERL's and PDERL's selection_tournament draw from every ranked member, the elite included: a tournament the
    elite wins picks no survivor among the others (ours keeps the elite anyway)."""

    class AlwaysTheBest:  # every tournament draws rank 0 only
        def integers(self, high, size):
            return np.zeros(size, dtype=int)

    elites, survivors, replaced = erl.select_next_generation(np.array([1.0, 5.0, 2.0, 3.0]), 1, 3, AlwaysTheBest())
    assert elites == [1] and survivors == [] and sorted(replaced) == [0, 2, 3]


def test_members_store_a_time_limit_end_as_not_terminal_and_a_real_end_as_terminal():
    setup = list(generation_setup(pop_size=3))
    setup[4] = [ConstantRewardEnv(truncate_at=4), ConstantRewardEnv(terminate_at=4), ConstantRewardEnv(truncate_at=6)]
    buffer = setup[5]
    start = buffer.size
    gen = generation(*setup)
    assert gen.frames == 14 and buffer.size == start + 14
    assert buffer.terminated[start : buffer.size].sum().item() == 1.0  # only the terminated episode's last step


# ---------------------------------------------------------------- the SAC learner's schedule
def sac_setup(**overrides):
    torch.manual_seed(0)
    args = erl.Args(**{**dict(num_q=2, critic_hidden=16, critic_layers=1, actor_hidden=16, batch_size=8), **overrides})
    buffer = erl.ReplayBuffer(100, 3, 2, args.sigma_history_len, torch.device("cpu"))
    buffer.add(np.random.randn(50, 3), np.random.randn(50, 3), np.random.uniform(-1, 1, (50, 2)), np.ones(50), np.zeros(50))
    return erl.EnsembleSAC(3, 2, -np.ones(2), np.ones(2), args, buffer, torch.device("cpu"))


def test_next_actions_and_log_probs_come_from_the_target_actor_and_it_is_soft_updated():
    for which in ("target", "online"):
        sac = sac_setup(next_action_actor=which)
        with torch.no_grad():  # make the two actors differ
            sac.actor.fc1.weight.add_(1.0)
        next_obs = torch.randn(6, 3)
        torch.manual_seed(7)
        q_next, log_prob = sac.target_values(next_obs)
        torch.manual_seed(7)
        actor = sac.actor_target if which == "target" else sac.actor
        actions, expected_log_prob = actor.sample(next_obs[None])
        assert torch.allclose(q_next, sac.critic_target(next_obs, actions[0]))
        assert torch.allclose(log_prob, expected_log_prob[0])
    sac = sac_setup(tau=0.1)
    target_before = [p.detach().clone() for p in sac.actor_target.parameters()]
    critic_target_before = [p.detach().clone() for p in sac.critic_target.parameters()]
    sac.update(8)  # update 0: critic, actor, temperature, then the targets
    for old, new, online in zip(target_before, sac.actor_target.parameters(), sac.actor.parameters()):
        assert torch.allclose(new, old + 0.1 * (online - old), atol=1e-6)
    assert not all(torch.equal(a, b) for a, b in zip(target_before, sac.actor_target.parameters()))
    for old, new, online in zip(critic_target_before, sac.critic_target.parameters(), sac.critic.parameters()):
        assert torch.allclose(new, old + 0.1 * (online - old), atol=1e-6)


def test_the_temperature_steps_on_its_own_loss_and_the_actor_on_its_own():
    """Alg. 1 l.21: one backward pass serves both steps; each parameter must get exactly its own loss's gradient."""
    sac = sac_setup(max_grad_norm=0.0)
    obs, noise = torch.randn(16, 3), torch.randn(1, 16, 2)
    alpha = sac.log_alpha.detach().exp()
    actor_loss, log_prob = sac.actor_loss(obs, alpha, noise)
    expected = torch.autograd.grad(actor_loss, list(sac.actor.parameters()))
    expected_alpha_grad = alpha * (-log_prob - sac.target_entropy).mean()  # d/d log(alpha) of alpha * gap
    log_alpha_before = sac.log_alpha.item()
    stats = sac.actor_and_alpha_step(obs, noise)
    for p, g in zip(sac.actor.parameters(), expected):
        assert torch.allclose(p.grad, g, atol=1e-6)
    assert sac.log_alpha.grad.item() == pytest.approx(expected_alpha_grad.item(), rel=1e-5)
    assert stats["losses/alpha_loss"].item() == pytest.approx(expected_alpha_grad.item(), rel=1e-5)
    # Adam's first step moves log(alpha) by its learning rate against the gradient's sign
    step = sac.log_alpha.item() - log_alpha_before
    assert step == pytest.approx(-sac.args.alpha_lr * np.sign(expected_alpha_grad.item()), rel=1e-3)
    assert adam_steps(sac.actor_optimizer) == adam_steps(sac.alpha_optimizer) == 1
    assert sac.critic.out.weight.grad is None  # the critic is only read


def adam_steps(optimizer):
    return int(next(iter(optimizer.state.values()))["step"]) if optimizer.state else 0


AUTHORS_DELAY = [(1, True), (0, False), (1, True), (0, False)]  # actor, temperature and targets every 2nd update


@pytest.mark.parametrize(
    "flags, in_episode, schedule",
    [
        (dict(), False, AUTHORS_DELAY),
        (dict(), True, AUTHORS_DELAY),  # one counter throughout: the episode (e) is delayed too
        (dict(episode_actor_steps="every-update"), True, [(1, True)] * 4),  # the authors' code during (e)
        (dict(episode_actor_steps="every-update"), False, AUTHORS_DELAY),  # ... and delayed after the generation
        (dict(policy_delay_compensation=True, target_frequency=1), False, [(2, True), (0, True), (2, True), (0, True)]),
        (dict(target_frequency=3), False, [(1, True), (0, False), (1, False), (0, True)]),  # targets on their own clock
        (dict(policy_frequency=1), False, [(1, True)] * 4),
    ],
)
def test_the_update_schedule_is_one_rule_with_the_cases_it_lists(flags, in_episode, schedule):
    args = erl.Args(**{"policy_frequency": 2, **flags})
    assert [erl.update_schedule(update, in_episode, args) for update in range(4)] == schedule


@pytest.mark.parametrize(
    "compensate, target_frequency, actor_steps, target_moves",
    [
        (False, 0, 2, [True, False, True, False]),  # authors: actor, alpha and targets every 2nd update
        (True, 1, 4, [True, True, True, True]),  # CleanRL: 2 actor/alpha steps every 2nd update, targets every update
    ],
)
def test_policy_delay_compensation_and_target_frequency(compensate, target_frequency, actor_steps, target_moves):
    sac = sac_setup(policy_frequency=2, policy_delay_compensation=compensate, target_frequency=target_frequency)
    moves = []
    for _ in range(4):
        before = sac.critic_target.out.bias.detach().clone()
        sac.update(8)
        moves.append(not torch.equal(before, sac.critic_target.out.bias))
    assert adam_steps(sac.actor_optimizer) == actor_steps and adam_steps(sac.alpha_optimizer) == actor_steps
    assert adam_steps(sac.critic_optimizer) == 4 and moves == target_moves


@pytest.mark.parametrize(
    "episode_actor_steps, in_episode, actor_steps, target_moves",
    [
        ("delayed", True, 2, [True, False, True, False]),  # one counter throughout: every 2nd update, in the episode too
        ("every-update", True, 4, [True, True, True, True]),  # authors: every update of the RL actor's episode
        ("every-update", False, 2, [True, False, True, False]),  # ... and still every 2nd after the generation
    ],
)
def test_actor_steps_during_the_rl_episode(episode_actor_steps, in_episode, actor_steps, target_moves):
    sac = sac_setup(policy_frequency=2, episode_actor_steps=episode_actor_steps)
    moves = []
    for _ in range(4):
        before = sac.critic_target.out.bias.detach().clone()
        sac.update(8, in_episode=in_episode)
        moves.append(not torch.equal(before, sac.critic_target.out.bias))
    assert adam_steps(sac.actor_optimizer) == actor_steps and adam_steps(sac.alpha_optimizer) == actor_steps
    assert adam_steps(sac.critic_optimizer) == 4 and moves == target_moves


@pytest.mark.parametrize("noise_per", ["sample", "batch"])
def test_noise_per_sample_or_one_per_batch(noise_per):
    """The z that update() hands to the critic target and the actor loss, and that distillation draws: one per
    sample, or (--noise-per batch, the authors' Actor.evaluate) one for all the batch's samples of a member."""
    sac = sac_setup(noise_per=noise_per, policy_frequency=1)
    seen = []
    real_critic_step, real_actor_step = sac.critic_step, sac.actor_and_alpha_step
    sac.critic_step = lambda *batch: seen.append(batch[6]) or real_critic_step(*batch)
    sac.actor_and_alpha_step = lambda obs, noise: seen.append(noise) or real_actor_step(obs, noise)
    sac.update(8)
    population = erl.Actor(3, 3, 2, 16, -np.ones(2), np.ones(2))
    real_sample = population.sample
    population.sample = lambda obs, noise=None, members=None: seen.append(noise) or real_sample(obs, noise, members)
    erl.distill(
        population,
        [1, 2],
        np.zeros(2, dtype=bool),
        0,
        sac.actor,
        sac.buffer,
        erl.PerMemberAdam(population.parameters(), 1e-3),
        erl.Args(distill_steps=1, distill_batch_size=8, noise_per=noise_per),
    )
    # update: a' and the actor's a; distillation, twice (1 step + the gradient batch): teachers flat, then students
    assert [tuple(z.shape) for z in seen] == [(1, 8, 2)] * 2 + [(1, 16, 2), (2, 8, 2)] * 2
    for z in seen:
        z = z.reshape(-1, 8, 2)  # [members, batch, act_dim]
        same_along_batch = bool((z == z[:, :1]).all())
        assert same_along_batch == (noise_per == "batch")
        assert len(z) == 1 or not torch.equal(z[0], z[1])  # every member its own draw
    assert not torch.equal(seen[0], seen[1])  # and every call


def test_the_actor_maximises_the_mean_of_the_critics_or_their_min():
    losses = {}
    for actor_q in ("mean", "min"):
        sac = sac_setup(actor_q=actor_q)
        with torch.no_grad():  # critic 0 says 1, critic 1 says 5, everywhere
            sac.critic.out.weight.zero_(), sac.critic.out.bias.copy_(torch.tensor([1.0, 5.0]).view(2, 1, 1))
        torch.manual_seed(3)
        loss, log_prob = sac.actor_loss(torch.randn(8, 3), torch.tensor(0.5))
        losses[actor_q] = loss.item() - 0.5 * log_prob.mean().item()
    assert losses["mean"] == pytest.approx(-3.0, abs=1e-5) and losses["min"] == pytest.approx(-1.0, abs=1e-5)


# ---------------------------------------------------------------- --compile: a wrapper around the same two steps
def batch_and_noise(sac, idx, seed=5):
    """The transitions `idx` of sac's buffer as update() hands them to the steps, with their two noises."""
    gen, buffer = torch.Generator().manual_seed(seed), sac.buffer
    batch = (buffer.obs[idx], buffer.actions[idx], buffer.rewards[idx], buffer.next_obs[idx], buffer.terminated[idx], idx)
    return batch, torch.randn(1, len(idx), sac.act_dim, generator=gen), torch.randn(1, len(idx), sac.act_dim, generator=gen)


def one_update(sac, batch, next_noise, actor_noise):
    """One critic and one actor/temperature step on `batch`."""
    stats = dict(sac.critic_step(*batch, next_noise, None))
    stats.update(sac.actor_and_alpha_step(batch[0], actor_noise))
    return {k: v.item() for k, v in stats.items()}


def seeded_learner(**overrides):
    np.random.seed(0)
    return sac_setup(**overrides)


def test_a_compiled_update_equals_an_eager_update_on_the_same_batch_and_one_graph_serves_every_batch_size():
    eager, compiled = seeded_learner(), seeded_learner(compile=True)
    batches = [torch.tensor([1, 2, 3, 5, 8, 8, 13, 21, 34]), torch.arange(30, 50)]  # 8 twice: its ring advances once
    for n, idx in enumerate(batches):
        stats_eager = one_update(eager, *batch_and_noise(eager, idx))
        with torch.compiler.set_stance("fail_on_recompile" if n else "default"):  # the second size: no new graph
            stats_compiled = one_update(compiled, *batch_and_noise(compiled, idx))
        assert stats_eager == pytest.approx(stats_compiled, rel=1e-4, abs=1e-6)
        for a, b in zip(eager.online + [eager.log_alpha], compiled.online + [compiled.log_alpha]):
            assert torch.allclose(a, b, atol=1e-5)
        assert torch.allclose(eager.buffer.sigma_history, compiled.buffer.sigma_history, atol=1e-5)
        assert torch.equal(eager.buffer.sigma_count, compiled.buffer.sigma_count)
    assert compiled.buffer.sigma_count.sum() == 8 + 20 and compiled.buffer.sigma_count[8] == 1


def test_a_compiled_run_goes_through_the_compiled_steps_on_the_eager_schedule(monkeypatch):
    """Through main: --compile runs every update in the two compiled steps, on the same schedule as the eager run."""
    compiled_calls = []
    real_compile = torch.compile

    def counting_compile(fn, **kw):
        compiled = real_compile(fn, **kw)
        return lambda *a: (compiled_calls.append(fn.__name__), compiled(*a))[1]

    monkeypatch.setattr(torch, "compile", counting_compile)
    flags = dict(
        dynamic_batch=False,
        batch_size=16,
        pop_size=0,
        total_timesteps=560,
        learning_starts=500,
        eval_freq=0,
        bias_eval_freq=0,
        seed=4,
    )
    compiled = erl.main(tiny_args(compile=True, **flags))
    monkeypatch.setattr(torch, "compile", real_compile)
    eager = erl.main(tiny_args(**flags))
    assert compiled["updates"] == eager["updates"] == 61 and compiled["frames"] == eager["frames"]
    assert compiled_calls.count("critic_step") == 61 and compiled_calls.count("actor_and_alpha_step") == 31
    assert math.isfinite(compiled["final_return"])


# ---------------------------------------------------------------- the script end to end (tiny budgets)
def tiny_args(**overrides):
    base = dict(
        total_timesteps=1200,
        learning_starts=400,
        buffer_size=5000,
        batch_size=32,
        num_q=3,
        critic_hidden=32,
        critic_layers=1,
        actor_hidden=32,
        pop_size=3,
        distill_steps=2,
        distill_batch_size=16,
        eval_freq=600,
        eval_episodes=2,
        bias_eval_freq=600,
        print_freq=0,
        threads=1,
        cuda=False,
        log_dir=os.path.join(ROOT, "runs", "tests"),
    )
    base.update(overrides)
    return erl.Args(**base)


@pytest.fixture(scope="module")
def erltd_run():
    return erl.main(tiny_args(save_model=True))


def test_frames_count_every_actor_and_the_budget_is_exact(erltd_run):
    s = erltd_run
    assert s["frames"] == 1200
    assert s["rl_frames"] + s["population_frames"] == s["frames"] and s["population_frames"] > 0
    assert s["generations"] >= 1
    # one update per RL frame from learning_starts on, plus one per population frame (dynamic batch)
    assert s["updates"] == s["rl_frames"] - 400 + 1 + s["population_frames"]


def test_evaluation_reports_rl_actor_elite_and_their_max(erltd_run):
    history = erltd_run["eval_history"]
    # evaluations fall on the first loop boundary (an RL frame, or the end of a generation) at or past each multiple
    # of --eval-freq, and once at the end
    assert 600 <= history[0]["frames"] < 1200 and history[-1]["frames"] == 1200 and len(history) == 2
    for h in history:
        assert h["return"] == max(h["rl_return"], h["elite_return"])


def test_tensorboard_has_every_required_scalar(erltd_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = os.path.join(ROOT, "runs", "tests", erltd_run["run_name"])
    events = EventAccumulator(run_dir)
    events.Reload()
    tags = set(events.Tags()["scalars"])
    required = {
        "eval/return",
        "eval/rl_return",
        "eval/elite_return",
        "charts/episodic_return",
        "charts/SPS",
        "losses/qf_loss",
        "losses/actor_loss",
        "losses/alpha",
        "q/sigma_mean",
        "q/truncation_fraction",
        "q/penalty_mean",
        "q/bias",
        "q/normalized_bias",
        "ea/fitness_max",
        "ea/fitness_mean",
        "ea/teacher_is_rl",
        "ea/distill_loss",
        "ea/mutation_size",
        "ea/mutation_size_min",
    }
    assert required <= tags, required - tags
    assert min(e.value for e in events.Scalars("ea/mutation_size_min")) > 0  # every student of every generation moved
    assert "hyperparameters/text_summary" in events.Tags()["tensors"]


def test_saved_model_loads_with_weights_only_and_evaluates(erltd_run):
    path = erltd_run["model_path"]
    rl_actor, elite, critic, saved = erl.load_checkpoint(path)  # torch.load(..., weights_only=True) inside
    assert elite is not None and critic.num_q == 3 and saved["env_id"] == "Hopper-v4"
    obs = torch.randn(1, 4, 11)
    ckpt = torch.load(path, weights_only=True)
    population = erl.Actor(3, 11, 3, 32, [-1] * 3, [1] * 3)
    population.load_state_dict(ckpt["population"])
    assert torch.allclose(elite.deterministic_action(obs), population.deterministic_action(obs, members=[ckpt["elite_index"]]))
    result = erl.main(tiny_args(evaluate_checkpoint=path))
    assert set(result) == {"rl_return", "elite_return"} and all(np.isfinite(list(result.values())))


def buffer_of_a_run(monkeypatch, **overrides):
    """Run the script and hand back its replay buffer."""
    made = []

    class Recorded(erl.ReplayBuffer):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            made.append(self)

    monkeypatch.setattr(erl, "ReplayBuffer", Recorded)
    summary = erl.main(tiny_args(eval_freq=0, bias_eval_freq=0, **overrides))
    return made[0], summary


def test_a_time_limit_end_is_stored_as_not_terminal_for_the_rl_actor_and_the_members(monkeypatch):
    import gymnasium as gym

    if "ShortPendulum-v1" not in gym.registry:  # never terminates; every episode is cut at 25 steps
        gym.register(
            "ShortPendulum-v1", entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv", max_episode_steps=25
        )
    buffer, s = buffer_of_a_run(monkeypatch, env_id="ShortPendulum-v1", total_timesteps=600, learning_starts=200)
    assert s["rl_frames"] >= 250 and s["population_frames"] >= 150 and buffer.size == 600
    assert buffer.terminated[: buffer.size].sum().item() == 0.0
    # the other way round: Hopper's random episodes end by falling over (terminated) within 200 frames
    buffer, s = buffer_of_a_run(monkeypatch, pop_size=0, num_q=2, backup="min", total_timesteps=200, learning_starts=200)
    assert buffer.terminated[: buffer.size].sum().item() >= 1.0


def test_track_keeps_the_scalars_in_an_offline_wandb_run(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    s = erl.main(tiny_args(track=True, log_dir=str(tmp_path), total_timesteps=800, eval_freq=400))
    data = offline_wandb_record(str(tmp_path / s["run_name"]))
    for tag in (b"eval/return", b"losses/qf_loss", b"charts/episodic_return"):  # synced from TensorBoard
        assert tag in data, tag


def test_track_without_wandb_is_one_line_and_nothing_else_needs_it(monkeypatch):
    assert_one_line_error(
        "erltd_continuous.py",
        ["--track", "--total-timesteps", "10"],
        "--track needs wandb",
        PYTHONPATH=os.path.join(ROOT, "tests", "no_wandb"),
    )


def test_a_note_says_when_the_run_never_leaves_the_random_phase(capsys):
    s = erl.main(
        tiny_args(pop_size=0, num_q=2, backup="min", total_timesteps=100, learning_starts=100, eval_freq=0, bias_eval_freq=0)
    )
    assert s["updates"] <= 1 and "plays random actions only" in capsys.readouterr().out


def test_a_tiny_run_prints_the_learning_rate_once_a_learning_generation_has_ended(capsys):
    erl.main(tiny_args(total_timesteps=1500, print_freq=250, eval_freq=0, bias_eval_freq=0))
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("frames ")]
    assert "random phase" in lines[0] and "frames/s" in lines[-1]


def test_runs_started_in_the_same_second_get_their_own_folders(tmp_path):
    names = [erl.unique_run_name(str(tmp_path), "Hopper-v4__x__1__1700000000") for _ in range(3)]
    assert len(set(names)) == 3 and all((tmp_path / n).is_dir() for n in names)


def test_plain_sac_mode_without_population():
    s = erl.main(tiny_args(pop_size=0, num_q=2, backup="min", total_timesteps=800, bias_eval_freq=0))
    assert s["frames"] == 800 and s["population_frames"] == 0 and s["generations"] == 0
    assert s["updates"] == 800 - 400 + 1
    assert all("elite_return" not in h for h in s["eval_history"])


@pytest.mark.parametrize(
    "overrides",
    [
        dict(backup="redq", num_q=4),
        dict(mutation="gaussian"),
        dict(mutation="distill-authors", backup="nt", spread="variance"),
        dict(mutation="none", backup="mean", num_q=1, episodes_per_member=2),
    ],
)
def test_variants_run(overrides):
    s = erl.main(tiny_args(total_timesteps=700, eval_freq=0, bias_eval_freq=0, **overrides))
    assert s["frames"] == 700 and s["population_frames"] > 0 and np.isfinite(s["final_return"])


def test_same_seed_same_learning_curve():
    runs = [erl.main(tiny_args(total_timesteps=900, bias_eval_freq=0, eval_freq=300, seed=3)) for _ in range(2)]
    assert runs[0]["eval_history"] == runs[1]["eval_history"]
    other = erl.main(tiny_args(total_timesteps=900, bias_eval_freq=0, eval_freq=300, seed=4))
    assert other["eval_history"] != runs[0]["eval_history"]


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--env-id", "NoSuchEnv-v0"], "cannot make --env-id NoSuchEnv-v0"),
        (["--env-id", "CartPole-v1"], "Discrete action space"),
        (["--num-q", "1"], "--backup tv needs an ensemble"),
        (["--pop-size", "1"], "leaves no student"),
        (["--batch-size", "-3"], "--batch-size is -3"),
        (["--pop-size", "-1"], "--pop-size is -1"),
        (["--q-fitness-prob", "1.5"], "a probability"),
        (["--evaluate-checkpoint", "missing.pt"], "no such file"),
        (["--gamma", "1.5"], "--gamma is 1.5"),
    ],
)
def test_bad_input_exits_with_one_line(flags, message):
    assert_one_line_error("erltd_continuous.py", flags, message)


@pytest.mark.parametrize("script_name", ["erltd_continuous.py", "erltd_drq_pixels.py"])
def test_a_flag_that_does_not_exist_is_tyros_own_error(script_name):
    result = subprocess.run(
        [sys.executable, "-W", "ignore", os.path.join(ROOT, script_name), "--alpha-hi", "0.5"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env=dict(os.environ, MUJOCO_GL="egl"),
    )
    assert result.returncode != 0 and "Traceback" not in result.stderr and "--alpha-hi" in result.stderr


def test_capture_video_writes_evaluation_videos(tmp_path, monkeypatch):
    pytest.importorskip("moviepy")
    monkeypatch.chdir(tmp_path)
    erl.main(
        tiny_args(
            total_timesteps=450,
            eval_freq=0,
            eval_episodes=1,
            bias_eval_freq=0,
            capture_video=True,
            log_dir=str(tmp_path / "runs"),
        )
    )
    videos = glob.glob(str(tmp_path / "videos" / "*" / "eval-episode-*.mp4"))
    assert len(videos) == 2 and all(os.path.getsize(v) > 1000 for v in videos)  # the RL actor's and the elite's


# ---------------------------------------------------------------- long runs: checkpoints, resume, signals, NaN guard
SCRIPT = os.path.join(ROOT, "erltd_continuous.py")
TINY_FLAGS = [
    "--total-timesteps",
    "1500",
    "--learning-starts",
    "400",
    "--buffer-size",
    "5000",
    "--batch-size",
    "32",
    "--num-q",
    "3",
    "--critic-hidden",
    "32",
    "--critic-layers",
    "1",
    "--actor-hidden",
    "32",
    "--pop-size",
    "3",
    "--distill-steps",
    "2",
    "--distill-batch-size",
    "16",
    "--eval-freq",
    "300",
    "--eval-episodes",
    "2",
    "--bias-eval-freq",
    "500",
    "--print-freq",
    "0",
    "--threads",
    "1",
    "--no-cuda",
    "--save-model",
]


def script(*flags, **popen):
    return subprocess.Popen(
        [sys.executable, "-W", "ignore", SCRIPT, *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        **popen,
    )


def our_lines(stderr):
    """stderr without gymnasium's -v4 deprecation warning (two lines) and MuJoCo's own warnings."""
    return [
        l
        for l in stderr.splitlines()
        if l.strip() and "deprecation" not in l.lower() and not l.startswith("WARNING: Nan, Inf")
    ]


def summary_of(stdout):
    return json.loads(next(l for l in stdout.splitlines() if l.startswith("summary "))[len("summary ") :])


def final_weights(summary):
    return torch.load(summary["model_path"], weights_only=True)


def test_a_run_killed_after_its_first_checkpoint_and_resumed_ends_bitwise_as_the_uninterrupted_run(tmp_path):
    whole = script(*TINY_FLAGS, "--checkpoint-freq", "600", "--log-dir", str(tmp_path / "whole"))
    out, err = whole.communicate(timeout=300)
    assert whole.returncode == 0, err
    reference = summary_of(out)
    killed = script(*TINY_FLAGS, "--checkpoint-freq", "600", "--log-dir", str(tmp_path / "killed"))
    run_dir = None
    while run_dir is None:
        found = glob.glob(str(tmp_path / "killed" / "*" / "checkpoint.pt"))
        run_dir = os.path.dirname(found[0]) if found else None
        assert killed.poll() is None, "the run ended before its first checkpoint"
        time.sleep(0.01)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    resumed_at = torch.load(os.path.join(run_dir, "checkpoint.pt"), weights_only=True)["loop"]["frames"]
    assert 600 <= resumed_at < 1500
    resumed = script("--resume", run_dir)
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    summary = summary_of(out)
    assert summary["eval_history"] == reference["eval_history"] and summary["updates"] == reference["updates"]
    mine, theirs = final_weights(summary), final_weights(reference)
    for part in ("rl_actor", "critic", "population"):
        assert all(torch.equal(mine[part][k], theirs[part][k]) for k in theirs[part]), part
    # TensorBoard continued in the same run folder without duplicate steps
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(run_dir)
    events.Reload()
    steps = [e.step for e in events.Scalars("eval/return")]
    assert steps == sorted(set(steps)) == [h["frames"] for h in reference["eval_history"]]
    assert_scalars_as_uninterrupted(run_dir, glob.glob(str(tmp_path / "whole" / "*"))[0], resumed_at)
    assert_resumed_frames_per_second_are_its_own(run_dir, resumed_at)
    assert_provenance_of_a_resumed_run(run_dir, "erltd_continuous.py", resumed_at)


def test_a_kill_during_the_checkpoint_write_leaves_the_previous_checkpoint_loadable(tmp_path, monkeypatch):
    path = str(tmp_path / "checkpoint.pt")
    erl.write_checkpoint(path, {"script": erl.SCRIPT, "weights": torch.arange(5.0)})

    def dies_half_way(obj, f):
        f.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt  # as if the process were killed here

    monkeypatch.setattr(torch, "save", dies_half_way)
    with pytest.raises(KeyboardInterrupt):
        erl.write_checkpoint(path, {"script": erl.SCRIPT, "weights": torch.zeros(5)})
    assert torch.equal(erl.read_checkpoint(path, "--resume")["weights"], torch.arange(5.0))


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_writes_a_checkpoint_says_how_to_resume_and_exits_cleanly(tmp_path, sig, code):
    proc = script(
        *TINY_FLAGS, "--total-timesteps", "100000", "--checkpoint-freq", "0", "--eval-freq", "0", "--log-dir", str(tmp_path)
    )
    while not glob.glob(str(tmp_path / "*" / "events.*")):
        time.sleep(0.05)
    time.sleep(3)  # into the learning phase
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    lines = our_lines(err)
    assert proc.returncode == code and "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith("interrupted at frame ") and "--resume" in lines[0]
    run_dir = lines[0].split("--resume ")[1]
    ckpt = erl.read_checkpoint(os.path.join(run_dir, "checkpoint.pt"), "--resume")
    assert ckpt["loop"]["frames"] == int(lines[0].split()[3].rstrip(";"))
    if sig == signal.SIGTERM:
        return  # resuming after SIGINT below is the same path
    resumed = script("--resume", run_dir, "--total-timesteps", str(ckpt["loop"]["frames"] + 200))
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert summary_of(out)["frames"] == ckpt["loop"]["frames"] + 200  # --total-timesteps extends a run


def test_a_second_signal_exits_at_once():
    code = (
        "import erltd_continuous as erl, os, signal, time\n"
        "stop = erl.StopRequest()\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "time.sleep(0.2)\n"
        "assert stop.signum == signal.SIGINT\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "time.sleep(5)\n"
        "print('still running')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 130 and "still running" not in result.stdout and "Traceback" not in result.stderr


def test_non_finite_losses_stop_the_run_in_one_line_and_keep_the_last_good_checkpoint(tmp_path):
    proc = script(*TINY_FLAGS, "--q-lr", "1e30", "--policy-lr", "1e30", "--checkpoint-freq", "200", "--log-dir", str(tmp_path))
    out, err = proc.communicate(timeout=300)
    ours = [l for l in err.splitlines() if "erltd_continuous.py: error:" in l]
    assert proc.returncode != 0 and "Traceback" not in err and len(ours) == 1, err
    assert "losses/" in ours[0] and "by frame" in ours[0] and "the last good checkpoint is" in ours[0]
    assert "summary " not in out
    path = ours[0].split("the last good checkpoint is ")[1].split(" (frame")[0]
    ckpt = erl.read_checkpoint(path, "--resume")
    assert all(torch.isfinite(v).all() for v in ckpt["critic"].values())
    assert ckpt["loop"]["frames"] <= int(ours[0].split("by frame ")[1].split(":")[0])


def test_the_summary_is_strict_json():
    assert erl.strict_json({"a": math.nan, "b": [1.0, math.inf], "c": {"d": 2}}) == {
        "a": None,
        "b": [1.0, None],
        "c": {"d": 2},
    }


class RunsCode:
    def __reduce__(self):
        return (os.system, (f"touch {os.path.join(ROOT, 'runs', 'PWNED')}",))


CHECKPOINT_ERRORS = [
    ("missing", "no such file"),
    ("directory", "no such file"),
    ("empty", "is not a readable checkpoint"),
    ("truncated", "is not a readable checkpoint"),
    ("garbage", "is not a readable checkpoint"),
    ("foreign", "is not a checkpoint of erltd_continuous.py"),
    ("pixels", "is a checkpoint of erltd_drq_pixels.py"),
    ("code", "is not a readable checkpoint (UnpicklingError)"),
]


# every case for --resume; --evaluate-checkpoint goes through the same read_checkpoint, four cases suffice there
@pytest.mark.parametrize(
    "flag, kind, message",
    [("--resume", k, m) for k, m in CHECKPOINT_ERRORS]
    + [("--evaluate-checkpoint", k, m) for k, m in CHECKPOINT_ERRORS if k in ("missing", "truncated", "pixels", "code")],
)
def test_checkpoint_errors_are_one_line(tmp_path, flag, kind, message):
    path = tmp_path / "checkpoint.pt"
    if kind == "directory":
        path = tmp_path / "folder"
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        erl.write_checkpoint(str(path), {"script": erl.SCRIPT, "weights": torch.randn(1000)})
        path.write_bytes(path.read_bytes()[:1500])
    elif kind == "garbage":
        path.write_bytes(b"this is no checkpoint at all\n" * 20)
    elif kind == "foreign":
        torch.save({"weights": torch.randn(3)}, path)
    elif kind == "pixels":
        torch.save({"script": "erltd_drq_pixels.py", "weights": torch.randn(3)}, path)
    elif kind == "code":
        torch.save({"script": erl.SCRIPT, "payload": RunsCode()}, path)
    assert_one_line_error("erltd_continuous.py", [flag, str(path)], message)
    assert not os.path.exists(os.path.join(ROOT, "runs", "PWNED"))


def test_resume_refuses_a_changed_flag_in_one_line(tmp_path):
    erl.main(tiny_args(total_timesteps=500, eval_freq=0, bias_eval_freq=0, checkpoint_freq=450, log_dir=str(tmp_path)))
    run_dir = glob.glob(str(tmp_path / "*"))[0]
    assert_one_line_error("erltd_continuous.py", ["--resume", run_dir, "--seed", "7"], "--seed 7 differs from the run's 1")


def numeric_flags(script):
    """Every int or float flag of Args, by its type (bool excluded), whether or not it has a Range."""
    hints = typing.get_type_hints(script.Args, include_extras=True)
    base = lambda hint: typing.get_args(hint)[0] if typing.get_origin(hint) is typing.Annotated else hint
    return [name for name, hint in hints.items() if base(hint) in (int, float)]


def out_of_range(script, name):
    """Values of `name` outside its legal range: below the least (the least itself where it is excluded), above the
    greatest where there is one, NaN and infinities for floats."""
    least, greatest, least_excluded = script.flag_ranges()[name]
    floats = isinstance(least, float)
    values = [least if least_excluded else least - (0.5 if floats else 1)]
    if greatest != math.inf:
        values.append(greatest + (0.5 if floats else 1))
    return values + ([math.nan, math.inf, -math.inf] if floats else [])


BAD_NUMBERS = [
    (script, name, value) for script in (erl, pixels) for name in numeric_flags(script) for value in out_of_range(script, name)
]


@pytest.mark.parametrize(
    "script, name, value", BAD_NUMBERS, ids=[f"{s.__name__.split('_')[-1]}-{n}-{v}" for s, n, v in BAD_NUMBERS]
)
def test_every_numeric_flag_outside_its_range_is_one_line(script, name, value):
    with pytest.raises(SystemExit) as stop:
        script.validate_args(script.Args(**{name: value}))
    message = str(stop.value.code)
    assert f"--{name.replace('_', '-')} is {value}; it must be " in message and "\n" not in message


@pytest.mark.parametrize("script", [erl, pixels], ids=["state", "pixels"])
def test_every_numeric_flag_has_a_range_and_its_least_legal_value_passes(script):
    assert set(numeric_flags(script)) == set(script.flag_ranges())  # the ranges read from Args, one per number flag
    for name in numeric_flags(script):
        least, greatest, least_excluded = script.flag_ranges()[name]
        for value in ([least * 1.001 + 1e-9] if least_excluded else [least]) + ([greatest] if greatest < 1e9 else []):
            try:
                script.validate_args(script.Args(**{name: value}))
            except SystemExit as stop:  # a rule between flags may still refuse it, never this flag's range
                assert f"--{name.replace('_', '-')} is" not in str(stop.code), (name, value)


def test_the_twins_share_their_numeric_ranges():
    own = {
        "learning_starts",
        "target_frequency",
        "frame_stack",
        "feature_dim",
        "num_augmentations",
        "action_repeat",
        "image_size",
    }  # the state script's and the pixel script's own flags; learning_starts' -1 is pixels' auto
    mine, theirs = erl.flag_ranges(), pixels.flag_ranges()
    shared = set(mine) & set(theirs) - own
    assert shared and all(mine[n] == theirs[n] for n in shared)


# ---------------------------------------------------------------- a size that cannot fit: one line before anything is built
DIMS = {erl: (11, 3), pixels: (1, 125)}  # Hopper-v4's observation and action; cartpole-swingup's action and episode
SIZE_FLAGS = ["buffer_size", "sigma_history_len", "num_q", "critic_hidden", "critic_layers", "actor_hidden", "pop_size"]
SIZE_FLAGS += ["batch_size", "distill_batch_size", "tournament_size", "eval_episodes"]
PIXEL_SIZE_FLAGS = ["image_size", "frame_stack", "feature_dim", "num_augmentations"]
TOO_BIG = [(erl, name) for name in SIZE_FLAGS] + [(pixels, name) for name in SIZE_FLAGS + PIXEL_SIZE_FLAGS]
GiB = 2**30


@pytest.mark.parametrize("script, name", TOO_BIG, ids=[f"{s.__name__.split('_')[-1]}-{n}" for s, n in TOO_BIG])
def test_a_size_that_cannot_fit_is_one_line_naming_its_flag(script, name, monkeypatch):
    monkeypatch.setattr(script, "available_memory", lambda device: 64 * GiB)
    with pytest.raises(SystemExit) as stop:
        script.check_memory(*script.memory_needed(script.Args(**{name: 10**12}), *DIMS[script]), "cpu")
    message = str(stop.value.code)
    assert "needs at least" in message and "64.0 GiB is available" in message and "\n" not in message
    assert f"--{name.replace('_', '-')}" in message.split("most of it is")[1], message


@pytest.mark.parametrize("script, name", TOO_BIG, ids=[f"{s.__name__.split('_')[-1]}-{n}" for s, n in TOO_BIG])
def test_a_run_too_big_for_the_machine_ends_in_one_line_before_anything_is_built(tmp_path, script, name):
    """Every size flag, on the command line: the check runs before an environment is built or reset (a 10^12-frame
    stack filled at the first reset hung for minutes)."""
    script_name, flag = os.path.basename(script.__file__), f"--{name.replace('_', '-')}"
    result = subprocess.run(
        [sys.executable, "-W", "ignore", os.path.join(ROOT, script_name), flag, str(10**12), "--log-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        env=dict(os.environ, MUJOCO_GL="egl"),
    )
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert len(our_lines(result.stderr)) == 1 and f"{script_name}: error: this run needs at least" in result.stderr


@pytest.mark.parametrize("script_name", ["erltd_continuous.py", "erltd_drq_pixels.py"])
@pytest.mark.parametrize(
    "flags, message",
    [
        (["--q-lr", "nan"], "--q-lr is nan"),
        (["--policy-lr", "-1"], "--policy-lr is -1.0"),
        (["--alpha-init", "-1"], "--alpha-init is -1.0"),
    ],
)
def test_bad_numbers_on_the_command_line_are_one_line(script_name, flags, message):
    assert_one_line_error(script_name, flags, message, MUJOCO_GL="egl")


# A research change above the ruler: a new optimiser in the learner and a new field in the buffer, patched in from
# outside both scripts (no edit below the ruler). The checkpoint must find and restore them by itself.
RESEARCH_CHANGE = """
import json, os, sys
import torch, tyro
sys.path.insert(0, {root!r})
import {module} as script
LEARNER, BUFFER = {learner}, {buffer}
learners = []
init, update = LEARNER.__init__, LEARNER.update
def new_init(self, *args, **kwargs):
    init(self, *args, **kwargs)
    self.bonus = torch.nn.Parameter(torch.zeros(3))
    self.bonus_optimizer = torch.optim.Adam([self.bonus], lr=0.05)
    learners.append(self)
def new_update(self, batch_size, *args, **kwargs):
    update(self, batch_size, *args, **kwargs)
    loss = (self.bonus - torch.arange(3.0)).pow(2).sum() * (1 + self.buffer.visits.max())
    self.bonus_optimizer.zero_grad()
    loss.backward()
    self.bonus_optimizer.step()
LEARNER.__init__, LEARNER.update = new_init, new_update
buffer_init, sample = BUFFER.__init__, BUFFER.sample
def new_buffer_init(self, capacity, *args, **kwargs):
    buffer_init(self, capacity, *args, **kwargs)
    self.visits = torch.zeros(capacity)
def new_sample(self, batch_size):
    batch = sample(self, batch_size)
    self.visits[batch[-1]] += 1
    return batch
BUFFER.__init__, BUFFER.sample = new_buffer_init, new_sample
script.main(tyro.cli(script.Args))
learner = learners[-1]
print("extra " + json.dumps({{"bonus": learner.bonus.tolist(), "visits": learner.buffer.visits.tolist(),
                              "adam": learner.bonus_optimizer.state_dict()["state"][0]["exp_avg"].tolist()}}))
"""


@pytest.mark.parametrize("which", ["state", "pixels"])
def test_state_added_above_the_ruler_is_checkpointed_and_resumed_bitwise_without_an_edit_below(tmp_path, which):
    from test_erltd_drq_pixels import TINY_PIXEL_FLAGS

    module, learner, buffer = (
        ("erltd_continuous", "script.EnsembleSAC", "script.ReplayBuffer")
        if which == "state"
        else ("erltd_drq_pixels", "script.EnsembleDrQ", "script.FrameStackReplayBuffer")
    )
    driver = tmp_path / "research.py"
    driver.write_text(RESEARCH_CHANGE.format(root=ROOT, module=module, learner=learner, buffer=buffer))
    flags = TINY_FLAGS + ["--checkpoint-freq", "600"] if which == "state" else TINY_PIXEL_FLAGS + ["--checkpoint-freq", "1000"]

    def start(*more):
        return subprocess.Popen(
            [sys.executable, "-W", "ignore", str(driver), *more],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env=dict(os.environ, MUJOCO_GL="egl"),
        )

    def ended(proc):
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
        lines = out.splitlines()
        return (
            json.loads(next(l for l in lines if l.startswith("summary "))[8:]),
            json.loads(next(l for l in lines if l.startswith("extra "))[6:]),
        )

    whole_summary, whole_extra = ended(start(*flags, "--log-dir", str(tmp_path / "whole")))
    run_dir = kill_after_the_first_checkpoint(start(*flags, "--log-dir", str(tmp_path / "killed")), tmp_path / "killed")
    summary, extra = ended(start("--resume", run_dir))
    assert sum(extra["visits"]) > 0 and extra == whole_extra  # the new optimiser's and buffer field's state came back
    assert summary["eval_history"] == whole_summary["eval_history"] and summary["updates"] == whole_summary["updates"]


# ---------------------------------------------------------------- who acts how: evaluation, rollouts, REDQ, Adam
class PixelEnv:
    """16 x 16 RGB frames (one stacked frame), reward 1 a step, a time-limit end after `truncate_at` steps."""

    def __init__(self, truncate_at=5):
        self.truncate_at, self.t = truncate_at, 0

    def reset(self):
        self.t = 0
        return np.full((3, 16, 16), 7, dtype=np.uint8), {}

    def step(self, action):
        self.t += 1
        return np.full((3, 16, 16), self.t, dtype=np.uint8), 1.0, False, self.t == self.truncate_at, {}


def watch_actions(actor, monkeypatch):
    """Records which of `actor`'s two ways of acting each forward used: 'deterministic' or 'sample'."""
    used, deterministic, sample = [], actor.deterministic_action, actor.sample
    monkeypatch.setattr(
        actor, "deterministic_action", lambda *a, **k: used.append("deterministic") or deterministic(*a, **k), raising=False
    )
    monkeypatch.setattr(actor, "sample", lambda *a, **k: used.append("sample") or sample(*a, **k), raising=False)
    return used


def assert_the_loaded_checkpoint_is_freed_once_restored(script, first, resume_with, tmp_path, monkeypatch):
    """Run `first` to a checkpoint, resume it, and look at the end of the resumed run whether the loaded
    checkpoint's largest replay-buffer tensor is still alive anywhere (Run.ckpt, a local, a cache)."""
    import gc
    import weakref

    script.main(first)
    [run_dir] = glob.glob(str(tmp_path / "*"))
    loaded, read = [], script.read_checkpoint

    def read_and_watch(path, flag):
        ckpt = read(path, flag)
        buffer = ckpt["training_state"]["buffer"]
        largest = max((v for v in buffer.values() if isinstance(v, torch.Tensor)), key=torch.Tensor.numel)
        loaded.append(weakref.ref(largest))
        return ckpt

    alive, finish = [], script.RunMachinery.finish

    def finish_and_look(self):
        gc.collect()
        alive.append(loaded[0]() is not None)
        return finish(self)

    monkeypatch.setattr(script, "read_checkpoint", read_and_watch)
    monkeypatch.setattr(script.RunMachinery, "finish", finish_and_look)
    summary = script.main(resume_with(run_dir))
    assert loaded and alive == [False] and summary["frames"] > first.total_timesteps


def test_a_resumed_run_frees_the_checkpoint_it_loaded_once_restored(tmp_path, monkeypatch):
    first = tiny_args(log_dir=str(tmp_path), total_timesteps=800, eval_freq=0, bias_eval_freq=0, checkpoint_freq=800)
    resume_with = lambda run_dir: erl.Args(resume=run_dir, total_timesteps=1000, cuda=False)
    assert_the_loaded_checkpoint_is_freed_once_restored(erl, first, resume_with, tmp_path, monkeypatch)
