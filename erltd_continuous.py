# ERL-TD on SAC for gymnasium MuJoCo from proprioceptive state (Chen et al., "ERL-TD: Evolutionary Reinforcement
# Learning Enhanced with Truncated Variance and Distillation Mutation", AAAI 2024). Read top to bottom: arguments,
# networks, replay buffer, truncated-variance backup, SAC learner, population and mutation, rollouts, one generation,
# the training loop; below the "run machinery" ruler, what a first reading may skip. "Alg. 1 l.N" is the paper's
# Algorithm 1, "eq. (N)" its equations; README.md lists where we deviate.
from __future__ import annotations  # lazy: the choices of --backup and --mutation are the tables below

import json
import math
import os
import random
import signal
import sys
import time
import typing
from dataclasses import asdict, dataclass, field
from typing import Annotated, Callable, Literal, NamedTuple, Optional

os.environ.setdefault("MUJOCO_GL", "egl")  # software rendering for --capture-video on machines without a display

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from torch.utils.tensorboard import SummaryWriter


@dataclass
class Args:  # a number's legal range is its Range, checked at start; a table's flag lists its entries in --help
    # The paper's method, in Algorithm 1's order: environment and budget
    env_id: str = "Hopper-v4"
    """the gymnasium environment id (any Box-action env)"""
    total_timesteps: Annotated[int, Range(1)] = 1_000_000
    """total environment frames, those of the RL actor and of every population member (evaluation excluded)"""
    learning_starts: Annotated[int, Range(0)] = 10_000
    """random frames of the RL actor before any update and before the population starts playing"""

    # Networks (Alg. 1 l.1-4) and replay buffer (l.5)
    actor_hidden: Annotated[int, Range(1)] = 256
    """width of the two hidden layers of every actor (RL and population)"""
    num_q: Annotated[int, Range(1)] = 4
    """K, the number of critics in the ensemble"""
    critic_hidden: Annotated[int, Range(1)] = 512
    """width of the critics' hidden layers (256 is a sensible CPU choice)"""
    critic_layers: Annotated[int, Range(1)] = 3
    """number of hidden layers of every critic"""
    buffer_size: Annotated[int, Range(1)] = 1_000_000
    """the replay buffer's capacity"""

    # SAC updates with the truncated-variance target (l.12-22)
    batch_size: Annotated[int, Range(1)] = 256
    """batch of the updates made during the RL actor's episode, and the 256 of the dynamic batch formula"""
    gamma: Annotated[float, Range(0.0, 1.0)] = 0.99
    """the discount factor"""
    tau: Annotated[float, Range(0.0, 1.0, least_excluded=True)] = 0.005
    """soft-update rate of the target critics and the target actor"""
    policy_lr: Annotated[float, Range(0.0, least_excluded=True)] = 6e-4
    """learning rate of the actor"""
    q_lr: Annotated[float, Range(0.0, least_excluded=True)] = 6e-4
    """learning rate of the critics"""
    alpha_lr: Annotated[float, Range(0.0, least_excluded=True)] = 3e-4
    """learning rate of the entropy temperature"""
    alpha_init: Annotated[float, Range(0.0, least_excluded=True)] = 1.0
    """initial entropy temperature"""
    autotune: bool = True
    """tune the entropy temperature towards the target entropy -|A|"""
    policy_frequency: Annotated[int, Range(1)] = 2
    """update the actor and the temperature every this many critic updates"""
    max_grad_norm: Annotated[float, Range(0.0)] = 10.0
    """gradient-norm clip of actor and critics (0: no clipping, as CleanRL)"""
    backup: Annotated[Literal[tuple(BACKUPS)], tyro.conf.arg(help=table_help("Bellman target V(s'), eq. (3)", BACKUPS))] = "tv"
    """the Bellman target: an entry of BACKUPS, whose docstrings --help lists"""
    spread: Literal["std", "variance"] = "std"
    """the ensemble spread sigma used in the penalty: std (authors' code) or variance (the paper's text)"""
    penalty_exponent_hi: Annotated[float, Range(0.0)] = 0.9
    """the penalty's exponent where sigma > 1 (the x of the paper's alpha-x-y, Fig. 9)"""
    penalty_exponent_lo: Annotated[float, Range(0.0)] = 1.0
    """the penalty's exponent where sigma <= 1 (the y of the paper's alpha-x-y, Fig. 9)"""
    truncation_threshold: Annotated[float, Range(0.0)] = 0.28
    """theta: the penalty is on while the std of a transition's sigma history exceeds it"""
    sigma_history_len: Annotated[int, Range(2)] = 15
    """L: length of every transition's sigma history"""
    redq_subset: Annotated[int, Range(1)] = 2
    """critics drawn at random for the min of `--backup redq`"""

    # Population: fitness, selection, distillation mutation (l.23-26) and the updates that pay for it
    pop_size: Annotated[int, Range(0)] = 5
    """M, the number of population actors (0: no EA, plain SAC with the critic ensemble)"""
    num_elites: Annotated[int, Range(1)] = 1
    """elites kept unchanged every generation"""
    tournament_size: Annotated[int, Range(1)] = 3
    """size of the selection tournaments"""
    episodes_per_member: Annotated[int, Range(1)] = 1
    """episodes every member plays per generation"""
    q_fitness_prob: Annotated[float, Range(0.0, 1.0)] = 0.8
    """probability that a generation's fitness adds the mean ensemble Q of the members' (s, a) to their returns"""
    teacher_elite_prob: Annotated[float, Range(0.0, 1.0)] = 0.2
    """probability that a student's teacher is the elite instead of the RL actor"""
    distill_steps: Annotated[int, Range(0)] = 10
    """Adam steps of distillation per student and generation"""
    distill_batch_size: Annotated[int, Range(1)] = 64
    """states per distillation step"""
    distill_lr: Annotated[float, Range(0.0, least_excluded=True)] = 1e-4
    """learning rate of the students' own distillation optimisers"""
    mutation: Annotated[Literal[tuple(MUTATIONS)], tyro.conf.arg(help=table_help("the students' change", MUTATIONS))] = (
        "distill"
    )
    """how the students change after distillation: an entry of MUTATIONS, whose docstrings --help lists"""
    mutation_scale: Annotated[float, Range(0.0)] = 0.1
    """mutation noise relative to |gradient| (distill*) or to |weight| (gaussian)"""
    distill_noise: Literal["independent", "shared"] = "independent"
    """distillation's noise z of teacher and student: independent (authors' code) or one z for both (a copy: no g)"""
    dynamic_batch: bool = True
    """updates that pay for the population's frames use B = int(batch_size*|D|/capacity) + 32 (primacy-bias remedy)"""

    # Evaluation and diagnostics
    eval_freq: Annotated[int, Range(0)] = 5000
    """evaluate the RL actor and the elite every this many frames (0: only at the end)"""
    eval_episodes: Annotated[int, Range(1)] = 10
    """deterministic episodes per evaluation, played side by side"""
    bias_eval_freq: Annotated[int, Range(0)] = 10_000
    """measure the critics' bias against Monte-Carlo returns every this many frames (0: never)"""

    # SAC-parity and compatibility: CleanRL's choices where the authors' code differs (benchmark/run.py sac-cleanrl)
    policy_delay_compensation: bool = False
    """at each delayed actor step, update actor and temperature --policy-frequency times (TD3-style, CleanRL's SAC)"""
    target_frequency: Annotated[int, Range(0)] = 0
    """soft-update the targets every this many critic updates (0: with each actor step, authors' code; CleanRL: 1)"""
    next_action_actor: Literal["target", "online"] = "target"
    """the actor that draws a' and log pi(a'|s') in the target: the target actor (authors) or the actor (CleanRL)"""
    actor_q: Literal["mean", "min"] = "mean"
    """the actor maximises the mean of the K critics (authors' code) or their min (CleanRL's two critics)"""
    actor_log_std: Literal["clamp", "tanh"] = "clamp"
    """log-std head: clamped to [-20, 2] (authors' code) or tanh-squashed into [-5, 2] (CleanRL, SpinUp)"""
    critic_norm: Literal["layernorm", "none"] = "layernorm"
    """LayerNorm after every hidden layer of the critics (authors' code) or none (CleanRL)"""
    critic_activation: Literal["leaky_relu", "relu"] = "leaky_relu"
    """the critics' hidden activation: leaky ReLU (authors' code) or ReLU (CleanRL)"""
    noise_per: Literal["sample", "batch"] = "sample"
    """z of the updates' and distillation's sampled actions: one per sample (SAC) or one per batch (authors' code)"""
    tanh_correction: Literal["exact", "epsilon"] = "exact"
    """log pi's tanh correction: exact, or log(scale (1 - tanh(u)^2) + 1e-7) (authors' code: bounded at saturation)"""
    episode_actor_steps: Literal["delayed", "every-update"] = "delayed"
    """actor, temperature and target steps during the RL actor's episode: delayed, or every update (authors' code)"""

    # Run setup
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (part of the run name under `runs/`)"""
    seed: Annotated[int, Range(0, 2**31 - 1)] = 1
    """seed of the experiment (environments, torch, numpy, python)"""
    torch_deterministic: bool = True
    """if toggled, torch uses deterministic algorithms (same seed, same machine: same learning curve)"""
    cuda: bool = True
    """if toggled, cuda is used when available"""
    threads: Annotated[int, Range(0)] = 1
    """torch CPU threads (0: torch's default, one per core); one suits these small networks (README, Speed)"""
    compile: bool = False
    """compile the learner's two update steps (torch.compile; CUDA graphs on a GPU); off: no gain on a CPU (README)"""
    capture_video: bool = False
    """record videos of the evaluation episodes of the first evaluation env (under `videos/`)"""
    save_model: bool = False
    """save the RL actor, the population (with the elite's index) and the critics to `runs/<run>/erltd.pt` at the end"""
    evaluate_checkpoint: Optional[str] = None
    """path of a `--save-model` checkpoint: evaluate its RL actor and elite for `--eval-episodes` episodes and exit"""
    log_dir: str = "runs"
    """folder of the TensorBoard runs"""
    track: bool = False
    """if toggled, track the run with Weights and Biases (its TensorBoard scalars synced, videos uploaded)"""
    wandb_project_name: str = "erltd"
    """the wandb project of --track"""
    wandb_entity: Optional[str] = None
    """the wandb entity (team) of --track"""
    print_freq: Annotated[int, Range(0)] = 5000
    """print a progress line every this many frames"""
    checkpoint_freq: Annotated[int, Range(0)] = 50_000
    """write the training state to `runs/<run>/checkpoint.pt` every this many frames (0: never; a signal writes one)"""
    resume: Optional[str] = None
    """continue the run of this checkpoint (a checkpoint.pt or its run folder) in the same folder, with its arguments"""


# ---------------------------------------------------------------- networks
class EnsembleLinear(nn.Module):
    """n independent linear layers in one module (weight [n, in, out]): one batched matmul serves all n members."""

    def __init__(self, n: int, in_features: int, out_features: int):
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)  # nn.Linear's default initialisation, member by member
        self.weight = nn.Parameter(torch.empty(n, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, members=None, detach: bool = False) -> torch.Tensor:
        weight, bias = (self.weight.detach(), self.bias.detach()) if detach else (self.weight, self.bias)
        if members is not None:
            weight, bias = weight[members], bias[members]
        return torch.baddbmm(bias, x, weight)  # x: [n, batch, in]


class EnsembleCritic(nn.Module):
    """K critics Q_k(s, a) (Alg. 1 l.1), batched over k: Linear-LayerNorm-leaky ReLU layers (authors' code)."""

    def __init__(
        self, num_q: int, obs_dim: int, act_dim: int, hidden: int, layers: int, norm="layernorm", activation="leaky_relu"
    ):
        super().__init__()
        self.norm, self.activation = norm == "layernorm", F.leaky_relu if activation == "leaky_relu" else F.relu
        dims = [obs_dim + act_dim] + [hidden] * layers
        self.hidden = nn.ModuleList(EnsembleLinear(num_q, i, o) for i, o in zip(dims[:-1], dims[1:]))
        self.norm_weight = nn.ParameterList(nn.Parameter(torch.ones(num_q, 1, hidden)) for _ in range(layers))
        self.norm_bias = nn.ParameterList(nn.Parameter(torch.zeros(num_q, 1, hidden)) for _ in range(layers))
        self.out = EnsembleLinear(num_q, hidden, 1)
        self.num_q = num_q

    def forward(self, obs: torch.Tensor, action: torch.Tensor, detach: bool = False) -> torch.Tensor:
        """Q values [K, batch]; `detach` lets the actor's loss reach the actions without critic weight gradients."""
        x = torch.cat([obs, action], -1).expand(self.num_q, -1, -1)
        for layer, w, b in zip(self.hidden, self.norm_weight, self.norm_bias):
            w, b = (w.detach(), b.detach()) if detach else (w, b)
            h = layer(x, detach=detach)
            x = self.activation(torch.addcmul(b, F.layer_norm(h, h.shape[-1:]), w) if self.norm else h)
        return self.out(x, detach=detach).squeeze(-1)


LOG_STD_MIN, LOG_STD_MAX, TANH_LOG_STD_MIN = -20.0, 2.0, -5.0


class Actor(nn.Module):
    """n tanh-Gaussian policies batched [n, batch, dim]: n = 1 for the RL actor, n = M for the population."""

    def __init__(
        self,
        n: int,
        obs_dim: int,
        act_dim: int,
        hidden: int,
        action_low,
        action_high,
        log_std: str = "clamp",
        tanh_correction: str = "exact",
    ):
        super().__init__()
        self.tanh_log_std, self.tanh_epsilon = log_std == "tanh", tanh_correction == "epsilon"
        self.fc1 = EnsembleLinear(n, obs_dim, hidden)
        self.fc2 = EnsembleLinear(n, hidden, hidden)
        self.mean_head = EnsembleLinear(n, hidden, act_dim)
        self.log_std_head = EnsembleLinear(n, hidden, act_dim)
        low, high = torch.as_tensor(action_low, dtype=torch.float32), torch.as_tensor(action_high, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2)
        self.register_buffer("action_bias", (high + low) / 2)
        constant = 0.5 * math.log(2 * math.pi) + 2 * math.log(2) + torch.log(self.action_scale)  # per action dim
        self.log_prob_offset = -float(constant.sum())  # the part of log pi(a|s) that is the same everywhere

    def forward(self, obs: torch.Tensor, members=None):
        x = F.relu(self.fc1(obs, members))
        x = F.relu(self.fc2(x, members))
        log_std = self.log_std_head(x, members)
        if self.tanh_log_std:  # CleanRL/SpinUp: squash into [-5, 2], std 0.22 at initialisation instead of 1
            log_std = TANH_LOG_STD_MIN + 0.5 * (LOG_STD_MAX - TANH_LOG_STD_MIN) * (torch.tanh(log_std) + 1)
        else:
            log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        return self.mean_head(x, members), log_std

    def sample(self, obs: torch.Tensor, noise: Optional[torch.Tensor] = None, members=None):
        """Reparameterised action tanh(mean + std*z)*scale + bias and its tanh-corrected log-probability."""
        mean, log_std = self(obs, members)
        if noise is None:
            noise = torch.randn_like(mean)
        u = torch.addcmul(mean, log_std.exp(), noise)
        action = torch.addcmul(self.action_bias, torch.tanh(u), self.action_scale)
        if self.tanh_epsilon:  # --tanh-correction epsilon (authors' code): at most -log 1e-7 where an action saturates
            log_det = torch.log(self.action_scale * (1 - torch.tanh(u).pow(2)) + 1e-7)
            return action, (-0.5 * noise.pow(2) - log_std - log_det).sum(-1) - 0.5 * math.log(2 * math.pi) * u.shape[-1]
        # log N(u; mean, std) - log|da/du|, log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)); constants: offset
        log_prob = (2 * (u + F.softplus(-2 * u)) - 0.5 * noise.pow(2) - log_std).sum(-1)
        return action, log_prob + self.log_prob_offset

    def deterministic_action(self, obs: torch.Tensor, members=None) -> torch.Tensor:
        """tanh(mean) * scale + bias, drawing no noise (evaluation must not move the training random state)."""
        return torch.addcmul(self.action_bias, torch.tanh(self(obs, members)[0]), self.action_scale)

    def weight_matrices(self):
        """The weight matrices that mutation touches (biases are left alone, as in the authors' code)."""
        return [self.fc1.weight, self.fc2.weight, self.mean_head.weight, self.log_std_head.weight]


def new_actor(n: int, obs_dim: int, act_dim: int, low, high, args: Args) -> Actor:
    """n policies as the flags build them: the RL actor and its target (n = 1), the population (n = M)."""
    return Actor(n, obs_dim, act_dim, args.actor_hidden, low, high, args.actor_log_std, args.tanh_correction)


def new_critic(obs_dim: int, act_dim: int, args: Args) -> EnsembleCritic:
    """The K critics as the flags build them."""
    hidden, layers = args.critic_hidden, args.critic_layers
    return EnsembleCritic(args.num_q, obs_dim, act_dim, hidden, layers, args.critic_norm, args.critic_activation)


def action_noise(n: int, batch_size: int, act_dim: int, per: str, device) -> torch.Tensor:
    """z [n, batch, act_dim] for `Actor.sample`: one per sample, or one per member's batch (--noise-per batch)."""
    if per == "batch":
        return torch.randn(n, 1, act_dim, device=device).expand(n, batch_size, act_dim).contiguous()
    return torch.randn(n, batch_size, act_dim, device=device)


@torch.no_grad()
def copy_member(dst: Actor, dst_index: int, src: Actor, src_index: int) -> None:
    for p_dst, p_src in zip(dst.parameters(), src.parameters()):
        p_dst[dst_index].copy_(p_src[src_index])


# ---------------------------------------------------------------- replay buffer
class ReplayBuffer:
    """Torch ring buffer: each transition has a ring of its last L sigmas (Alg. 1 l.10-11), advanced when sampled."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, history_len: int, device):
        self.capacity, self.history_len, self.device = capacity, history_len, device
        self.obs = torch.zeros(capacity, obs_dim, device=device)
        self.next_obs = torch.zeros(capacity, obs_dim, device=device)
        self.actions = torch.zeros(capacity, act_dim, device=device)
        self.rewards = torch.zeros(capacity, device=device)
        self.terminated = torch.zeros(capacity, device=device)
        self.sigma_history = torch.zeros(capacity, history_len, device=device)
        self.sigma_count = torch.zeros(capacity, dtype=torch.long, device=device)
        self.ptr, self.size = 0, 0

    def add(self, obs, next_obs, actions, rewards, terminated) -> torch.Tensor:
        """Store a batch of transitions (numpy rows); returns their indices."""
        idx = (self.ptr + torch.arange(len(obs), device=self.device)) % self.capacity
        rows = (obs, next_obs, actions, rewards, terminated)
        for store, values in zip((self.obs, self.next_obs, self.actions, self.rewards, self.terminated), rows):
            store[idx] = torch.as_tensor(np.asarray(values), dtype=torch.float32, device=self.device)
        self.sigma_history[idx] = 0.0
        self.sigma_count[idx] = 0
        self.ptr = (self.ptr + len(obs)) % self.capacity
        self.size = min(self.size + len(obs), self.capacity)
        return idx

    def sample(self, batch_size: int):
        """`batch_size` transitions drawn uniformly, with their indices (the sigma rings they advance)."""
        idx = torch.randint(0, self.size, (batch_size,), device=self.device)
        return self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx], self.terminated[idx], idx

    def push_sigma(self, idx: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """Alg. 1 l.15-16: write sigma into each sampled transition's ring and return the std of its history.
        A transition drawn twice in one batch advances once (plain index assignment, no accumulation)."""
        slot = self.sigma_count[idx] % self.history_len
        self.sigma_history[idx, slot] = sigma
        self.sigma_count[idx] += 1
        return self.sigma_history[idx].std(1)


def dynamic_batch_size(buffer_size: int, capacity: int, batch_size: int = 256) -> int:
    """The paper's primacy-bias remedy: small batches while the buffer is nearly empty."""
    return int(batch_size * buffer_size / capacity) + 32


# ---------------------------------------------------------------- truncated-variance Bellman backup
def ensemble_spread(q_next: torch.Tensor, spread: str = "std") -> torch.Tensor:
    """sigma = std_k (authors' code) or var_k (paper's "Q_var") of the K target values [K, batch]."""
    if q_next.shape[0] < 2:
        return torch.zeros_like(q_next[0])
    return q_next.var(0) if spread == "variance" else q_next.std(0)


def overestimation_penalty(sigma: torch.Tensor, exponent_hi: float = 0.9, exponent_lo: float = 1.0) -> torch.Tensor:
    """Q_over before truncation, eq. (4): sigma^exponent_hi where sigma > 1, sigma^exponent_lo elsewhere (Fig. 9)."""
    return torch.where(sigma > 1, sigma.pow(exponent_hi), sigma.pow(exponent_lo))


def truncated_variance_penalty(sigma, history_std, threshold=0.28, exponent_hi=0.9, exponent_lo=1.0):
    """Eq. (4): the penalty is on while sigma is still moving (std of its history above theta), off once stable."""
    penalty = overestimation_penalty(sigma, exponent_hi, exponent_lo)
    return torch.where(history_std > threshold, penalty, torch.zeros_like(penalty))


def tv_backup(q_next, sigma, history_std, args, subset):
    """TV, the paper's backup, eq. (3)-(4): the ensemble mean less the truncated penalty."""
    penalty = truncated_variance_penalty(
        sigma, history_std, args.truncation_threshold, args.penalty_exponent_hi, args.penalty_exponent_lo
    )
    return q_next.mean(0) - penalty, penalty


def mean_backup(q_next, sigma, history_std, args, subset):
    """NV ablation (Fig. 7(b)): the ensemble mean, never a penalty."""
    return q_next.mean(0), torch.zeros_like(sigma)


def nt_backup(q_next, sigma, history_std, args, subset):
    """NT ablation (Fig. 7(b)): the penalty without truncation, always on."""
    penalty = overestimation_penalty(sigma, args.penalty_exponent_hi, args.penalty_exponent_lo)
    return q_next.mean(0) - penalty, penalty


def min_backup(q_next, sigma, history_std, args, subset):
    """Clipped double-Q over the ensemble, as SAC and TD3 (Fig. 8)."""
    return q_next.min(0).values, torch.zeros_like(sigma)


def redq_backup(q_next, sigma, history_std, args, subset):
    """REDQ (Fig. 8): the min over `subset`, critics drawn at random for every update."""
    return q_next[subset].min(0).values, torch.zeros_like(sigma)


# --backup: V(s') before the entropy bonus, eq. (3), and the penalty it subtracted. One signature:
# (target values q_next [K, batch], their spread sigma, sigma's history std, args, the drawn critics or None).
BACKUPS = {"tv": tv_backup, "mean": mean_backup, "nt": nt_backup, "min": min_backup, "redq": redq_backup}


def bellman_target(reward, terminated, gamma, value_next, next_log_prob, alpha):
    """Eq. (2): y = r + gamma (1 - terminated) (V(s') - alpha log pi(a'|s')); time-limit truncation bootstraps."""
    return reward + gamma * (1.0 - terminated) * (value_next - alpha * next_log_prob)


# ---------------------------------------------------------------- SAC learner with the critic ensemble
def update_schedule(update: int, in_episode: bool, args: Args) -> tuple:
    """Alg. 1 l.20-22's delays: (actor-and-temperature steps, whether the targets move) at the `update`-th update.
    - The actor is due every --policy-frequency updates (the authors' delay), and at every update of (e) with
      --episode-actor-steps every-update.
    - A due actor makes --policy-frequency steps with --policy-delay-compensation (CleanRL's SAC), else one.
    - The targets move every --target-frequency updates, or whenever the actor is due where it is 0."""
    actor_due = update % args.policy_frequency == 0 or (in_episode and args.episode_actor_steps == "every-update")
    steps_when_due = args.policy_frequency if args.policy_delay_compensation else 1
    actor_steps = steps_when_due if actor_due else 0
    if args.target_frequency:
        return actor_steps, update % args.target_frequency == 0
    return actor_steps, actor_due


class EnsembleSAC:
    """The RL side of ERL-TD (Alg. 1 l.12-22): SAC with K critics trained on the truncated-variance target."""

    def __init__(self, obs_dim, act_dim, action_low, action_high, args: Args, buffer: ReplayBuffer, device):
        self.args, self.buffer = args, buffer
        self.actor = new_actor(1, obs_dim, act_dim, action_low, action_high, args).to(device)
        self.actor_target = new_actor(1, obs_dim, act_dim, action_low, action_high, args).to(device)
        self.critic = new_critic(obs_dim, act_dim, args).to(device)
        self.critic_target = new_critic(obs_dim, act_dim, args).to(device)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.log_alpha = torch.tensor(math.log(args.alpha_init), device=device, requires_grad=True)
        self.target_entropy = -float(act_dim)
        fused = dict(fused=True) if device.type in ("cpu", "cuda") else {}
        adam = dict(foreach=True, capturable=device.type == "cuda") if args.compile else fused  # compile traces foreach
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=args.policy_lr, **adam)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=args.q_lr, **adam)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=args.alpha_lr, **adam)
        self.online = list(self.actor.parameters()) + list(self.critic.parameters())
        self.targets = list(self.actor_target.parameters()) + list(self.critic_target.parameters())
        self.num_updates = 0
        self.stats: dict = {}  # every update's statistics since the last take_update_stats, on the device
        self.act_dim = act_dim
        if args.compile:  # as LeanRL: the two steps below through torch.compile, their eager code unchanged
            self.critic_step, self.actor_and_alpha_step = map(compiled, (self.critic_step, self.actor_and_alpha_step))

    def target_values(self, next_obs, noise=None):
        """Q_k(s', a') of the target critics [K, batch], a' ~ pi_target(s') (--next-action-actor), and log pi(a'|s')."""
        actor = self.actor_target if self.args.next_action_actor == "target" else self.actor
        next_actions, next_log_prob = actor.sample(next_obs[None], noise)
        return self.critic_target(next_obs, next_actions[0]), next_log_prob[0]

    def critic_loss(self, obs, actions, target):
        """Alg. 1 l.17-19: every head regresses on the same target (mean squared error)."""
        q = self.critic(obs, actions)
        return (q - target).pow(2).mean(), q.detach().mean()

    def actor_loss(self, obs, alpha, noise=None):
        """Alg. 1 l.21: alpha log pi(a|s) - mean_k Q_k(s, a) (or min_k: --actor-q), a ~ pi(s); critics detached."""
        new_actions, log_prob = self.actor.sample(obs[None], noise)
        q_all = self.critic(obs, new_actions[0], detach=True)
        q_pi = q_all.min(0).values if self.args.actor_q == "min" else q_all.mean(0)
        return (alpha * log_prob[0] - q_pi).mean(), log_prob[0].detach()

    def update(self, batch_size: int, in_episode: bool = False) -> None:
        """One critic update (Alg. 1 l.13-19), then the delayed actor, temperature and target steps (l.20-22); the
        random draws are made here, so that each step is a function of its inputs (`in_episode`: during (e))."""
        args = self.args
        obs, actions, rewards, next_obs, terminated, idx = self.buffer.sample(batch_size)  # Alg. 1 l.13
        next_noise = action_noise(1, batch_size, self.act_dim, args.noise_per, obs.device)
        redq = torch.randperm(args.num_q, device=obs.device)[: args.redq_subset] if args.backup == "redq" else None
        stats = self.critic_step(obs, actions, rewards, next_obs, terminated, idx, next_noise, redq)
        actor_steps, target_due = update_schedule(self.num_updates, in_episode, args)
        for _ in range(actor_steps):  # Alg. 1 l.20-21
            noise = action_noise(1, batch_size, self.act_dim, args.noise_per, obs.device)
            stats.update(self.actor_and_alpha_step(obs, noise))
        if target_due:  # Alg. 1 l.22
            with torch.no_grad():
                torch._foreach_lerp_(self.targets, self.online, args.tau)
        self.num_updates += 1
        for key, value in stats.items():  # kept on the device: no host sync (and no op) until logging
            self.stats.setdefault(key, []).append(value)

    def critic_step(self, obs, actions, rewards, next_obs, terminated, idx, next_noise, redq) -> dict:
        """Alg. 1 l.14-19: the TV target of the batch, one critic step on it."""
        args = self.args
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():  # Alg. 1 l.14-16
            q_next, next_log_prob = self.target_values(next_obs, next_noise)
            sigma = ensemble_spread(q_next, args.spread)
            history_std = self.buffer.push_sigma(idx, sigma)
            value_next, penalty = BACKUPS[args.backup](q_next, sigma, history_std, args, redq)
            target = bellman_target(rewards, terminated, args.gamma, value_next, next_log_prob, alpha)
        critic_loss, q_mean = self.critic_loss(obs, actions, target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if args.max_grad_norm:
            nn.utils.clip_grad_norm_(self.critic.parameters(), args.max_grad_norm, foreach=True)
        self.critic_optimizer.step()
        return {
            "losses/qf_loss": critic_loss.detach(),
            "losses/qf_values": q_mean,
            "q/sigma_mean": sigma.mean(),
            "q/penalty_mean": penalty.mean(),
            "q/truncation_fraction": (history_std > args.truncation_threshold).float().mean(),
            "q/sigma_history_std": history_std.mean(),
        }

    def actor_and_alpha_step(self, obs, noise) -> dict:
        """Alg. 1 l.21: an actor and a temperature step (towards -|A|) in one backward pass: no shared parameter."""
        args = self.args
        actor_loss, log_prob = self.actor_loss(obs, self.log_alpha.detach().exp(), noise)
        stats, loss = {"losses/actor_loss": actor_loss.detach()}, actor_loss
        if args.autotune:
            alpha_loss = self.log_alpha.exp() * (-log_prob - self.target_entropy).mean()
            stats["losses/alpha_loss"], loss = alpha_loss.detach(), loss + alpha_loss
        self.actor_optimizer.zero_grad(set_to_none=True)
        self.alpha_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if args.max_grad_norm:
            nn.utils.clip_grad_norm_(self.actor.parameters(), args.max_grad_norm, foreach=True)
        self.actor_optimizer.step()
        if args.autotune:
            self.alpha_optimizer.step()
        return stats


# ---------------------------------------------------------------- population and distillation mutation
class PerMemberAdam:
    """Adam with per-member state (dim 0 of the stacked parameters), as the authors' one per member; copies reset."""

    def __init__(self, params, lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.steps = torch.zeros(self.params[0].shape[0], device=self.params[0].device)

    def reset(self, members) -> None:
        for m, v in zip(self.m, self.v):
            m[members] = 0.0
            v[members] = 0.0
        self.steps[members] = 0.0

    @torch.no_grad()
    def step(self, members: torch.Tensor) -> None:
        beta1, beta2 = self.betas
        self.steps[members] += 1
        t = self.steps[members]
        for p, m, v in zip(self.params, self.m, self.v):
            shape = (-1,) + (1,) * (p.dim() - 1)
            g = p.grad[members]
            m[members] = beta1 * m[members] + (1 - beta1) * g
            v[members] = beta2 * v[members] + (1 - beta2) * g * g
            m_hat = m[members] / (1 - beta1**t).view(shape)
            v_hat = v[members] / (1 - beta2**t).view(shape)
            p[members] -= self.lr * m_hat / (v_hat.sqrt() + self.eps)


def select_next_generation(fitness: np.ndarray, num_elites: int, tournament_size: int, rng: np.random.Generator):
    """Alg. 1 l.24-25, ERL's selection: the best `num_elites` are kept, M - e tournaments pick the survivors, the
    others are replaced. Returns (elites, survivors, replaced), lists of member indices, elites best first."""
    rank = np.argsort(-np.asarray(fitness), kind="stable")
    elites = [int(i) for i in rank[:num_elites]]
    winners = {int(rank[rng.integers(len(rank), size=tournament_size).min()]) for _ in range(len(rank) - num_elites)}
    survivors = [int(i) for i in rank[num_elites:] if i in winners]
    replaced = [int(i) for i in rank[num_elites:] if i not in winners]
    return elites, survivors, replaced


def refill_population(population: Actor, rl_actor: Actor, elites, replaced, optimizer: PerMemberAdam) -> list:
    """The authors' RL-to-EA injection: the replaced become copies of the elites, then of the RL actor (sources)."""
    sources = []
    for j, member in enumerate(replaced):
        if j < len(elites):
            copy_member(population, member, population, elites[j])
            sources.append("elite")
        else:
            copy_member(population, member, rl_actor, 0)
            sources.append("rl")
    if replaced:
        optimizer.reset(replaced)
    return sources


def distill(
    population: Actor,
    students,
    teacher_is_elite,
    elite: int,
    rl_actor: Actor,
    buffer: ReplayBuffer,
    optimizer: PerMemberAdam,
    args: Args,
):
    """Distillation (paper, "Distillation Mutation"): --distill-steps Adam steps of every student on 0.5 *
    mean((a_student - a_teacher)^2) over --distill-batch-size replay states, then one more batch whose gradient g is
    not applied but left in each weight's .grad, where `mutate` reads it to steer the mutation.
    Independent noise for teacher and student (authors' code) gives a copy of its own teacher a gradient too. One
    pass for all students (disjoint weight slices); returns each student's loss on the first and on the last batch."""
    steps, batch_size, noise_sharing = args.distill_steps, args.distill_batch_size, args.distill_noise
    students_t = torch.as_tensor(students, device=buffer.device)
    elite_mask = torch.as_tensor(teacher_is_elite, device=buffer.device).view(-1, 1, 1)
    n, obs_dim = len(students), buffer.obs.shape[1]
    losses = []
    for step in range(steps + 1):
        states = buffer.sample(n * batch_size)[0].view(n, batch_size, obs_dim)
        act_dim = rl_actor.action_scale.shape[0]
        teacher_noise = action_noise(n, batch_size, act_dim, args.noise_per, buffer.device)
        student_noise = (
            teacher_noise if noise_sharing == "shared" else action_noise(n, batch_size, act_dim, args.noise_per, buffer.device)
        )
        with torch.no_grad():
            flat_states, flat_noise = states.view(1, -1, obs_dim), teacher_noise.view(1, n * batch_size, -1)
            rl_actions = rl_actor.sample(flat_states, flat_noise)[0].view_as(teacher_noise)
            elite_actions = population.sample(flat_states, flat_noise, members=[elite])[0].view_as(teacher_noise)
            teacher_actions = torch.where(elite_mask, elite_actions, rl_actions)
        student_actions = population.sample(states, student_noise, members=students_t)[0]
        loss = 0.5 * (student_actions - teacher_actions).pow(2).mean((1, 2))
        population.zero_grad(set_to_none=False)
        loss.sum().backward()
        if step < steps:
            optimizer.step(students_t)
        losses.append(loss.detach())
    # g, the last batch's gradient, stays in .grad unapplied: mutate's `w.grad` (paper: "the gradient g of the last
    # distillation is not used to update the weights, but to guide mutation")
    return losses[0], losses[-1]


def distill_delta(w, g, scale):
    """The paper's text: W += sign(g) |eps|, eps ~ N(0, (scale |g|)^2), g the distillation's gradient."""
    eps = torch.randn_like(g) * scale * g.abs()
    return torch.sign(g) * eps.abs()


def distill_authors_delta(w, g, scale):
    """The authors' code: W += g + |eps|, eps ~ N(0, (scale |g|)^2)."""
    eps = torch.randn_like(g) * scale * g.abs()
    return g + eps.abs()


def gaussian_delta(w, g, scale):
    """Fig. 7(a)'s baseline: W += eps, eps ~ N(0, (scale |W|)^2); no distillation."""
    return torch.randn_like(w) * scale * w.abs()


class Mutation(NamedTuple):
    delta: Optional[Callable]  # (students' weights, their gradients or None, scale) -> the change; None: no change
    distills: bool  # distillation runs first, and leaves its gradient g in .grad
    log_std_only: bool = False  # the log-std head's weight only (else every weight matrix)

    @property
    def about(self) -> str:  # --help's line for this entry
        return self.delta.__doc__ if self.delta else "distillation only, no change after it"


# --mutation: how the students (all but the elites) change after distillation; a new operator: a delta, an entry.
MUTATIONS = {
    "distill": Mutation(distill_delta, distills=True),
    "distill-authors": Mutation(distill_authors_delta, distills=True, log_std_only=True),
    "gaussian": Mutation(gaussian_delta, distills=False),
    "none": Mutation(None, distills=True),  # distillation only
}


@torch.no_grad()
def mutate(population: Actor, students, mutation: str, scale: float) -> torch.Tensor:
    """Mutation of the students (never the elite) by MUTATIONS[mutation]; returns the L2 size of each one's change."""
    operator = MUTATIONS[mutation]
    students = torch.as_tensor(students, device=population.fc1.weight.device)
    size = torch.zeros(len(students), device=students.device)
    if operator.delta is None:
        return size
    weights = [population.log_std_head.weight] if operator.log_std_only else population.weight_matrices()
    for w in weights:
        g = w.grad[students] if operator.distills else None  # distill's g: its last batch's gradient, left in .grad
        delta = operator.delta(w[students], g, scale)
        w[students] += delta
        size += delta.pow(2).sum((1, 2))
    return size.sqrt()


# ---------------------------------------------------------------- rollouts and evaluation
def play_episodes(envs, policy, episodes_per_env=1, frame_budget=None, buffer=None, on_step=None):
    """Step all `envs` side by side (one batched `policy(obs [n_envs, obs_dim])`) until each played `episodes_per_env`
    episodes or `frame_budget` frames are spent, into `buffer` (Alg. 1 l.7-11; time-limit ends not terminal) and
    `on_step`. Returns each env's returns (partial if the budget cut its first), the frames, each env's buffer rows."""
    n = len(envs)
    rows = [[] for _ in range(n)]
    obs = np.stack([env.reset()[0] for env in envs]).astype(np.float32)
    todo = np.full(n, episodes_per_env)
    running, returns, frames = np.zeros(n), [[] for _ in range(n)], 0
    while True:
        active = np.flatnonzero(todo > 0)
        if frame_budget is not None:
            active = active[: max(frame_budget - frames, 0)]
        if active.size == 0:
            break
        actions = policy(obs)
        next_obs, rewards = obs.copy(), np.zeros(n)
        terminated, done = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        for i in active:
            next_obs[i], rewards[i], terminated[i], truncated, _ = envs[i].step(actions[i])
            done[i] = terminated[i] or truncated
        frames += active.size
        running[active] += rewards[active]
        if buffer is not None:
            added = buffer.add(obs[active], next_obs[active], actions[active], rewards[active], terminated[active])
            for i, row in zip(active, added):
                rows[i].append(row)
        if on_step is not None:
            on_step(active, obs[active], next_obs[active], actions[active], rewards[active], terminated[active])
        for i in active[done[active]]:
            returns[i].append(running[i])
            running[i], todo[i] = 0.0, todo[i] - 1
            if todo[i] > 0:
                next_obs[i] = envs[i].reset()[0]
        obs = next_obs
    for i in range(n):
        if not returns[i]:
            returns[i].append(running[i])
    return returns, frames, rows


def actor_policy(
    actor: Actor,
    device,
    deterministic: bool,
    members=None,
    one_member_per_env: bool = False,
    generator: Optional[torch.Generator] = None,
):
    """An Actor as a `play_episodes` policy: env i played by member i, or all by one (noise from `generator`)."""

    @torch.no_grad()
    def policy(obs):
        obs = torch.as_tensor(obs, device=device)
        obs = obs[:, None] if one_member_per_env else obs[None]
        if deterministic:
            chosen = actor.deterministic_action(obs, members)
        else:
            noise = None  # the global generator's
            if generator is not None:
                noise = torch.randn(*obs.shape[:-1], actor.action_scale.shape[0], generator=generator, device=device)
            chosen = actor.sample(obs, noise, members)[0]
        return (chosen[:, 0] if one_member_per_env else chosen[0]).cpu().numpy()

    return policy


def evaluate(actor: Actor, envs, device, members=None) -> float:
    """Mean return of deterministic episodes, one per evaluation env, played side by side."""
    returns, _, _ = play_episodes(envs, actor_policy(actor, device, deterministic=True, members=members))
    return float(np.mean([r[0] for r in returns]))


# ---------------------------------------------------------------- one generation of the population
@dataclass
class Generation:
    """What one generation did, for logging and for the tests of its wiring."""

    frames: int
    returns: list
    fitness: np.ndarray
    q_fitness: bool
    elites: list
    survivors: list
    replaced: list
    sources: list
    students: list
    teacher_is_elite: np.ndarray
    distill_loss_first: Optional[torch.Tensor]
    distill_loss_last: Optional[torch.Tensor]
    mutation_size: torch.Tensor


def run_generation(
    args: Args, population: Actor, sac: EnsembleSAC, distill_optimizer: PerMemberAdam, pop_envs, rng, frame_budget: int
) -> Generation:
    """Steps (a)-(d) of one generation; the caller counts its frames and pays them in SAC updates (step (f))."""
    buffer, device = sac.buffer, sac.buffer.device  # the replay buffer the population shares with SAC (Alg. 1 l.5)
    # (a) every member plays its episodes with sampled actions; their frames go into the shared buffer (l.7-11)
    member_policy = actor_policy(population, device, deterministic=False, one_member_per_env=True)
    returns, frames, rows = play_episodes(pop_envs, member_policy, args.episodes_per_member, frame_budget, buffer)
    # (b) fitness: mean return, plus (with probability q_fitness_prob) the mean ensemble Q of the member's (s, a),
    # the paper's "both evaluation methods simultaneously" (Alg. 1 l.23)
    fitness = np.array([np.mean(r) for r in returns])
    q_fitness = bool(rng.random() < args.q_fitness_prob)
    if q_fitness:
        with torch.no_grad():
            for member, member_rows in enumerate(rows):
                if member_rows:
                    idx = torch.stack(member_rows)
                    fitness[member] += float(sac.critic(buffer.obs[idx], buffer.actions[idx]).mean())
    # (c) rank, keep the elites, tournament selection, refill with copies of elite and RL actor (l.24-25)
    elites, survivors, replaced = select_next_generation(fitness, args.num_elites, args.tournament_size, rng)
    sources = refill_population(population, sac.actor, elites, replaced, distill_optimizer)
    # (d) distillation mutation of every member except the elites (l.26): teacher = elite w.p. teacher_elite_prob
    students = survivors + replaced
    teacher_is_elite = rng.random(len(students)) < args.teacher_elite_prob
    first_loss = last_loss = None
    if MUTATIONS[args.mutation].distills:
        first_loss, last_loss = distill(
            population,
            students,
            teacher_is_elite,
            elites[0],
            sac.actor,
            buffer,
            distill_optimizer,
            args,
        )
    mutation_size = mutate(population, students, args.mutation, args.mutation_scale)
    return Generation(
        frames,
        returns,
        fitness,
        q_fitness,
        elites,
        survivors,
        replaced,
        sources,
        students,
        teacher_is_elite,
        first_loss,
        last_loss,
        mutation_size,
    )


# ---------------------------------------------------------------- the training loop (Alg. 1)
@dataclass
class LoopState:
    """What the loop carries from one generation to the next; a checkpoint saves and restores it whole."""

    frames: int = 0  # environment frames of every actor, the budget's unit (evaluation excluded)
    rl_frames: int = 0
    population_frames: int = 0
    generation: int = 0
    elite: Optional[int] = None  # the index of the last generation's elite in the population
    owed_updates: int = 0  # step (f): the updates the last generation's population frames still pay for
    owed_batch: int = 0
    next_eval: float = math.inf  # frame marks of the schedules (inf: never)
    next_bias: float = math.inf
    next_print: float = math.inf
    next_checkpoint: float = math.inf
    checkpoint_frame: Optional[int] = None
    eval_history: list = field(default_factory=list)
    last_eval: float = math.nan


def pay_owed_updates(sac: EnsembleSAC, state: LoopState, stop: StopRequest) -> None:
    """Step (f): as many SAC updates as the population played frames, with the dynamic batch size (Alg. 1 l.12-22)."""
    while state.owed_updates and stop.signum is None:
        sac.update(state.owed_batch)
        state.owed_updates -= 1


def main(args: Args) -> dict:
    args, run = start_run(args)  # argument checks, --resume, the run folder, seeds, threads (below the ruler)
    if run is None:
        return evaluate_checkpoint(args)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    rng = np.random.default_rng(args.seed)  # the EA's and the random phase's draws
    env = make_env(args.env_id, args.seed)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    low, high = env.action_space.low, env.action_space.high
    check_memory(*memory_needed(args, obs_dim, act_dim), device)  # a size that cannot fit: one line, here
    pop_envs = [make_env(args.env_id, args.seed + 1 + i) for i in range(args.pop_size)]
    eval_envs = [
        make_env(args.env_id, args.seed + 10_000 + j, run.video_dir if j == 0 else None) for j in range(args.eval_episodes)
    ]

    buffer = ReplayBuffer(args.buffer_size, obs_dim, act_dim, args.sigma_history_len, device)  # Alg. 1 l.5
    sac = EnsembleSAC(obs_dim, act_dim, low, high, args, buffer, device)  # Alg. 1 l.1-3
    population, distill_optimizer = None, None
    if args.pop_size:  # Alg. 1 l.4
        population = new_actor(args.pop_size, obs_dim, act_dim, low, high, args).to(device)
        distill_optimizer = PerMemberAdam(population.parameters(), args.distill_lr)
    rl_policy = actor_policy(sac.actor, device, deterministic=False)
    state = LoopState(
        next_eval=args.eval_freq or math.inf,
        next_bias=args.bias_eval_freq or math.inf,
        next_print=args.print_freq or math.inf,
        next_checkpoint=args.checkpoint_freq or math.inf,
    )
    # checkpoints, signals and the NaN guard, logs, the evaluation schedules (below the ruler): built, not restored
    machinery = RunMachinery(args, run, state, sac, population, distill_optimizer, rng, env, pop_envs, eval_envs)
    if run.ckpt is not None:  # --resume: learner, buffer, population, optimiser, RNGs and loop state come back here
        machinery.checkpoints.restore(run.ckpt)
        pay_owed_updates(sac, state, machinery.stop)  # the step (f) a signal interrupted, finished before the next (a)
    machinery.logs.open()  # provenance, TensorBoard, wandb
    machinery.generation_boundary()  # log, checkpoint when due
    while state.frames < args.total_timesteps and machinery.stop.signum is None:
        # ---- (a)-(d) one generation of the population, once the random phase is over
        gen = None
        if population is not None and state.frames >= args.learning_starts:
            gen = run_generation(args, population, sac, distill_optimizer, pop_envs, rng, args.total_timesteps - state.frames)
            state.elite = gen.elites[0]
            state.generation += 1
            state.frames += gen.frames
            state.population_frames += gen.frames
            machinery.log_generation(gen)
            machinery.evaluate_and_report()

        # ---- (e) the RL actor plays one episode, one SAC update (batch `batch_size`) per frame (Alg. 1 l.7-22)
        obs = env.reset()[0].astype(np.float32)
        episode_return, episode_length, done = 0.0, 0, False
        while not done and state.frames < args.total_timesteps and machinery.stop.signum is None:
            if state.frames < args.learning_starts:  # uniform random actions before learning starts
                action = rng.uniform(low, high, size=(1, act_dim)).astype(np.float32)[0]
            else:
                action = machinery.guard.finite(rl_policy(obs[None])[0])
            next_obs, reward, terminated, truncated, _ = env.step(action)
            next_obs = next_obs.astype(np.float32)
            buffer.add(obs[None], next_obs[None], action[None], [reward], [terminated])  # truncated is not terminal
            state.frames += 1
            state.rl_frames += 1
            episode_return += float(reward)
            episode_length += 1
            machinery.evaluate_and_report()
            if state.frames >= args.learning_starts:
                sac.update(args.batch_size, in_episode=True)
            obs, done = next_obs, terminated or truncated
        if episode_length and done:
            machinery.logs.episode(episode_return, episode_length)

        # ---- (f) the updates that pay for the population's frames, with the dynamic batch size
        state.owed_updates = gen.frames if gen else 0
        state.owed_batch = (
            dynamic_batch_size(buffer.size, buffer.capacity, args.batch_size) if args.dynamic_batch else args.batch_size
        )
        pay_owed_updates(sac, state, machinery.stop)
        machinery.generation_boundary()  # between generations, no episode half played
    if machinery.stop.signum is not None:  # SIGINT/SIGTERM: checkpoint, then exit with 128 + the signal
        machinery.exit_on_signal()
    return machinery.finish()


# ---------------------------------------------------------------- run machinery


class Range(NamedTuple):
    """A numeric flag's legal range, written beside the flag in Args and checked at start; NaN lies in none."""

    least: float
    greatest: float = math.inf
    least_excluded: bool = False


def table_help(what: str, table: dict) -> str:
    """--help of a flag whose choices are a table's entries (BACKUPS, MUTATIONS): each name with its entry's own
    docstring, so a new entry is listed where it is added."""
    about = lambda entry: " ".join((getattr(entry, "about", None) or entry.__doc__ or "").split())
    return f"{what}. " + " ".join(f"{name}: {about(entry)}" for name, entry in table.items())


def flag_ranges() -> dict:
    """Every numeric flag's legal range, read from its Range in Args; a numeric flag without one ends the run."""
    ranges = {}
    for name, hint in typing.get_type_hints(Args, include_extras=True).items():
        kind = typing.get_args(hint)[0] if typing.get_origin(hint) is Annotated else hint
        if kind not in (int, float):  # bool is not numeric here
            continue
        given = [meta for meta in getattr(hint, "__metadata__", ()) if isinstance(meta, Range)]
        if not given:
            fail(
                f"--{name.replace('_', '-')} has no legal range: write it beside the flag in Args, e.g. "
                f"`{name}: Annotated[{kind.__name__}, Range(0)] = ...`"
            )
        ranges[name] = given[0]
    return ranges


def legal_range(name: str, allowed: Range) -> str:
    least, greatest, least_excluded = allowed
    if greatest == math.inf and least_excluded:
        return f"a finite number > {least}"
    if greatest == math.inf:
        return f"at least {least}" if isinstance(least, int) else f"a finite number >= {least}"
    kind = "a probability " if name.endswith("_prob") else ""
    return f"{kind}in {'(' if least_excluded else '['}{least}, {greatest}]"


def validate_args(args: Args) -> None:
    """Impossible settings end the run with one line that says what to do."""
    if args.track:
        try:
            import wandb  # noqa: F401
        except ImportError:
            fail("--track needs wandb: pip install wandb (or drop --track)")
    for name, allowed in flag_ranges().items():
        least, greatest, least_excluded = allowed
        value = getattr(args, name)
        if not (math.isfinite(value) and (value > least if least_excluded else value >= least) and value <= greatest):
            fail(f"--{name.replace('_', '-')} is {value}; it must be {legal_range(name, allowed)}")
    if args.actor_q == "min" and args.num_q < 2:
        fail("--actor-q min needs an ensemble: use --num-q 2 or more")
    if args.num_q < 2 and args.backup != "mean":
        fail(f"--backup {args.backup} needs an ensemble: use --num-q 2 or more (or --backup mean with one critic)")
    if args.backup == "redq" and args.redq_subset > args.num_q:
        fail(f"--backup redq draws --redq-subset {args.redq_subset} of --num-q {args.num_q} critics: raise --num-q")
    if 0 < args.pop_size <= args.num_elites:
        fail(
            f"--pop-size {args.pop_size} with --num-elites {args.num_elites} leaves no student for --mutation "
            f"{args.mutation}: use --pop-size {args.num_elites + 1} or more, or --pop-size 0 for plain SAC"
        )


ENV_BYTES = 1_200_000  # one gymnasium MuJoCo env in host memory (Ant-v4 measured at 1.15 MB resident)


def memory_needed(args: Args, obs_dim: int, act_dim: int) -> tuple:
    """A lower bound on the run's largest allocations, before any is made: (bytes on the learner's device, bytes in
    host memory), each dict keyed by the flags that set the size. float32 tensors; activations at one float a unit
    (the pixel script's update at batch 512 measured 1.4: peak RSS against batch 32)."""
    k, hidden, layers = args.num_q, args.critic_hidden, args.critic_layers
    critic = k * ((obs_dim + act_dim) * hidden + (layers - 1) * hidden * hidden + (3 * layers + 1) * hidden + 1)
    actor = obs_dim * args.actor_hidden + args.actor_hidden**2 + 2 * args.actor_hidden * (act_dim + 1)
    transition = 4 * (2 * obs_dim + act_dim + 2 + args.sigma_history_len) + 8  # its sigma ring and count included
    critics = 5 * 4 * critic  # weights, targets, gradients and Adam's two moments
    actors = 4 * actor * (5 + 4 * args.pop_size)  # the RL actor's 4 copies, its target's 1, each member's 4
    update = 4 * args.batch_size * (k * hidden * layers + 2 * args.actor_hidden)
    distillation = 4 * args.distill_batch_size * args.pop_size * args.actor_hidden
    on_device = {
        "--buffer-size, --sigma-history-len (the replay buffer)": args.buffer_size * transition,
        "--num-q, --critic-hidden, --critic-layers (the critics)": critics,
        "--actor-hidden, --pop-size (the actors)": actors,
        "--batch-size, --num-q, --critic-hidden, --critic-layers (one update's activations)": update,
        "--distill-batch-size, --pop-size, --actor-hidden (one distillation step)": distillation,
        "--tournament-size (one tournament's draws)": 8 * args.tournament_size,
    }
    in_host = {"--pop-size, --eval-episodes (the environments)": ENV_BYTES * (2 + args.pop_size + args.eval_episodes)}
    return on_device, in_host


def available_memory(device) -> Optional[int]:
    """Bytes free for new allocations: the GPU's for a CUDA device, else the machine's (MemAvailable); None if unknown."""
    if torch.device(device).type == "cuda":
        return torch.cuda.mem_get_info(device)[0]
    try:
        with open("/proc/meminfo") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration):
        return None  # not Linux: nothing to compare with


def check_memory(on_device: dict, in_host: dict, device) -> None:
    """A run whose buffer, networks or environments cannot fit ends here in one line, before anything is built (SB3
    warns for its replay buffer alone); the check is a lower bound, so a run it lets through may still be too big."""
    device = torch.device(device)
    pools = [(on_device, device), (in_host, torch.device("cpu"))]
    if device.type == "cpu":
        pools = [({**on_device, **in_host}, device)]
    for needed, where in pools:
        total = sum(needed.values())
        available = available_memory(where)
        if available is not None and total > available:
            flags, largest = max(needed.items(), key=lambda item: item[1])
            fail(
                f"this run needs at least {total / 2**30:,.1f} GiB of {where.type} memory and {available / 2**30:,.1f} GiB "
                f"is available; most of it is {flags}: {largest / 2**30:,.1f} GiB, lower it"
            )


def fail(message: str) -> None:
    sys.exit(f"{os.path.basename(sys.argv[0]) or 'erltd'}: error: {message}")


def compiled(step):
    """--compile: a learner's step through torch.compile. One graph serves every batch size (dynamic=True: the
    dynamic batch grows with the buffer); on CUDA it is replayed as CUDA graphs (one recorded per batch size), whose
    outputs are copied out before the next replay overwrites them."""
    cuda = step.__self__.buffer.device.type == "cuda"
    graph = torch.compile(step, mode="reduce-overhead" if cuda else None, dynamic=True)

    def run(*inputs) -> dict:
        torch.compiler.cudagraph_mark_step_begin()
        return {key: value.clone() for key, value in graph(*inputs).items()}

    return run


def make_env(env_id: str, seed: int, video_dir: Optional[str] = None) -> gym.Env:
    try:
        env = gym.make(env_id, render_mode="rgb_array" if video_dir else None)
    except gym.error.Error as error:
        fail(f"cannot make --env-id {env_id} ({error}); try e.g. Hopper-v4, Walker2d-v5, HalfCheetah-v4, Ant-v4")
    except ImportError as error:
        fail(f"--env-id {env_id} needs a missing package ({error}); pip install -r requirements.txt")
    if not isinstance(env.action_space, gym.spaces.Box):
        fail(
            f"--env-id {env_id} has a {type(env.action_space).__name__} action space; ERL-TD on SAC needs "
            f"continuous (Box) actions"
        )
    if not isinstance(env.observation_space, gym.spaces.Box) or len(env.observation_space.shape) != 1:
        fail(f"--env-id {env_id} does not give flat vector observations; this script is for state inputs")
    env.reset(seed=seed)
    env.action_space.seed(seed)
    if video_dir:
        try:
            env = gym.wrappers.RecordVideo(
                env, video_dir, episode_trigger=lambda episode: True, name_prefix="eval", disable_logger=True
            )
        except gym.error.DependencyNotInstalled as error:
            fail(f"--capture-video needs moviepy ({error}); pip install moviepy")
    return env


# ---- checkpoints: models, training state, resume
SCRIPT = os.path.basename(__file__)  # the running file's own name: a copy saved as my_variant.py checkpoints as itself
# the flags a --resume may change: the budget, the threads, and how the run is watched and kept
RESUME_SAFE_FLAGS = tuple(
    "total_timesteps threads print_freq checkpoint_freq save_model track wandb_project_name wandb_entity".split()
)


def read_checkpoint(path: str, flag: str) -> dict:
    """torch.load with weights_only=True (a pickle that would run code is refused); every failure is one line."""
    if not os.path.isfile(path):
        fail(f"{flag} {path}: no such file (--save-model writes erltd.pt, --checkpoint-freq checkpoint.pt)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # truncated, corrupt, another kind of file, or Python objects that would run code
        fail(
            f"{flag} {path} is not a readable checkpoint ({type(error).__name__}): truncated, corrupt, another kind "
            f"of file, or a pickle that would run code when loaded (refused)"
        )
    script = ckpt.get("script") if isinstance(ckpt, dict) else None
    if script != SCRIPT and isinstance(script, str):
        fail(f"{flag} {path} is a checkpoint of {script}: use that script")
    if script != SCRIPT:
        fail(f"{flag} {path} is not a checkpoint of {SCRIPT}")
    return ckpt


def write_checkpoint(path: str, state: dict) -> None:
    """Atomic: write a temporary file beside `path`, flush it to disk, then rename it over `path`. A kill during the
    write leaves the previous checkpoint as it was."""
    tmp = f"{path}.tmp"
    with open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def model_state(sac: EnsembleSAC, population: Optional[Actor], elite, obs_dim, act_dim, args: Args) -> dict:
    """What --save-model writes and --evaluate-checkpoint reads; the training checkpoint holds it too."""
    return {
        "script": SCRIPT,
        "args": asdict(args),
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "elite_index": elite,
        "action_low": sac.actor.action_bias - sac.actor.action_scale,
        "action_high": sac.actor.action_bias + sac.actor.action_scale,
        "rl_actor": sac.actor.state_dict(),
        "critic": sac.critic.state_dict(),
        "population": None if population is None else population.state_dict(),
    }


FILLED_ROWS = {"capacity": "size"}  # a buffer's preallocated rows: the field that counts the filled ones


def training_state(obj, owned: set, path: str) -> dict:
    """Every piece of training state that `obj`'s attributes hold, found by type, so that a field added to the
    learner, the buffer or the population is saved without an edit here: modules and optimisers (their state_dict),
    tensors (a buffer's preallocated rows up to their filled count, FILLED_ROWS), numbers, strings, devices and
    containers of them (the random generators are saved apart: random_states). Left out: code (methods, functions),
    the run's Args, references to tensors that a saved module owns (`owned`) and to the other saved objects. Anything
    else is a one-line error at the first checkpoint: a field that cannot be restored must not be lost silently."""
    if isinstance(obj, nn.Module):
        return {"state_dict": obj.state_dict()}
    filled = {getattr(obj, total): getattr(obj, count) for total, count in FILLED_ROWS.items() if hasattr(obj, total)}

    def encode(value, where):
        if isinstance(value, (nn.Module, torch.optim.Optimizer)):
            return {"state_dict": value.state_dict()}
        if isinstance(value, torch.Tensor):
            rows = filled.get(value.shape[0], len(value)) if value.dim() else None
            return value.detach() if rows is None or rows == len(value) else value[:rows].clone()
        if value is None or isinstance(value, (bool, int, float, str, torch.device)):
            return value
        if isinstance(value, (list, tuple)):
            return type(value)(encode(v, f"{where}[{i}]") for i, v in enumerate(value))
        if isinstance(value, dict):
            return {k: encode(v, f"{where}[{k!r}]") for k, v in value.items()}
        fail(
            f"checkpoint: {where} is a {type(value).__name__}, which a checkpoint cannot save; keep it out of the "
            f"training state (a method or a module field) or make it a tensor, a number or a module"
        )

    state = {}
    for name, value in vars(obj).items():
        if (
            callable(value)
            and not isinstance(value, (nn.Module, torch.optim.Optimizer))
            or isinstance(value, Args)
            or id(value) in owned
            or (isinstance(value, (list, tuple)) and value and all(id(v) in owned for v in value))
        ):
            continue  # code, the run's arguments, or a reference to state saved elsewhere
        state[name] = encode(value, f"{path}.{name}")
    return state


def set_training_state(obj, state: dict) -> None:
    """Puts a training_state back: modules and optimisers load their state_dict, tensors are written in place (the
    optimisers hold them), the buffer's filled rows first; everything else is set as saved."""
    if isinstance(obj, nn.Module):
        obj.load_state_dict(state["state_dict"])
        return

    def decode(current, saved):
        if isinstance(current, (nn.Module, torch.optim.Optimizer)):
            current.load_state_dict(saved["state_dict"])
        elif isinstance(current, torch.Tensor) and current.dim() and saved.shape[1:] == current.shape[1:]:
            with torch.no_grad():
                current[: len(saved)] = saved.to(current.device)
        elif isinstance(current, torch.Tensor) and saved.shape == current.shape:
            with torch.no_grad():
                current.copy_(saved)
        elif isinstance(current, list) and len(current) == len(saved) and all(isinstance(c, torch.Tensor) for c in current):
            for c, s in zip(current, saved):
                decode(c, s)
        else:
            return saved
        return current

    for name, saved in state.items():
        setattr(obj, name, decode(getattr(obj, name, None), saved))


def owned_by_saved(objects) -> set:
    """ids of the saved objects and of every tensor their modules hold: references to them are not saved twice."""
    owned = {id(o) for o in objects}
    for o in objects:
        for module in [o] if isinstance(o, nn.Module) else [v for v in vars(o).values() if isinstance(v, nn.Module)]:
            owned |= {id(t) for t in (*module.parameters(), *module.buffers())}
    return owned


def random_states(rng: np.random.Generator, bias_generator: torch.Generator, envs) -> dict:
    """Every random state a run draws from: python, numpy (global and the EA's Generator), torch CPU and CUDA, the
    Q-bias generator, and each environment's np_random and action space."""
    legacy = np.random.get_state()
    return {
        "python": random.getstate(),
        "numpy": (legacy[0], legacy[1].tolist(), *legacy[2:]),
        "rng": rng.bit_generator.state,
        "torch": torch.get_rng_state(),
        "bias": bias_generator.get_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "envs": [
            (env.unwrapped.np_random.bit_generator.state, env.action_space.np_random.bit_generator.state) for env in envs
        ],
    }


def set_random_states(states: dict, rng: np.random.Generator, bias_generator: torch.Generator, envs) -> None:
    random.setstate(states["python"])
    np.random.set_state((states["numpy"][0], np.array(states["numpy"][1], dtype=np.uint32), *states["numpy"][2:]))
    rng.bit_generator.state = states["rng"]
    torch.set_rng_state(states["torch"])
    bias_generator.set_state(states["bias"])
    if states["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])
    for env, (env_state, space_state) in zip(envs, states["envs"]):
        env.unwrapped.np_random.bit_generator.state = env_state
        env.action_space.np_random.bit_generator.state = space_state


def resumed_args(given: Args) -> tuple:
    """--resume: the checkpoint's arguments, except the flags of RESUME_SAFE_FLAGS given on the command line; any
    other flag given with a value that differs from the run's is an error. Returns (args, checkpoint, its path)."""
    path = os.path.join(given.resume, "checkpoint.pt") if os.path.isdir(given.resume) else given.resume
    ckpt = read_checkpoint(path, "--resume")
    if "loop" not in ckpt:
        fail(f"--resume {path} is a --save-model file (weights only); resume from a run's checkpoint.pt")
    defaults = asdict(Args())
    saved = {**defaults, **ckpt["args"]}
    for name, value in asdict(given).items():
        if name not in RESUME_SAFE_FLAGS + ("resume", "exp_name") and value != defaults[name] and value != saved[name]:
            fail(
                f"--resume: --{name.replace('_', '-')} {value} differs from the run's {saved[name]}; when resuming "
                f"only --{', --'.join(f.replace('_', '-') for f in RESUME_SAFE_FLAGS)} may change"
            )
    saved.update({name: getattr(given, name) for name in RESUME_SAFE_FLAGS if getattr(given, name) != defaults[name]})
    saved["resume"] = given.resume
    return Args(**saved), ckpt, path


class StopRequest:
    """SIGINT / SIGTERM set `signum`; the loop then finishes its current update, writes a checkpoint and exits with
    128 + signum (130 / 143). A second signal exits at once."""

    def __init__(self):
        import threading

        self.signum, self.previous = None, {}
        if threading.current_thread() is threading.main_thread():
            self.previous = {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}

    def __call__(self, signum, frame):
        if self.signum is not None:
            print(f"{signal.Signals(signum).name} again: exiting at once, no checkpoint", file=sys.stderr, flush=True)
            os._exit(128 + signum)
        self.signum = signum

    def restore(self) -> None:
        for s, handler in self.previous.items():
            signal.signal(s, handler)


def strict_json(value):
    """JSON has no NaN or infinity: they become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def load_checkpoint(path, device="cpu", flag="checkpoint"):
    """Load a --save-model (or training) checkpoint safely (weights_only=True); returns (rl_actor, elite_actor or
    None, critic, the run's arguments as a dict). `flag` names the file in the one-line errors."""
    ckpt = read_checkpoint(path, flag)
    args = ckpt["args"]
    flags = Args(**{name: value for name, value in args.items() if name in asdict(Args())})
    actor_spec = (ckpt["obs_dim"], ckpt["act_dim"], ckpt["action_low"], ckpt["action_high"], flags)
    rl_actor = new_actor(1, *actor_spec).to(device)
    rl_actor.load_state_dict(ckpt["rl_actor"])
    elite_actor = None
    if ckpt["population"] is not None and ckpt["elite_index"] is not None:
        population = new_actor(args["pop_size"], *actor_spec).to(device)
        population.load_state_dict(ckpt["population"])
        elite_actor = new_actor(1, *actor_spec).to(device)
        copy_member(elite_actor, 0, population, ckpt["elite_index"])
    critic = new_critic(ckpt["obs_dim"], ckpt["act_dim"], flags).to(device)
    critic.load_state_dict(ckpt["critic"])
    return rl_actor, elite_actor, critic, args


def evaluate_checkpoint(args: Args) -> dict:
    rl_actor, elite_actor, _, saved = load_checkpoint(args.evaluate_checkpoint, flag="--evaluate-checkpoint")
    envs = [make_env(saved["env_id"], args.seed + 10_000 + j) for j in range(args.eval_episodes)]  # its own env
    result = {"rl_return": evaluate(rl_actor, envs, "cpu")}
    if elite_actor is not None:
        result["elite_return"] = evaluate(elite_actor, envs, "cpu")
    print("evaluation " + json.dumps(strict_json(result)))
    return result


# ---- diagnostics: the critics' bias (paper Fig. 2 and 4), logging, the NaN guard
@torch.no_grad()
def q_bias(actor: Actor, critic: EnsembleCritic, env, gamma: float, device, generator=None):
    """Paper Fig. 2 and 4: mean_k Q_k(s, a) minus the discounted Monte-Carlo return of the current (stochastic)
    policy from each visited (s, a) of one episode. States closer to a time-limit cut than the horizon where
    gamma^h < 0.01 are left out, since their return is truncated (gamma = 1: every state of a cut episode; gamma = 0:
    none). The policy's noise comes from `generator`. Returns (bias, bias / |mean return|) or None."""
    visited = []
    on_step = lambda ids, obs, next_obs, actions, rewards, terminated: visited.append(
        (obs[0], actions[0], rewards[0], terminated[0])
    )
    play_episodes([env], actor_policy(actor, device, deterministic=False, generator=generator), on_step=on_step)
    rewards = np.array([v[2] for v in visited])
    returns, g = np.zeros(len(rewards)), 0.0
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        returns[t] = g
    if visited[-1][3] or gamma == 0.0:
        cut = 0
    else:
        cut = len(rewards) if gamma >= 1.0 else math.ceil(math.log(0.01) / math.log(gamma))
    horizon = len(rewards) - cut
    if horizon <= 0:
        return None
    obs = torch.as_tensor(np.stack([v[0] for v in visited[:horizon]]), device=device)
    actions = torch.as_tensor(np.stack([v[1] for v in visited[:horizon]]), dtype=torch.float32, device=device)
    q = critic(obs, actions).mean(0).cpu().numpy()
    bias = float(np.mean(q - returns[:horizon]))
    return bias, bias / max(abs(float(np.mean(returns[:horizon]))), 1e-6)


def take_update_stats(sac: EnsembleSAC) -> dict:
    """Means of the update statistics since the last call (logging's host syncs, one per statistic)."""
    out = {key: float(torch.stack(values).mean()) for key, values in sac.stats.items()}
    out["losses/alpha"] = float(sac.log_alpha.detach().exp())
    sac.stats = {}
    return out


def log_generation(writer: SummaryWriter, gen: Generation, generation: int, global_step: int) -> dict:
    scalars = {
        "ea/fitness_max": gen.fitness.max(),
        "ea/fitness_mean": gen.fitness.mean(),
        "ea/return_max": max(np.mean(r) for r in gen.returns),
        "ea/q_fitness": gen.q_fitness,
        "ea/mutation_size": gen.mutation_size.mean(),
        "ea/mutation_size_min": gen.mutation_size.min(),
        "ea/generation": generation,
    }
    if gen.distill_loss_last is not None:
        scalars["ea/distill_loss"] = gen.distill_loss_last.mean()
        scalars["ea/teacher_is_rl"] = np.mean(~gen.teacher_is_elite)
        scalars["ea/distill_loss_before"] = gen.distill_loss_first.mean()
    scalars = {key: float(value) for key, value in scalars.items()}
    for key, value in scalars.items():
        writer.add_scalar(key, value, global_step)
    return scalars


GUARDED_LOSSES = ("losses/qf_loss", "losses/actor_loss", "losses/alpha_loss", "losses/alpha", "ea/distill_loss")


def start_tracking(args: Args, run_name: str, run_dir: str):
    """--track, CleanRL's convention: a wandb run (resumed with the training run) that syncs the TensorBoard scalars;
    WANDB_MODE=offline keeps it on disk. Must start before the SummaryWriter. Returns the wandb run or None."""
    if not args.track:
        return None
    import re

    import wandb  # present: validate_args checked

    return wandb.init(
        project=args.wandb_project_name,
        entity=args.wandb_entity,
        sync_tensorboard=True,
        config=asdict(args),
        name=run_name,
        id=re.sub(r"[^A-Za-z0-9_-]", "-", run_name)[-128:],
        resume="allow",
        dir=run_dir,
        save_code=True,
    )


def finish_tracking(tracking, video_dir: Optional[str]) -> None:
    """Upload the evaluation videos (--capture-video) and close the wandb run. wandb's service closes the run's record
    file a moment later, and the process's exit waits for it (wandb's atexit hook): code that calls main() and reads
    the offline record at once calls wandb.teardown() first."""
    if tracking is None:
        return
    import glob

    import wandb

    for path in sorted(glob.glob(os.path.join(video_dir or "", "*.mp4"))) if video_dir else []:
        tracking.log({f"videos/{os.path.basename(path)[:-4]}": wandb.Video(path, format="mp4")})
    tracking.finish()


def unique_run_name(log_dir: str, base: str) -> str:
    """`base`, or `base-1`, `base-2`, ... : the first that no other run (of this or another process) has taken."""
    for k in range(10_000):
        name = base if k == 0 else f"{base}-{k}"
        try:
            os.makedirs(os.path.join(log_dir, name))
            return name
        except FileExistsError:
            continue
    fail(f"cannot find a free run name {base}-N under --log-dir {log_dir}")


def provenance(device) -> dict:
    """What made this run, so that it can be rerun with the same software: the project's commit and whether the
    checkout differed from it, this script's digest, the versions that decide the numbers, a digest of every
    installed package (`pip freeze`'s name==version lines, sorted), the CPU or GPU and the thread count."""
    import hashlib
    import platform
    import subprocess
    from importlib import metadata

    here = os.path.dirname(os.path.abspath(__file__))

    def git(*words):
        try:
            return subprocess.run(
                ["git", "-C", here, *words], capture_output=True, text=True, timeout=30, check=True
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None  # a copied script, outside a checkout

    commit = git("rev-parse", "HEAD")
    with open(os.path.abspath(__file__), "rb") as f:
        script_sha256 = hashlib.sha256(f.read()).hexdigest()
    installed = list(metadata.distributions())  # one pass: the versions and the digest
    frozen = sorted({f"{d.metadata['Name']}=={d.version}" for d in installed}, key=str.lower)
    versions = {d.metadata["Name"].lower().replace("_", "-"): d.version for d in reversed(installed)}  # first wins
    cpu = None
    if os.path.isfile("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), None)
    return {
        "commit": commit,
        "dirty": None if commit is None else bool(git("status", "--porcelain", "--untracked-files=no")),
        "script": os.path.basename(__file__),
        "script_sha256": script_sha256,
        "python": platform.python_version(),
        **{name: versions.get(name.replace("_", "-")) for name in ("torch", "mujoco", "gymnasium", "dm_control", "numpy")},
        "packages_sha256": hashlib.sha256("\n".join(frozen).encode()).hexdigest(),
        "cpu": cpu or platform.processor() or None,
        "cpus": os.cpu_count(),
        "gpu": torch.cuda.get_device_name(device) if torch.device(device).type == "cuda" else None,
        "threads": torch.get_num_threads(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def record_provenance(run_dir: str, device, resumed_at: Optional[int]) -> None:
    """Appends this process's provenance to the run folder's provenance.json: one record for the start and one
    for each --resume, so that a run continued on other software says so."""
    path = os.path.join(run_dir, "provenance.json")
    records = []
    if resumed_at is not None and os.path.isfile(path):
        with open(path) as f:
            records = json.load(f)
    records.append({**provenance(device), "resumed_at_frame": resumed_at})
    with open(path, "w") as f:
        json.dump(records, f, indent=1)


@dataclass
class Run:
    """Where a run lives: its name and folder, its checkpoint's path, and the checkpoint it resumes (or None)."""

    name: str
    dir: str
    checkpoint_path: str
    ckpt: Optional[dict]
    video_dir: Optional[str]


def start_run(args: Args):
    """Argument checks, --resume (the checkpoint's arguments and run folder) or a new run's own folder, seeds,
    determinism and threads. Returns (args, Run), or (args, None) for --evaluate-checkpoint."""
    validate_args(args)
    if args.evaluate_checkpoint:
        return args, None
    ckpt = None
    if args.resume:  # the checkpoint's arguments and run folder
        args, ckpt, checkpoint_path = resumed_args(args)
        run_dir = os.path.dirname(os.path.abspath(checkpoint_path))
        run_name = os.path.basename(run_dir)
    else:
        run_name = unique_run_name(args.log_dir, f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}")
        run_dir = os.path.join(args.log_dir, run_name)
        checkpoint_path = os.path.join(run_dir, "checkpoint.pt")
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    torch.use_deterministic_algorithms(args.torch_deterministic, warn_only=True)
    if args.threads:
        torch.set_num_threads(args.threads)
    return args, Run(run_name, run_dir, checkpoint_path, ckpt, f"videos/{run_name}" if args.capture_video else None)


def progress_line(frames: int, total: int, last_eval: float, learning_mark, boundary_mark) -> str:
    """The progress line. Its rate and ETA count the learning phase from its first generation boundary to the last
    one, (frames, seconds) marks: the population's frames are played fast and paid for by the updates after the
    generation, so a rate taken inside a generation swings with where in it the line lands."""
    if learning_mark is None:
        rate, eta = "random phase", "after the random phase"
    elif boundary_mark[0] <= learning_mark[0]:
        rate, eta = "learning", "after the first learning generation"
    else:
        per_second = (boundary_mark[0] - learning_mark[0]) / max(boundary_mark[1] - learning_mark[1], 1e-9)
        seconds = (total - frames) / per_second
        rate = f"{per_second:.0f} frames/s"
        eta = f"{int(seconds // 3600)}h{int(seconds % 3600 // 60):02d}m{int(seconds % 60):02d}s"
    return f"frames {frames}/{total} | {rate} | last eval {last_eval:.1f} | ETA {eta}"


def due(state: LoopState, schedule: str, every: int) -> bool:
    """Whether the frame mark `state.next_<schedule>` is reached; if so, it moves past this frame by `every`s."""
    mark = getattr(state, f"next_{schedule}")
    if mark > state.frames:
        return False
    while mark <= state.frames:
        mark += every
    setattr(state, f"next_{schedule}", mark)
    return True


class Checkpoints:
    """Checkpoint and --resume: the objects that hold the training state (learner, buffer, population, optimiser), the
    random states (the EA's generator, the Q-bias generator, every env), the loop state, and the run's checkpoint."""

    def __init__(self, run, state, objects: dict, random_sources: tuple, models):
        self.run, self.state, self.models = run, state, models  # models(): what --save-model writes (model_state)
        self.objects = {name: obj for name, obj in objects.items() if obj is not None}  # found in by training_state
        self.random_sources = random_sources  # the EA's generator, the Q-bias generator, every env: random_states

    def restore(self, ckpt: dict) -> None:
        """--resume: every piece of the training state as it was at the checkpoint, over what main built."""
        for name, obj in self.objects.items():
            set_training_state(obj, ckpt["training_state"][name])
        set_random_states(ckpt["random_states"], *self.random_sources)
        for name, value in ckpt["loop"].items():
            setattr(self.state, name, value)
        self.run.ckpt = None  # restored: the loaded copy (its replay buffer, gigabytes on pixels) is freed now
        print(f"resumed {self.run.name} at frame {self.state.frames}", flush=True)

    def save(self) -> None:
        self.state.checkpoint_frame = self.state.frames
        owned = owned_by_saved(self.objects.values())
        write_checkpoint(
            self.run.checkpoint_path,
            {
                **self.models(),
                "loop": asdict(self.state),
                "training_state": {name: training_state(obj, owned, name) for name, obj in self.objects.items()},
                "random_states": random_states(*self.random_sources),
            },
        )
        size = os.path.getsize(self.run.checkpoint_path)
        print(f"checkpoint at frame {self.state.frames}: {self.run.checkpoint_path} ({size:,} bytes)", flush=True)


class Guard:
    """Signals and the NaN guard: SIGINT/SIGTERM ask the loop to stop at its next boundary; a non-finite loss,
    temperature or action ends the run in one line that names the last good checkpoint."""

    def __init__(self, run, state, sac: EnsembleSAC):
        self.run, self.state, self.sac = run, state, sac
        self.stop = StopRequest()

    def check(self, scalars: dict) -> None:
        for name in GUARDED_LOSSES:
            if name in scalars and not math.isfinite(scalars[name]):
                kept = "no checkpoint was written yet"
                if self.state.checkpoint_frame is not None:
                    kept = f"the last good checkpoint is {self.run.checkpoint_path} (frame {self.state.checkpoint_frame})"
                fail(
                    f"{name} is {scalars[name]} by frame {self.state.frames}: run stopped; {kept}; lower the learning "
                    f"rates or check the environment's rewards"
                )

    def finite(self, action: np.ndarray) -> np.ndarray:
        """Diverged weights: name the loss before the physics breaks on a non-finite action."""
        if not np.isfinite(action).all():
            self.check(take_update_stats(self.sac))
        return action


class Logs:
    """Progress and logging: provenance, TensorBoard and wandb, frames/s, and the marks of the progress line."""

    def __init__(self, args, run, state, device, learning_starts: int, resumed: bool):
        self.args, self.run, self.state, self.device, self.resumed = args, run, state, device, resumed
        self.learning_starts = learning_starts
        if learning_starts >= args.total_timesteps:
            print(
                f"note: --learning-starts {learning_starts} >= --total-timesteps {args.total_timesteps}: this run "
                f"plays random actions only (one update at most, at its last frame)",
                flush=True,
            )
        self.learning_phase_start = None  # (frames, seconds) at the first frame of the learning phase: learning_sps
        self.learning_mark, self.boundary_mark = None, None  # generation boundaries of the learning phase: progress
        self.writer, self.tracking = None, None

    def open(self) -> None:
        """The run folder's provenance, wandb and TensorBoard; a resume purges what its stopped process logged after
        the checkpoint (steps past its frame), no more."""
        args, run, state, resumed = self.args, self.run, self.state, self.resumed
        os.makedirs(run.dir, exist_ok=True)
        record_provenance(run.dir, self.device, state.frames if resumed else None)
        self.tracking = start_tracking(args, run.name, run.dir)
        self.writer = SummaryWriter(run.dir, purge_step=state.frames + 1 if resumed else None)
        if not resumed:
            self.writer.add_text(
                "hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in vars(args).items())
            )
        self.start = (state.frames, time.time())  # frames/s of this process's frames (a resumed run's too)

    def episode(self, episode_return: float, episode_length: int) -> None:
        self.writer.add_scalar("charts/episodic_return", episode_return, self.state.frames)
        self.writer.add_scalar("charts/episodic_length", episode_length, self.state.frames)

    def boundary(self, stats: Optional[dict], dynamic_batch: Optional[int]) -> None:
        """A generation boundary: the updates' statistics, the dynamic batch, frames/s and the progress marks."""
        state, writer = self.state, self.writer
        for key, value in (stats or {}).items():
            writer.add_scalar(key, value, state.frames)
        if stats and dynamic_batch is not None:  # the batch of the updates that paid for the population's frames
            writer.add_scalar("charts/dynamic_batch_size", dynamic_batch, state.frames)
        if state.frames > self.start[0]:
            writer.add_scalar("charts/SPS", int((state.frames - self.start[0]) / (time.time() - self.start[1])), state.frames)
        self.boundary_mark = (state.frames, time.time())
        if self.learning_mark is None and state.frames >= self.learning_starts:
            self.learning_mark = self.boundary_mark

    def mark_learning_phase(self) -> None:
        if self.learning_phase_start is None and self.state.frames >= self.learning_starts:
            self.learning_phase_start = (self.state.frames, time.time())

    def progress(self) -> None:
        if due(self.state, "print", self.args.print_freq):
            marks = (self.learning_mark, self.boundary_mark)
            print(progress_line(self.state.frames, self.args.total_timesteps, self.state.last_eval, *marks), flush=True)

    def learning_sps(self) -> Optional[float]:
        start = self.learning_phase_start
        if start is None or self.state.frames <= start[0]:
            return None
        return (self.state.frames - start[0]) / (time.time() - start[1])

    def close(self, video_dir: Optional[str]) -> None:
        self.writer.close()
        finish_tracking(self.tracking, video_dir)


class Evaluations:
    """The evaluation and Q-bias schedules: the RL actor and the elite on their own envs, the critics' bias against
    Monte-Carlo returns on an env and generator of their own (not training's)."""

    def __init__(self, args, state, sac, population, eval_envs, learning_starts: int):
        self.args, self.state, self.sac, self.population, self.eval_envs = args, state, sac, population, eval_envs
        self.learning_starts, self.device = learning_starts, sac.buffer.device
        self.bias_generator = torch.Generator(device=self.device).manual_seed(args.seed + 20_000)
        self.bias_env = make_env(args.env_id, args.seed + 20_000) if args.bias_eval_freq else None

    def run_due(self, writer: SummaryWriter, final: bool = False) -> None:
        """Evaluation and Q bias, whichever is due at this frame (the evaluation at the end, if not yet made)."""
        args, state, sac, population = self.args, self.state, self.sac, self.population
        final_unrecorded = final and (not state.eval_history or state.eval_history[-1]["frames"] != state.frames)
        if due(state, "eval", args.eval_freq) or final_unrecorded:
            record = {"frames": state.frames, "rl_return": evaluate(sac.actor, self.eval_envs, self.device)}
            if state.elite is not None:
                record["elite_return"] = evaluate(population, self.eval_envs, self.device, members=[state.elite])
                writer.add_scalar("eval/elite_return", record["elite_return"], state.frames)
                writer.add_scalar("eval/elite_beats_rl", float(record["elite_return"] > record["rl_return"]), state.frames)
            record["return"] = state.last_eval = max(record["rl_return"], record.get("elite_return", -math.inf))
            writer.add_scalar("eval/rl_return", record["rl_return"], state.frames)
            writer.add_scalar("eval/return", record["return"], state.frames)  # the max, as ERL-Re2 reports
            state.eval_history.append(record)
        if sac.buffer.size >= self.learning_starts and due(state, "bias", args.bias_eval_freq):
            bias = q_bias(sac.actor, sac.critic, self.bias_env, args.gamma, self.device, self.bias_generator)
            if bias is not None:
                writer.add_scalar("q/bias", bias[0], state.frames)
                writer.add_scalar("q/normalized_bias", bias[1], state.frames)


class RunMachinery:
    """Everything around the algorithm's loop, in four parts that each own their state: `checkpoints` (checkpoint
    and --resume), `guard` (signals and the NaN guard), `logs` (progress and logging), `evaluations` (the evaluation
    and Q-bias schedules); here, what main calls at each point of the loop, and the final summary."""

    def __init__(self, args, run, state, sac, population, distill_optimizer, rng, env, pop_envs, eval_envs):
        self.args, self.run, self.state, self.sac, self.population = args, run, state, sac, population
        self.evaluations = Evaluations(args, state, sac, population, eval_envs, args.learning_starts)
        bias_env = self.evaluations.bias_env
        self.all_envs = [env, *pop_envs, *eval_envs] + ([bias_env] if bias_env else [])
        dims = env.observation_space.shape[0], env.action_space.shape[0]
        models = lambda: model_state(sac, population, state.elite, *dims, args)
        objects = dict(learner=sac, buffer=sac.buffer, population=population, distill_optimizer=distill_optimizer)
        random_sources = (rng, self.evaluations.bias_generator, self.all_envs)
        self.checkpoints = Checkpoints(run, state, objects, random_sources, models)
        self.guard = Guard(run, state, sac)
        self.stop = self.guard.stop
        self.logs = Logs(args, run, state, sac.buffer.device, args.learning_starts, resumed=run.ckpt is not None)

    def log_generation(self, gen: Generation) -> None:
        self.guard.check(log_generation(self.logs.writer, gen, self.state.generation, self.state.frames))

    def evaluate_and_report(self, final: bool = False) -> None:
        """Evaluation, Q bias and the progress line, whichever is due at this frame (all of them at the end)."""
        self.logs.mark_learning_phase()
        self.evaluations.run_due(self.logs.writer, final)
        self.logs.progress()

    def generation_boundary(self) -> None:
        """Between generations, no episode half played: log the updates, checkpoint when due and at the end (so that
        a larger --total-timesteps can extend the run)."""
        args, state = self.args, self.state
        stats = take_update_stats(self.sac) if self.sac.stats else None
        self.logs.boundary(stats, state.owed_batch if self.population is not None else None)
        if stats:
            self.guard.check(stats)
        at_end = state.frames >= args.total_timesteps and args.checkpoint_freq > 0
        if due(state, "checkpoint", args.checkpoint_freq) or at_end:
            self.checkpoints.save()

    def exit_on_signal(self) -> None:
        """SIGINT/SIGTERM, seen at a generation boundary: checkpoint, say how to resume, exit with 128 + signal."""
        self.checkpoints.save()
        resume = f"python {os.path.relpath(__file__)} --resume {self.run.dir}"
        print(f"interrupted at frame {self.state.frames}; resume with: {resume}", file=sys.stderr, flush=True)
        self.logs.close(None)
        self.stop.restore()
        sys.exit(128 + self.stop.signum)

    def finish(self) -> dict:
        """The final evaluation, the model (--save-model) and the summary line; closes everything."""
        state, args = self.state, self.args
        self.stop.restore()
        learning_sps = self.logs.learning_sps()
        self.evaluate_and_report(final=True)
        summary = {
            "frames": state.frames,
            "rl_frames": state.rl_frames,
            "population_frames": state.population_frames,
            "generations": state.generation,
            "updates": self.sac.num_updates,
            "learning_sps": learning_sps,
            "final_return": state.last_eval,
            "eval_history": state.eval_history,
            "run_name": self.run.name,
        }
        if args.save_model:
            path = os.path.join(self.run.dir, "erltd.pt")
            write_checkpoint(path, self.checkpoints.models())
            summary["model_path"] = path
            print(f"model saved to {path}")
        print("summary " + json.dumps(strict_json(summary), allow_nan=False), flush=True)
        for e in self.all_envs:
            e.close()
        self.logs.close(self.run.video_dir)
        return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
