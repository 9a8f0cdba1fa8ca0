"""The specification that both scripts meet, as tests: each runs on erltd_continuous.py (`state`) and on
erltd_drq_pixels.py (`pixels`), so that either script, copied alone, meets it. What one script alone does is in
test_erltd_continuous.py and test_erltd_drq_pixels.py."""

import dataclasses
import math
import os

import numpy as np
import pytest
import torch
import torch.nn as nn

import erltd_continuous as erl
import erltd_drq_pixels as pixels
from test_erltd_continuous import (
    DIMS,
    KNOWN,
    MUTATED,
    ConstantRewardEnv,
    GiB,
    PixelEnv,
    add_rows,
    constant_critic,
    distance,
    filled_buffer,
    make_population,
    member_params,
    new_actor,
    new_buffer,
    run_distill,
    small_learner,
    tiny_args,
    watch_actions,
)

# Every test here runs on each script.
BOTH = pytest.mark.parametrize("script", [erl, pixels], ids=["state", "pixels"])


# ---------------------------------------------------------------- truncated-variance backup, eq. (2)-(4)
@BOTH
def test_spread_is_std_by_default_and_variance_on_request(script):
    q_next = torch.tensor([[1.0, 5.0], [3.0, 5.0]])  # K = 2 critics, 2 transitions
    assert torch.allclose(script.ensemble_spread(q_next), torch.tensor([math.sqrt(2.0), 0.0]))
    assert torch.allclose(script.ensemble_spread(q_next, "variance"), torch.tensor([2.0, 0.0]))


@BOTH
def test_penalty_exponent_splits_at_sigma_one(script):
    sigma = torch.tensor([4.0, 1.0, 0.25])
    penalty = script.overestimation_penalty(sigma, exponent_hi=0.5, exponent_lo=2.0)
    # sigma > 1 uses the exponent hi, sigma <= 1 (1 included) the exponent lo
    assert torch.allclose(penalty, torch.tensor([2.0, 1.0, 0.0625]))


@BOTH
def test_truncation_turns_the_penalty_on_above_the_threshold_and_off_below(script):
    sigma = torch.tensor([2.0, 2.0, 0.5, 0.5])
    history_std = torch.tensor([0.30, 0.27, 0.29, 0.10])
    penalty = script.truncated_variance_penalty(sigma, history_std, threshold=0.28, exponent_hi=0.9, exponent_lo=1.0)
    assert torch.allclose(penalty, torch.tensor([2.0**0.9, 0.0, 0.5, 0.0]))


@BOTH
def test_tv_target_by_hand(script):
    # two transitions, K = 4 target values each
    q_next = torch.tensor([[10.0, 1.0], [12.0, 1.0], [14.0, 1.0], [16.0, 1.0]])
    sigma = script.ensemble_spread(q_next)  # std([10,12,14,16]) = sqrt(20/3), std([1,1,1,1]) = 0
    history_std = torch.tensor([0.5, 0.5])
    value, penalty = script.BACKUPS["tv"](q_next, sigma, history_std, script.Args(), None)
    expected_penalty = math.sqrt(20 / 3) ** 0.9
    assert penalty[0].item() == pytest.approx(expected_penalty, rel=1e-6) and penalty[1].item() == 0.0
    y = script.bellman_target(
        reward=torch.tensor([1.0, 2.0]),
        terminated=torch.tensor([0.0, 1.0]),
        gamma=0.99,
        value_next=value,
        next_log_prob=torch.tensor([-1.0, 3.0]),
        alpha=torch.tensor(0.2),
    )
    # y = r + gamma (1 - done) (mean - penalty - alpha log pi); the terminal transition keeps only its reward
    assert y[0].item() == pytest.approx(1.0 + 0.99 * (13.0 - expected_penalty + 0.2), rel=1e-6)
    assert y[1].item() == pytest.approx(2.0)


@BOTH
def test_every_backup_mode(script):
    q_next = torch.tensor([[3.0], [1.0], [2.0], [6.0]])  # mean 3, min 1
    sigma = script.ensemble_spread(q_next)  # sqrt(14/3) > 1
    stable, moving = torch.tensor([0.1]), torch.tensor([0.9])
    over = math.sqrt(14 / 3) ** 0.9
    value = lambda mode, hist, redq=None: script.BACKUPS[mode](q_next, sigma, hist, script.Args(), redq)[0].item()
    assert value("tv", moving) == pytest.approx(3.0 - over)
    assert value("tv", stable) == pytest.approx(3.0)
    assert value("mean", moving) == pytest.approx(3.0)  # NV: never a penalty
    assert value("nt", stable) == pytest.approx(3.0 - over)  # NT: penalty even when stable
    assert value("min", moving) == pytest.approx(1.0)  # clipped double-Q over the ensemble
    assert value("redq", moving, torch.tensor([0, 3])) == pytest.approx(3.0)  # min over the drawn pair only
    assert value("redq", moving, torch.tensor([2, 1])) == pytest.approx(1.0)


# ---------------------------------------------------------------- replay buffer and sigma histories
@BOTH
def test_history_ring_advances_only_for_sampled_transitions(script):
    buffer = filled_buffer(script)
    sampled = torch.tensor([1, 4])
    buffer.push_sigma(sampled, torch.tensor([0.5, 0.7]))
    assert buffer.sigma_count.tolist()[:6] == [0, 1, 0, 0, 1, 0]
    assert buffer.sigma_history[1].tolist() == pytest.approx([0.5, 0.0, 0.0])
    assert buffer.sigma_history[4].tolist() == pytest.approx([0.7, 0.0, 0.0])
    assert buffer.sigma_history[[0, 2, 3, 5]].abs().sum().item() == 0.0


@BOTH
def test_history_ring_wraps_and_returns_the_std_of_the_last_L_values(script):
    buffer = filled_buffer(script, history_len=3)
    idx = torch.tensor([2])
    for sigma in [1.0, 2.0, 3.0]:
        buffer.push_sigma(idx, torch.tensor([sigma]))
    history_std = buffer.push_sigma(idx, torch.tensor([7.0]))  # overwrites the oldest value, 1.0
    assert sorted(buffer.sigma_history[2].tolist()) == pytest.approx([2.0, 3.0, 7.0])
    assert history_std.item() == pytest.approx(float(np.std([2.0, 3.0, 7.0], ddof=1)), rel=1e-6)
    # a fresh history is all zeros, so its std starts at sigma / sqrt(L)-ish, not zero
    assert buffer.push_sigma(torch.tensor([0]), torch.tensor([3.0])).item() == pytest.approx(
        float(np.std([3.0, 0.0, 0.0], ddof=1)), rel=1e-6
    )


@BOTH
def test_a_new_transition_overwriting_an_old_one_starts_with_an_empty_history(script):
    buffer = new_buffer(script, 2, 1, 1, 3)
    for _ in range(2):
        add_rows(script, buffer, np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1), np.zeros(1))
    buffer.push_sigma(torch.tensor([0, 1]), torch.tensor([5.0, 5.0]))
    add_rows(script, buffer, np.ones((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.ones(1), np.zeros(1))  # row 0
    assert buffer.size == 2 and buffer.rewards[0].item() == 1.0
    assert buffer.sigma_count[:2].tolist() == [0, 1] and buffer.sigma_history[0].abs().sum().item() == 0.0


@BOTH
def test_an_update_advances_exactly_the_histories_it_sampled(script):
    learner = small_learner(script, batch_size=1, num_q=3)
    buffer = learner.buffer
    learner.update(1)
    assert int(buffer.sigma_count.sum()) == 1 and int((buffer.sigma_history != 0).sum()) == 1


@BOTH
def test_both_learners_draw_the_redq_subset_in_update_and_hand_it_to_the_critic_step(script):
    """The twins' update has one shape: sample, draw REDQ's subset, critic_step(..., redq), then the delayed steps."""
    learner = small_learner(script, batch_size=4, num_q=4, backup="redq", redq_subset=2)
    buffer = learner.buffer
    seen, step = [], learner.critic_step
    learner.critic_step = lambda *inputs: seen.append(inputs[-1]) or step(*inputs)
    learner.update(4)
    assert len(seen) == 1 and seen[0].shape == (2,) and len(set(seen[0].tolist())) == 2  # two distinct heads of 4
    actor_loss, log_prob = learner.actor_loss(buffer.sample(4)[0], torch.tensor(0.1))
    assert actor_loss.shape == () and log_prob.shape == (4,) and not log_prob.requires_grad  # the same in both


@BOTH
def test_dynamic_batch_formula(script):
    assert script.dynamic_batch_size(0, 1_000_000) == 32
    assert script.dynamic_batch_size(10_000, 1_000_000) == 34  # int(2.56) + 32
    assert script.dynamic_batch_size(500_000, 1_000_000) == 160
    assert script.dynamic_batch_size(1_000_000, 1_000_000) == 288
    assert script.dynamic_batch_size(50, 100, batch_size=64) == 64


# ---------------------------------------------------------------- networks
@BOTH
def test_population_forward_is_each_member_alone(script):
    torch.manual_seed(0)
    population = new_actor(script, 4, 3, 2, 8)
    obs = torch.randn(4, 6, 3)
    noise = torch.randn(4, 6, 2)
    together = population.sample(obs, noise)[0]
    for m in range(4):
        alone = population.sample(obs[m : m + 1], noise[m : m + 1], members=[m])[0]
        assert torch.allclose(together[m], alone[0], atol=1e-6)


# ---------------------------------------------------------------- population
@pytest.mark.parametrize("noise", ["independent", "shared"])
@BOTH
def test_distillation_lowers_the_student_teacher_distance_and_leaves_the_elite_alone(script, noise):
    """Shared noise matches the whole action distribution; independent noise (the authors') matches the mean
    actions and shrinks the student's spread, since the spread of both samples is part of its loss."""
    population, rl_actor, buffer = make_population(script)
    optimizer = script.PerMemberAdam(population.parameters(), lr=1e-3)
    states, noise_z = torch.randn(1, 256, 3), torch.randn(1, 256, 2)
    noise_z = noise_z if noise == "shared" else torch.zeros_like(noise_z)
    students, teacher_is_elite, elite = [1, 2, 3], np.array([False, True, False]), 0
    before = [distance(population, 1, rl_actor, 0, states, noise_z), distance(population, 2, population, 0, states, noise_z)]
    elite_before = member_params(population, elite)
    first, last = run_distill(
        script,
        population,
        students,
        teacher_is_elite,
        elite,
        rl_actor,
        buffer,
        optimizer,
        steps=60,
        batch_size=64,
        noise_sharing=noise,
    )
    after = [distance(population, 1, rl_actor, 0, states, noise_z), distance(population, 2, population, 0, states, noise_z)]
    assert after[0] < 0.5 * before[0] and after[1] < 0.5 * before[1]
    assert (last < first).all()
    assert all(torch.equal(a, b) for a, b in zip(elite_before, member_params(population, elite)))
    # the last batch's gradient is kept for the mutation, zero on the elite's rows
    assert population.fc1.weight.grad[students].abs().sum() > 0 and population.fc1.weight.grad[elite].abs().sum() == 0


@BOTH
def test_per_member_adam_matches_torch_adam_and_resets_per_member(script):
    torch.manual_seed(0)
    stacked = nn.Parameter(torch.randn(3, 4, 5))
    single = nn.Parameter(stacked[1].detach().clone())
    mine, reference = script.PerMemberAdam([stacked], lr=1e-2), torch.optim.Adam([single], lr=1e-2)
    for _ in range(5):
        g = torch.randn(4, 5)
        stacked.grad = torch.zeros(3, 4, 5)
        stacked.grad[1] = g
        single.grad = g.clone()
        mine.step(torch.tensor([1]))
        reference.step()
    assert torch.allclose(stacked[1], single, atol=1e-6)
    assert mine.steps.tolist() == [0.0, 5.0, 0.0]
    mine.reset([1])
    assert mine.steps.tolist() == [0.0, 0.0, 0.0] and mine.m[0][1].abs().sum() == 0


@pytest.mark.parametrize("mutation", list(MUTATED))
@BOTH
def test_each_mutation_moves_the_student_to_the_hand_computed_weights(script, mutation, monkeypatch):
    torch.manual_seed(0)
    low, high = [-1.0], [1.0]
    population = pixels.Actor(2, 1, 1, 1, low, high, feature_dim=1) if script is pixels else erl.Actor(2, 1, 1, 1, low, high)
    matrices = {name: getattr(population, name).weight for name in KNOWN if hasattr(population, name)}
    assert list(matrices.values()) == population.weight_matrices()  # every matrix the mutation may touch
    with torch.no_grad():
        for name, w in matrices.items():
            w[1] = KNOWN[name][0]
            w.grad = torch.zeros_like(w)
            w.grad[1] = KNOWN[name][1]
    untouched = {name: w[0].detach().clone() for name, w in matrices.items()}
    touched = {"distill": list(matrices), "gaussian": list(matrices), "distill-authors": ["log_std_head"], "none": []}[
        mutation
    ]  # the matrices that draw noise, in order
    draws = [KNOWN[name][2] for name in touched]
    monkeypatch.setattr(torch, "randn_like", lambda t: torch.full_like(t, draws.pop(0)))
    size = script.mutate(population, [1], mutation, 0.1)
    for name, w in matrices.items():
        assert w[1].item() == pytest.approx(MUTATED[mutation][name], abs=1e-6), name
        assert torch.equal(w[0].detach(), untouched[name])  # not a student: never changes
    changes = [MUTATED[mutation][n] - KNOWN[n][0] for n in matrices]
    assert size.item() == pytest.approx(math.sqrt(sum(c * c for c in changes)), abs=1e-6) and not draws


@BOTH
def test_selection_keeps_the_elite_and_replaces_with_copies_of_elite_then_rl_actor(script):
    population, rl_actor, _ = make_population(script, n=5)
    fitness = np.array([1.0, 9.0, 3.0, -2.0, 0.0])
    elites, survivors, replaced = script.select_next_generation(fitness, 1, 3, np.random.default_rng(0))
    assert elites == [1]
    assert sorted(survivors + replaced) == [0, 2, 3, 4] and not set(survivors) & set(replaced)
    assert replaced, "with 4 tournaments among 5, someone is not picked for this seed"
    optimizer = script.PerMemberAdam(population.parameters(), lr=1e-3)
    script.refill_population(population, rl_actor, elites, replaced, optimizer)
    assert all(torch.equal(a, b) for a, b in zip(member_params(population, replaced[0]), member_params(population, 1)))
    for m in replaced[1:]:
        assert all(torch.equal(a, b) for a, b in zip(member_params(population, m), member_params(rl_actor, 0)))


@BOTH
def test_tournament_winners_are_better_ranked_on_average(script):
    rng = np.random.default_rng(0)
    fitness = np.arange(10.0)  # member 9 is best
    counts = np.zeros(10)
    for _ in range(500):
        _, survivors, _ = script.select_next_generation(fitness, 1, 3, rng)
        counts[survivors] += 1
    assert counts[9] == 0  # the elite is never listed as a survivor: it is kept apart
    assert counts[8] > counts[4] > counts[0]


@BOTH
def test_the_elite_survives_a_generation_unchanged(script):
    population, rl_actor, buffer = make_population(script, n=5)
    optimizer = script.PerMemberAdam(population.parameters(), lr=1e-4)
    fitness = np.array([0.0, 1.0, 5.0, 2.0, 3.0])
    elites, survivors, replaced = script.select_next_generation(fitness, 1, 3, np.random.default_rng(1))
    elite_before = member_params(population, elites[0])
    script.refill_population(population, rl_actor, elites, replaced, optimizer)
    students = survivors + replaced
    run_distill(script, population, students, np.array([True] * len(students)), elites[0], rl_actor, buffer, optimizer, 3, 16)
    script.mutate(population, students, "distill", 0.1)
    assert elites == [2]
    assert all(torch.equal(a, b) for a, b in zip(elite_before, member_params(population, 2)))
    assert not all(torch.equal(a, b) for a, b in zip(member_params(population, students[0]), elite_before))


@BOTH
def test_q_bias_against_hand_computed_monte_carlo_returns(script):
    actor = new_actor(script, 1, 3, 2, 8)
    encode = (lambda obs: obs.float(),) if script is pixels else ()  # pixels: the encoder's features of obs
    q_bias = lambda critic, env, gamma, device: script.q_bias(actor, critic, *encode, env, gamma, device)
    gamma = 0.5
    # terminated after 3 steps: every state counts; returns 1.75, 1.5, 1
    bias, normalized = q_bias(constant_critic(5.0), ConstantRewardEnv(terminate_at=3), gamma, "cpu")
    assert bias == pytest.approx(5.0 - np.mean([1.75, 1.5, 1.0]))
    assert normalized == pytest.approx(bias / np.mean([1.75, 1.5, 1.0]))
    # truncated after 10 steps: the last ceil(log 0.01 / log 0.5) = 7 states have cut returns and are left out
    bias, _ = q_bias(constant_critic(0.0), ConstantRewardEnv(truncate_at=10), gamma, "cpu")
    kept = [sum(gamma**k for k in range(10 - t)) for t in range(3)]
    assert bias == pytest.approx(-np.mean(kept))
    # too short to keep any state
    assert q_bias(constant_critic(0.0), ConstantRewardEnv(truncate_at=5), gamma, "cpu") is None
    # gamma = 1: a cut episode's returns are all truncated; a terminated one counts (returns 3, 2, 1)
    assert q_bias(constant_critic(0.0), ConstantRewardEnv(truncate_at=5), 1.0, "cpu") is None
    bias, _ = q_bias(constant_critic(5.0), ConstantRewardEnv(terminate_at=3), 1.0, "cpu")
    assert bias == pytest.approx(5.0 - 2.0)
    # gamma = 0: the return is the reward, even at a cut, so every state counts
    bias, _ = q_bias(constant_critic(5.0), ConstantRewardEnv(truncate_at=4), 0.0, "cpu")
    assert bias == pytest.approx(4.0)
    if script is pixels:  # DMC: the env runs on past the training time limit, and only its first `keep` states count
        bias, _ = pixels.q_bias(actor, constant_critic(0.0), *encode, ConstantRewardEnv(truncate_at=10), gamma, "cpu", keep=2)
        assert bias == pytest.approx(-np.mean(kept[:2]))


# ---------------------------------------------------------------- the script end to end (tiny budgets)
@BOTH
def test_the_progress_rate_and_eta_count_whole_learning_generations(script):
    """A generation's 5,000 population frames are played in 5 s and paid for by 500 s of updates after it: a line
    printed inside the generation must not report the population's speed, and the ETA must hold the updates."""
    total = 30_000
    assert "ETA after the random phase" in script.progress_line(500, total, math.nan, None, (0, 0.0))
    learning = (10_000, 100.0)  # the learning phase's first generation boundary: (frames, seconds)
    inside = script.progress_line(15_000, total, 12.5, learning, learning)  # the population played, not paid yet
    assert "ETA after the first learning generation" in inside and "frames/s" not in inside
    boundary = (16_000, 610.0)  # 6,000 frames (5,000 population, 1,000 RL actor) and their updates in 510 s
    line = script.progress_line(21_000, total, 12.5, learning, boundary)
    assert line == "frames 21000/30000 | 12 frames/s | last eval 12.5 | ETA 0h12m45s"  # 9,000 frames at 6000/510


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(num_q=1), "--backup tv needs an ensemble"),
        (dict(pop_size=1), "leaves no student"),
        (dict(batch_size=-3), "--batch-size is -3"),
        (dict(pop_size=-1), "--pop-size is -1"),
        (dict(sigma_history_len=1), "--sigma-history-len is 1"),
        (dict(q_fitness_prob=1.5), "a probability"),
        (dict(teacher_elite_prob=-0.1), "a probability"),
        (dict(gamma=1.5), "--gamma is 1.5; it must be in [0.0, 1.0]"),
        (dict(tau=0.0), "--tau is 0.0; it must be in (0.0, 1.0]"),
        (dict(max_grad_norm=-1.0), "--max-grad-norm is -1.0"),
        (dict(actor_q="min", num_q=1, backup="mean"), "--actor-q min needs an ensemble"),
        (dict(backup="redq", num_q=3, redq_subset=4), "--redq-subset 4 of --num-q 3"),
    ],
)
@BOTH
def test_every_shared_argument_check_holds_in_both_scripts(script, overrides, message):
    with pytest.raises(SystemExit) as stop:
        script.validate_args(script.Args(**overrides))
    assert message in str(stop.value.code) and "\n" not in str(stop.value.code)


# ---------------------------------------------------------------- long runs: checkpoints, resume, signals, NaN guard
@BOTH
def test_a_numeric_flag_without_a_range_fails_at_start_in_one_line(script, monkeypatch):
    """A new number flag written without its Range is refused before anything runs, never run unchecked."""

    @dataclasses.dataclass
    class Unranged(script.Args):
        backup_quantile: float = 0.5

    monkeypatch.setattr(script, "Args", Unranged)
    with pytest.raises(SystemExit) as stop:
        script.validate_args(Unranged())
    message = str(stop.value.code)
    assert "--backup-quantile has no legal range: write it beside the flag in Args" in message and "\n" not in message
    assert "`backup_quantile: Annotated[float, Range(0)] = ...`" in message


# ---------------------------------------------------------------- a size that cannot fit: one line before anything is built
@BOTH
def test_the_default_sizes_fit_a_machine_of_8_gib(script, monkeypatch):
    monkeypatch.setattr(script, "available_memory", lambda device: 8 * GiB)
    script.check_memory(*script.memory_needed(script.Args(), *DIMS[script]), "cpu")


@BOTH
def test_a_gpu_run_weighs_the_gpu_and_the_host_apart(script, monkeypatch):
    free = {"cuda": 4 * GiB, "cpu": 6 * GiB}
    monkeypatch.setattr(script, "available_memory", lambda device: free[torch.device(device).type])
    on_gpu, in_host = script.memory_needed(
        script.Args(buffer_size=1000, batch_size=32, eval_episodes=2, pop_size=2), *DIMS[script]
    )
    buffer = next(k for k in on_gpu if k.startswith("--buffer-size"))
    envs = next(iter(in_host))
    script.check_memory({**on_gpu, buffer: 3 * GiB}, {envs: 5 * GiB}, "cuda")  # each fits its own pool, not one
    with pytest.raises(SystemExit, match="GiB of cuda memory and 4.0 GiB is available; most of it is --buffer-size"):
        script.check_memory({**on_gpu, buffer: 5 * GiB}, in_host, "cuda")
    with pytest.raises(SystemExit, match="GiB of cpu memory and 6.0 GiB is available; most of it is --pop-size"):
        script.check_memory(on_gpu, {envs: 7 * GiB}, "cuda")
    with pytest.raises(SystemExit, match="GiB of cpu memory and 6.0 GiB is available; most of it is --pop-size"):
        script.check_memory({**on_gpu, buffer: 3 * GiB}, {envs: 5 * GiB}, "cpu")  # a CPU run has one pool


@BOTH
def test_the_estimate_is_a_lower_bound_of_the_real_buffer_and_critics(script):
    """The buffer is counted to within the pixel ring's margin, the critics (and DrQ's encoder) exactly, weights x 5:
    themselves, their targets, gradients and Adam's two moments; an estimate above what is built would refuse runs
    that fit."""
    sizes = dict(buffer_size=3000, sigma_history_len=7, num_q=3, critic_hidden=24, critic_layers=3, frame_stack=2)
    if script is erl:
        sizes.pop("frame_stack")
    args, dims = script.Args(**sizes), DIMS[script]
    on_device, _ = script.memory_needed(args, *dims)
    if script is erl:
        buffer = erl.ReplayBuffer(args.buffer_size, dims[0], dims[1], args.sigma_history_len, "cpu")
        critic = erl.EnsembleCritic(args.num_q, dims[0], dims[1], args.critic_hidden, args.critic_layers)
        estimated_buffer = on_device["--buffer-size, --sigma-history-len (the replay buffer)"]
        estimated_critics = on_device["--num-q, --critic-hidden, --critic-layers (the critics)"]
    else:
        shape = (3 * args.frame_stack, args.image_size, args.image_size)
        frame = (3, args.image_size, args.image_size)
        buffer = pixels.FrameStackReplayBuffer(
            args.buffer_size, frame, args.frame_stack, dims[0], args.sigma_history_len, "cpu", dims[1]
        )
        critic = pixels.EnsembleCritic(args.num_q, shape, dims[0], args.critic_hidden, args.critic_layers, args.feature_dim)
        estimated_buffer = sum(v for k, v in on_device.items() if k.startswith("--buffer-size"))
        estimated_critics = on_device["--feature-dim, --num-q, --critic-hidden, --critic-layers (encoder and critics)"]
    built = sum(t.numel() * t.element_size() for t in vars(buffer).values() if isinstance(t, torch.Tensor))
    assert 0.98 * built <= estimated_buffer <= built
    weights = sum(p.numel() for p in critic.parameters())
    assert estimated_critics == 5 * 4 * weights


@BOTH
def test_the_updates_that_pay_for_the_population_use_the_dynamic_batch(script, monkeypatch, tmp_path):
    """Step (f): every update paid for the population's frames samples int(batch_size*|D|/capacity) + 32 transitions
    of the buffer as it is after the RL actor's episode, and every update inside the episode `batch_size`."""
    paid, every_update = [], []
    original_pay = script.pay_owed_updates

    def recording_pay(learner, state, stop):
        expected = script.dynamic_batch_size(learner.buffer.size, learner.buffer.capacity, learner.args.batch_size)
        update = learner.update
        learner.update = lambda batch_size, **kw: (paid.append((batch_size, expected)), update(batch_size, **kw))
        try:
            original_pay(learner, state, stop)
        finally:
            learner.update = update

    original_update = (script.EnsembleSAC if script is erl else script.EnsembleDrQ).update

    def recording_update(self, batch_size, *a, **kw):
        every_update.append(batch_size)
        return original_update(self, batch_size, *a, **kw)

    monkeypatch.setattr(script, "pay_owed_updates", recording_pay)
    monkeypatch.setattr(script.EnsembleSAC if script is erl else script.EnsembleDrQ, "update", recording_update)
    if script is erl:
        args = tiny_args(log_dir=str(tmp_path))
    else:
        from test_erltd_drq_pixels import tiny_args as tiny_pixel_args

        args = tiny_pixel_args(log_dir=str(tmp_path))
    summary = script.main(args)
    # one paid update per population agent step (the pixel script's frames are agent steps x action repeat)
    assert summary["population_frames"] > 0 and len(paid) == summary["population_frames"] // summary.get("action_repeat", 1)
    assert all(batch == expected for batch, expected in paid) and any(b != args.batch_size for b, _ in paid)
    assert len(every_update) == summary["updates"]  # the rest, inside the RL actor's episodes: `batch_size`
    assert every_update.count(args.batch_size) == summary["updates"] - len(paid)


@BOTH
def test_a_field_a_checkpoint_cannot_save_is_one_line_at_the_first_checkpoint(script, monkeypatch, tmp_path):
    learner = script.EnsembleSAC if script is erl else script.EnsembleDrQ
    init = learner.__init__

    def with_a_file(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.log_file = open(os.devnull)  # no checkpoint can restore an open file

    monkeypatch.setattr(learner, "__init__", with_a_file)
    if script is erl:
        args = tiny_args(log_dir=str(tmp_path), checkpoint_freq=600)
    else:
        from test_erltd_drq_pixels import tiny_args as tiny_pixel_args

        args = tiny_pixel_args(log_dir=str(tmp_path), checkpoint_freq=1000)
    with pytest.raises(SystemExit) as stop:
        script.main(args)
    message = str(stop.value.code)
    assert "checkpoint: learner.log_file is a TextIOWrapper" in message and "\n" not in message


# ---------------------------------------------------------------- who acts how: evaluation, rollouts, REDQ, Adam
@BOTH
def test_evaluation_plays_the_actors_deterministic_action(script, monkeypatch):
    learner = small_learner(script)
    used = watch_actions(learner.actor, monkeypatch)
    if script is pixels:
        score = pixels.evaluate(learner.actor, learner.encode, [PixelEnv(), PixelEnv()], torch.device("cpu"))
    else:
        score = erl.evaluate(
            learner.actor, [ConstantRewardEnv(truncate_at=5), ConstantRewardEnv(truncate_at=5)], torch.device("cpu")
        )
    assert score == 5.0 and used and set(used) == {"deterministic"}


@BOTH
def test_the_populations_rollouts_sample_their_actions(script, monkeypatch):
    """Step (a) of a generation (Alg. 1 l.7-11): members explore with sampled actions; only the rollout is watched
    (distillation's own forwards are another rule)."""
    learner = small_learner(script, pop_size=3, distill_steps=1, distill_batch_size=4)
    if script is pixels:
        population = pixels.Actor(3, learner.critic.encoder.out_dim, 2, 8, [-1.0] * 2, [1.0] * 2, 4)
        envs = [PixelEnv(truncate_at=3 + i) for i in range(3)]
    else:
        population = erl.Actor(3, learner.buffer.obs.shape[1], 2, 8, [-1.0] * 2, [1.0] * 2)
        envs = [ConstantRewardEnv(truncate_at=3 + i) for i in range(3)]
    optimizer = script.PerMemberAdam(population.parameters(), 1e-3)
    watched, play = [], script.play_episodes

    def rollout(*a, **k):
        with pytest.MonkeyPatch.context() as inside:
            watched.append(watch_actions(population, inside))
            return play(*a, **k)

    monkeypatch.setattr(script, "play_episodes", rollout)
    generation = script.run_generation(learner.args, population, learner, optimizer, envs, np.random.default_rng(0), 100)
    [used] = watched  # one rollout per generation
    assert [len(r) for r in generation.returns] == [1, 1, 1] and used and set(used) == {"sample"}


@BOTH
def test_a_replaced_members_distillation_adam_starts_afresh_and_the_others_keep_theirs(script):
    population, rl_actor, buffer = make_population(script, n=5)
    optimizer = script.PerMemberAdam(population.parameters(), lr=1e-3)
    run_distill(script, population, [0, 1, 2, 3, 4], np.array([False] * 5), 0, rl_actor, buffer, optimizer, 2, 8)
    before = [(m.clone(), v.clone()) for m, v in zip(optimizer.m, optimizer.v)]
    steps = optimizer.steps.clone()
    assert all(bool((m[member] != 0).any()) for m, _ in before for member in range(5))  # every member has moments
    script.refill_population(population, rl_actor, [1], [3, 4], optimizer)  # 3 copies the elite, 4 the RL actor
    for (m, v), (m0, v0) in zip(zip(optimizer.m, optimizer.v), before):
        assert not m[[3, 4]].any() and not v[[3, 4]].any()
        assert torch.equal(m[[0, 1, 2]], m0[[0, 1, 2]]) and torch.equal(v[[0, 1, 2]], v0[[0, 1, 2]])
    assert optimizer.steps[[3, 4]].tolist() == [0.0, 0.0] and torch.equal(optimizer.steps[:3], steps[:3])


@BOTH
def test_redqs_critic_subset_is_drawn_anew_at_random_at_every_update(script):
    learner = small_learner(script, batch_size=4, num_q=10, backup="redq", redq_subset=2)
    subsets, step = [], learner.critic_step
    learner.critic_step = lambda *inputs: subsets.append(tuple(sorted(inputs[-1].tolist()))) or step(*inputs)
    for _ in range(60):
        learner.update(4)
    assert len(subsets) == 60 and all(len(set(s)) == 2 and set(s) <= set(range(10)) for s in subsets)
    assert len(set(subsets)) >= 20  # 45 pairs: 60 independent draws hit about 33 of them; a fixed pair hits 1
    assert sum(a != b for a, b in zip(subsets, subsets[1:])) >= 50  # and consecutive updates differ
