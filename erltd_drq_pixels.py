# ERL-TD on DrQ for the DeepMind Control Suite from 84x84 pixels (Chen et al., "ERL-TD: Evolutionary Reinforcement
# Learning Enhanced with Truncated Variance and Distillation Mutation", AAAI 2024, Table 1). The twin of
# erltd_continuous.py: the ensemble, truncated-variance backup, population, fitness and distillation mutation keep
# its names and lines; what differs is what pixels change (DMC env and rendering, conv encoder, random-shift
# augmentation, frame-stack replay buffer, DrQ's target and critic averaging). The DMC task seen through its camera
# (`DMCPixels`) has its section above the ruler, before the rollouts; below the "run machinery" ruler lives what a
# first reading may skip (argument checks, `make_env`, checkpoints and resume, signals, the Q-bias diagnostic, NaN guard,
# tracking, logging and progress). "Alg. 1 l.N": the paper's Algorithm 1, "eq. (N)" its equations; README: deviations.
from __future__ import annotations  # lazy: the choices of --backup and --mutation are the tables below

import collections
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

os.environ.setdefault("MUJOCO_GL", "egl")  # software rendering on machines without a display (set before mujoco)

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from torch.utils.tensorboard import SummaryWriter

# PlaNet's action repeat per domain (the protocol of the paper's Table 1), and DMC's camera per domain
ACTION_REPEAT = {"cartpole": 8, "reacher": 4, "cheetah": 4, "ball_in_cup": 4, "finger": 2, "walker": 2}
CAMERA_ID = {"quadruped": 2}


@dataclass
class Args:  # a number's legal range is its Range, checked at start; a table's flag lists its entries in --help
    # The paper's method, in Algorithm 1's order: environment and budget
    env_id: str = "cartpole-swingup"
    """the DeepMind Control task as domain-task (cartpole-swingup, walker-walk, ball_in_cup-catch, ...)"""
    total_timesteps: Annotated[int, Range(1)] = 500_000
    """total environment frames (action repeats included), those of the RL actor and of every population member"""
    learning_starts: Annotated[int, Range(-1)] = -1
    """random frames of the RL actor before any update and before the population plays (-1: 1000 agent steps)"""
    action_repeat: Annotated[int, Range(0)] = 0
    """environment frames per agent step (0: PlaNet's value for the domain)"""
    frame_stack: Annotated[int, Range(1)] = 3
    """rendered frames stacked into one observation"""
    image_size: Annotated[int, Range(16)] = 84
    """height and width of the rendered frames"""

    # Networks (Alg. 1 l.1-4) and replay buffer (l.5)
    actor_hidden: Annotated[int, Range(1)] = 1024
    """width of the two hidden layers of every actor head (RL and population)"""
    feature_dim: Annotated[int, Range(1)] = 50
    """size of the Linear-LayerNorm-tanh embedding of the conv features (the critic's and every actor's own)"""
    num_q: Annotated[int, Range(1)] = 4
    """K, the number of critic heads on the shared encoder"""
    critic_hidden: Annotated[int, Range(1)] = 1024
    """width of the critic heads' hidden layers"""
    critic_layers: Annotated[int, Range(1)] = 2
    """number of hidden layers of every critic head"""
    init: Literal["orthogonal", "torch"] = "orthogonal"
    """orthogonal linears, zero biases, delta-orthogonal convs (SAC-AE's; DrQ's code: whole kernels), or torch's"""
    buffer_size: Annotated[int, Range(1)] = 100_000
    """the replay buffer's capacity in transitions (every frame is stored once)"""

    # DrQ (SAC from pixels) updates with the truncated-variance target (l.12-22)
    batch_size: Annotated[int, Range(1)] = 512
    """batch of the updates made during the RL actor's episode (512 in the paper, 128 in DrQ's config)"""
    gamma: Annotated[float, Range(0.0, 1.0)] = 0.99
    """the discount factor"""
    tau: Annotated[float, Range(0.0, 1.0, least_excluded=True)] = 0.01
    """soft-update rate of the target critic, its encoder included"""
    policy_lr: Annotated[float, Range(0.0, least_excluded=True)] = 1e-3
    """learning rate of the actor"""
    q_lr: Annotated[float, Range(0.0, least_excluded=True)] = 1e-3
    """learning rate of the critics and the encoder"""
    alpha_lr: Annotated[float, Range(0.0, least_excluded=True)] = 1e-3
    """learning rate of the entropy temperature"""
    alpha_init: Annotated[float, Range(0.0, least_excluded=True)] = 0.1
    """initial entropy temperature"""
    autotune: bool = True
    """tune the entropy temperature towards the target entropy -|A|"""
    policy_frequency: Annotated[int, Range(1)] = 2
    """update the actor, the temperature and the target critic every this many critic updates"""
    max_grad_norm: Annotated[float, Range(0.0)] = 0.0
    """gradient-norm clip of actor and critic (0: none, as DrQ)"""
    num_augmentations: Annotated[int, Range(1)] = 2
    """DrQ's K = M: random shifts of s' averaged in the target, and of s summed in the critic loss"""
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
    """M, the number of population actor heads (0: no EA, plain DrQ with the critic ensemble)"""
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
    eval_freq: Annotated[int, Range(0)] = 10_000
    """evaluate the RL actor and the elite every this many frames (0: only at the end)"""
    eval_episodes: Annotated[int, Range(1)] = 10
    """deterministic episodes per evaluation, played side by side"""
    bias_eval_freq: Annotated[int, Range(0)] = 20_000
    """measure the critics' bias against Monte-Carlo returns every this many frames (0: never)"""

    # DrQ-parity and compatibility: DrQ's choices where ERL-TD's differ
    actor_q: Literal["auto", "mean", "min"] = "auto"
    """the actor maximises the mean of the K heads (the authors' ERL-TD) or their min (DrQ's two heads); auto: min
    with --backup min (so that --pop-size 0 --num-q 2 --backup min is DrQ), mean otherwise"""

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
    """torch CPU threads (0: torch's default, one per core); one, as the state script, suits runs beside other jobs
    (README, Speed)"""
    encoder_chunk: Annotated[int, Range(0)] = 128
    """the conv encoder runs over pieces of this many samples (0, or on CUDA: the whole batch), concatenated: the same
    update up to the order of float sums, and at batch 128 and more faster on a CPU, whose cache holds a piece"""
    fast_render: bool = False
    """shadows, reflections and MSAA off and one reused camera (much faster on CPU; pixels differ slightly)"""
    capture_video: bool = False
    """record videos of the evaluation episodes of the first evaluation env (under `videos/`, 84x84 frames)"""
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
    print_freq: Annotated[int, Range(0)] = 10_000
    """print a progress line every this many frames"""
    checkpoint_freq: Annotated[int, Range(0)] = 100_000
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


class Encoder(nn.Module):
    """DrQ's conv trunk, shared by the critic and every actor: Conv(3*stack -> 32, stride 2) then 3 Conv(32 -> 32),
    ReLU, flattened; pixels are scaled to [0, 1]. Only the critic's loss trains it (actors see detached features)."""

    def __init__(self, in_channels: int, image_size: int):
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(in_channels, 32, 3, stride=2),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        side = (image_size - 3) // 2 + 1 - 6
        self.out_dim = 32 * side * side

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.convs(obs.float() / 255.0)


class EnsembleCritic(nn.Module):
    """The conv encoder, its Linear-LayerNorm-tanh embedding, and K critic heads Q_k(z, a) (Alg. 1 l.1), batched over
    k: ReLU MLPs as DrQ's two Q heads, K of them."""

    def __init__(self, num_q: int, obs_shape, act_dim: int, hidden: int, layers: int, feature_dim: int = 50):
        super().__init__()
        self.encoder = Encoder(obs_shape[0], obs_shape[1])
        self.embed = nn.Sequential(nn.Linear(self.encoder.out_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())
        dims = [feature_dim + act_dim] + [hidden] * layers
        self.hidden = nn.ModuleList(EnsembleLinear(num_q, i, o) for i, o in zip(dims[:-1], dims[1:]))
        self.out = EnsembleLinear(num_q, hidden, 1)
        self.num_q = num_q

    def forward(self, obs: torch.Tensor, action: torch.Tensor, detach: bool = False, features=None) -> torch.Tensor:
        """Q values [K, batch] of pixel observations (or of precomputed conv `features`); `detach` lets the actor's
        loss reach the actions without critic weight gradients."""
        features = self.encoder(obs) if features is None else features
        if detach:
            linear, norm = self.embed[0], self.embed[1]
            h = F.linear(features.detach(), linear.weight.detach(), linear.bias.detach())
            z = torch.tanh(F.layer_norm(h, h.shape[-1:], norm.weight.detach(), norm.bias.detach()))
        else:
            z = self.embed(features)
        x = torch.cat([z, action], -1).expand(self.num_q, -1, -1)
        for layer in self.hidden:
            x = F.relu(layer(x, detach=detach))
        return self.out(x, detach=detach).squeeze(-1)


LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0  # DrQ's range, reached through a tanh


class Actor(nn.Module):
    """A stack of n tanh-Gaussian policy heads on the (detached) conv features, each with its own
    Linear-LayerNorm-tanh embedding: n = 1 for the RL actor, n = M for the population, so one batched forward acts
    for every member. Inputs and outputs are [n, batch, dim]."""

    def __init__(self, n: int, feature_in: int, act_dim: int, hidden: int, action_low, action_high, feature_dim: int = 50):
        super().__init__()
        self.embed = EnsembleLinear(n, feature_in, feature_dim)
        self.embed_norm_weight = nn.Parameter(torch.ones(n, 1, feature_dim))
        self.embed_norm_bias = nn.Parameter(torch.zeros(n, 1, feature_dim))
        self.fc1 = EnsembleLinear(n, feature_dim, hidden)
        self.fc2 = EnsembleLinear(n, hidden, hidden)
        self.mean_head = EnsembleLinear(n, hidden, act_dim)
        self.log_std_head = EnsembleLinear(n, hidden, act_dim)
        low, high = torch.as_tensor(action_low, dtype=torch.float32), torch.as_tensor(action_high, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2)
        self.register_buffer("action_bias", (high + low) / 2)
        constant = 0.5 * math.log(2 * math.pi) + 2 * math.log(2) + torch.log(self.action_scale)  # per action dim
        self.log_prob_offset = -float(constant.sum())  # the part of log pi(a|s) that is the same everywhere

    def forward(self, features: torch.Tensor, members=None):
        w, b = self.embed_norm_weight, self.embed_norm_bias
        if members is not None:
            w, b = w[members], b[members]
        h = self.embed(features, members)
        x = torch.tanh(torch.addcmul(b, F.layer_norm(h, h.shape[-1:]), w))
        x = F.relu(self.fc1(x, members))
        x = F.relu(self.fc2(x, members))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(self.log_std_head(x, members)) + 1)
        return self.mean_head(x, members), log_std

    def sample(self, features: torch.Tensor, noise: Optional[torch.Tensor] = None, members=None):
        """Reparameterised action tanh(mean + std*z)*scale + bias and its tanh-corrected log-probability."""
        mean, log_std = self(features, members)
        if noise is None:
            noise = torch.randn_like(mean)
        u = torch.addcmul(mean, log_std.exp(), noise)
        action = torch.addcmul(self.action_bias, torch.tanh(u), self.action_scale)
        # log N(u; mean, std) - log|da/du|, log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)); constants: offset
        log_prob = (2 * (u + F.softplus(-2 * u)) - 0.5 * noise.pow(2) - log_std).sum(-1)
        return action, log_prob + self.log_prob_offset

    def deterministic_action(self, features: torch.Tensor, members=None) -> torch.Tensor:
        """tanh(mean) * scale + bias, drawing no noise (evaluation must not move the training random state)."""
        return torch.addcmul(self.action_bias, torch.tanh(self(features, members)[0]), self.action_scale)

    def weight_matrices(self):
        """The weight matrices that mutation touches (biases are left alone, as in the authors' code)."""
        return [self.embed.weight, self.fc1.weight, self.fc2.weight, self.mean_head.weight, self.log_std_head.weight]


def new_actor(n: int, feature_in: int, act_dim: int, low, high, args: Args) -> Actor:
    """n policy heads as the flags build them: the RL actor (n = 1), the population (n = M)."""
    return Actor(n, feature_in, act_dim, args.actor_hidden, low, high, args.feature_dim)


def new_critic(obs_shape, act_dim: int, args: Args) -> EnsembleCritic:
    """The encoder and the K critic heads as the flags build them."""
    return EnsembleCritic(args.num_q, obs_shape, act_dim, args.critic_hidden, args.critic_layers, args.feature_dim)


@torch.no_grad()
def copy_member(dst: Actor, dst_index: int, src: Actor, src_index: int) -> None:
    for p_dst, p_src in zip(dst.parameters(), src.parameters()):
        p_dst[dst_index].copy_(p_src[src_index])


@torch.no_grad()
def drq_init(module: nn.Module) -> None:
    """Orthogonal linear weights (each ensemble member's own), zero biases, and delta-orthogonal convolutions (an
    orthogonal matrix with ReLU gain at the kernel's centre, zeros elsewhere: SAC-AE's; DrQ's code: whole kernels)."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            m.weight.zero_()
            nn.init.orthogonal_(m.weight[:, :, m.kernel_size[0] // 2, m.kernel_size[1] // 2], nn.init.calculate_gain("relu"))
            m.bias.zero_()
        elif isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight)
            m.bias.zero_()
        elif isinstance(m, EnsembleLinear):
            for weight in m.weight:
                nn.init.orthogonal_(weight)
            m.bias.zero_()


def random_shift(images: torch.Tensor, pad: int = 4) -> torch.Tensor:
    """DrQ's augmentation in one batched op (as DrQ-v2): replicate-pad by `pad`, then crop back at a random integer
    offset in [-pad, pad]^2 drawn per sample, via grid_sample on a shifted base grid."""
    n, _, h, w = images.shape
    padded = F.pad(images.float(), (pad, pad, pad, pad), mode="replicate")
    eps = 1.0 / (h + 2 * pad)
    arange = torch.linspace(-1.0 + eps, 1.0 - eps, h + 2 * pad, device=images.device)[:h]
    base = torch.stack(torch.meshgrid(arange, arange, indexing="xy"), -1)  # [h, w, (x, y)] of the top-left crop
    shift = torch.randint(0, 2 * pad + 1, (n, 1, 1, 2), device=images.device).float() * 2.0 / (h + 2 * pad)
    return F.grid_sample(padded, base.unsqueeze(0) + shift, padding_mode="zeros", align_corners=False)


# ---------------------------------------------------------------- replay buffer
class FrameStackReplayBuffer:
    """Stores every rendered frame once (uint8) and rebuilds the stacks at sampling time: a transition keeps the
    indices of the frames of its observation and next observation. Every transition also carries its own ring of the
    last L ensemble spreads sigma, zero at insertion (Alg. 1 l.10-11), advanced each time it is sampled."""

    def __init__(
        self,
        capacity: int,
        frame_shape,
        frame_stack: int,
        act_dim: int,
        history_len: int,
        device,
        episode_steps: int,
        writers: int = 1,
    ):
        self.capacity, self.history_len, self.device, self.stack = capacity, history_len, device, frame_stack
        # a live transition's frames are never overwritten: one frame per transition, one more per episode start,
        # and for each of the `writers` envs that add side by side a partial stack, an episode start and a margin
        self.frame_capacity = capacity + capacity // max(episode_steps, 1) + writers * (2 * frame_stack + 2)
        # on the learner's device (2 GB at 100k transitions fits a GPU): a sampled batch never crosses the bus
        self.frames = torch.zeros(self.frame_capacity, *frame_shape, dtype=torch.uint8, device=device)
        self.obs_frames = torch.zeros(capacity, frame_stack, dtype=torch.long, device=device)
        self.next_obs_frames = torch.zeros(capacity, frame_stack, dtype=torch.long, device=device)
        self.actions = torch.zeros(capacity, act_dim, device=device)
        self.rewards = torch.zeros(capacity, device=device)
        self.terminated = torch.zeros(capacity, device=device)  # 1 where a DMC step had discount 0
        self.sigma_history = torch.zeros(capacity, history_len, device=device)
        self.sigma_count = torch.zeros(capacity, dtype=torch.long, device=device)
        self.ptr, self.size, self.frame_ptr, self.frames_filled = 0, 0, 0, 0
        self.stream_stack: dict = {}  # the frame indices of each env's current observation

    def _store_frame(self, frame) -> int:
        index = self.frame_ptr
        self.frames[index] = torch.as_tensor(frame).to(self.device)
        self.frame_ptr = (self.frame_ptr + 1) % self.frame_capacity
        self.frames_filled = min(self.frames_filled + 1, self.frame_capacity)
        return index

    def add(self, obs, next_obs, actions, rewards, terminated, first, streams) -> torch.Tensor:
        """Store a batch of transitions of the envs `streams`; `first` marks an episode's first observation, whose
        newest frame is stored too. Returns their indices."""
        channels = obs.shape[1] // self.stack
        idx = (self.ptr + torch.arange(len(obs))) % self.capacity
        for row, (i, stream) in enumerate(zip(idx.tolist(), streams)):
            if first[row] or stream not in self.stream_stack:
                self.stream_stack[stream] = [self._store_frame(obs[row][-channels:])] * self.stack
            stack = self.stream_stack[stream]
            next_stack = stack[1:] + [self._store_frame(next_obs[row][-channels:])]
            self.obs_frames[i], self.next_obs_frames[i] = torch.tensor(stack), torch.tensor(next_stack)
            self.stream_stack[stream] = next_stack
        for store, rows in ((self.actions, actions), (self.rewards, rewards), (self.terminated, terminated)):
            store[idx.to(self.device)] = torch.as_tensor(np.asarray(rows), dtype=torch.float32, device=self.device)
        self.sigma_history[idx] = 0.0
        self.sigma_count[idx] = 0
        self.ptr = (self.ptr + len(obs)) % self.capacity
        self.size = min(self.size + len(obs), self.capacity)
        return idx.to(self.device)

    def stacked(self, frame_indices: torch.Tensor) -> torch.Tensor:
        """uint8 observations [n, stack*channels, h, w] from frame indices [n, stack]."""
        frames = self.frames[frame_indices.reshape(-1)]
        return frames.view(len(frame_indices), -1, *frames.shape[2:])

    def sample_obs(self, batch_size: int) -> torch.Tensor:
        """Observations only (distillation's states): no next observations rebuilt."""
        return self.stacked(self.obs_frames[torch.randint(0, self.size, (batch_size,), device=self.device)])

    def sample(self, batch_size: int):
        idx = torch.randint(0, self.size, (batch_size,), device=self.device)
        obs, next_obs = self.stacked(self.obs_frames[idx]), self.stacked(self.next_obs_frames[idx])
        return obs, self.actions[idx], self.rewards[idx], next_obs, self.terminated[idx], idx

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


# ---------------------------------------------------------------- DrQ learner with the critic ensemble
class EnsembleDrQ:
    """The RL side of ERL-TD on DrQ (Alg. 1 l.12-22): SAC from pixels with random-shift augmentation, K critic heads
    trained on the truncated-variance target, the target averaged over `num_augmentations` shifts of s' and the
    critic loss summed over as many shifts of s (DrQ's K = M = 2)."""

    def __init__(self, obs_shape, act_dim, action_low, action_high, args: Args, buffer: FrameStackReplayBuffer, device):
        self.args, self.buffer = args, buffer
        self.critic = new_critic(obs_shape, act_dim, args).to(device)
        self.critic_target = new_critic(obs_shape, act_dim, args).to(device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        for encoder in (self.critic.encoder, self.critic_target.encoder):  # --encoder-chunk, a wrapper (below the ruler)
            encoder.forward = in_chunks(encoder.forward, args.encoder_chunk if device.type == "cpu" else 0)
        self.actor = new_actor(1, self.critic.encoder.out_dim, act_dim, action_low, action_high, args).to(device)
        if args.init == "orthogonal":
            for module in (self.critic, self.actor):
                drq_init(module)
            self.critic_target.load_state_dict(self.critic.state_dict())
        self.actor_takes_min = args.actor_q == "min" or (args.actor_q == "auto" and args.backup == "min")
        self.log_alpha = torch.tensor(math.log(args.alpha_init), device=device, requires_grad=True)
        self.target_entropy = -float(act_dim)
        fused = dict(fused=True) if device.type in ("cpu", "cuda") else {}
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=args.policy_lr, **fused)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=args.q_lr, **fused)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=args.alpha_lr, **fused)
        self.online, self.targets = list(self.critic.parameters()), list(self.critic_target.parameters())
        self.num_updates = 0
        self.stats: dict = {}  # every update's statistics since the last take_update_stats, on the device

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Conv features of the online encoder, detached: what every actor sees."""
        with torch.no_grad():
            return self.critic.encoder(obs)

    def target_values(self, next_obs):
        """Per random shift of s' [S, ...]: Q_k(s', a') of the target critic [S, K, batch] for a' ~ pi(s') (DrQ draws
        a' from the online actor), and log pi(a'|s') [S, batch]."""
        q_next, next_log_prob = [], []
        for _ in range(self.args.num_augmentations):
            shifted = random_shift(next_obs)
            next_actions, log_prob = self.actor.sample(self.critic.encoder(shifted)[None])
            q_next.append(self.critic_target(shifted, next_actions[0]))
            next_log_prob.append(log_prob[0])
        return torch.stack(q_next), torch.stack(next_log_prob)

    def critic_loss(self, obs, actions, target):
        """Alg. 1 l.17-19: every head regresses on the same target, for each random shift of s; summed over heads
        and shifts, as DrQ's loss. Returns the loss, the mean Q and the first shifted s (the actor's input, as DrQ)."""
        loss, shifted_obs = 0.0, []
        for _ in range(self.args.num_augmentations):
            shifted_obs.append(random_shift(obs))
            q = self.critic(shifted_obs[-1], actions)
            loss = loss + (q - target).pow(2).mean(1).sum(0)
        return loss, q.detach().mean(), shifted_obs[0]

    def actor_loss(self, obs, alpha):
        """Alg. 1 l.21 on detached conv features (as DrQ): alpha log pi(a|s) - Q(s, a), a ~ pi(s) reparameterised, Q
        the mean of the K heads or their min (--actor-q); critic weights detached."""
        features = self.encode(obs)
        new_actions, log_prob = self.actor.sample(features[None])
        q_all = self.critic(None, new_actions[0], detach=True, features=features)
        q_pi = q_all.min(0).values if self.actor_takes_min else q_all.mean(0)
        return (alpha * log_prob[0] - q_pi).mean(), log_prob[0].detach()

    def update(self, batch_size: int) -> None:
        """One critic update (Alg. 1 l.13-19), then the delayed actor, temperature and target steps (l.20-22); the
        REDQ subset is drawn here, as in the state script."""
        args = self.args
        obs, actions, rewards, next_obs, terminated, idx = self.buffer.sample(batch_size)  # Alg. 1 l.13
        redq = torch.randperm(args.num_q, device=idx.device)[: args.redq_subset] if args.backup == "redq" else None
        stats, actor_obs = self.critic_step(obs, actions, rewards, next_obs, terminated, idx, redq)
        if self.num_updates % args.policy_frequency == 0:  # Alg. 1 l.20-22, delayed as DrQ
            stats.update(self.actor_and_alpha_step(actor_obs))
            with torch.no_grad():  # the whole critic, encoder included, as DrQ
                torch._foreach_lerp_(self.targets, self.online, args.tau)
        self.num_updates += 1
        for key, value in stats.items():  # kept on the device: no host sync (and no op) until logging
            self.stats.setdefault(key, []).append(value)

    def critic_step(self, obs, actions, rewards, next_obs, terminated, idx, redq) -> tuple:
        """Alg. 1 l.14-19: the TV target of the batch, averaged over the shifts of s', one critic step on it. Returns
        the statistics and the first shifted s (the actor's input, as DrQ)."""
        args = self.args
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():  # Alg. 1 l.14-16, once per shift of s'; sigma's history advances once per update
            q_next, next_log_prob = self.target_values(next_obs)
            sigmas = torch.stack([ensemble_spread(q, args.spread) for q in q_next])
            sigma = sigmas.mean(0)
            history_std = self.buffer.push_sigma(idx, sigma)
            targets, penalties = [], []
            for q, log_prob, sigma_shift in zip(q_next, next_log_prob, sigmas):
                value_next, penalty = BACKUPS[args.backup](q, sigma_shift, history_std, args, redq)
                targets.append(bellman_target(rewards, terminated, args.gamma, value_next, log_prob, alpha))
                penalties.append(penalty)
            target = torch.stack(targets).mean(0)
        critic_loss, q_mean, actor_obs = self.critic_loss(obs, actions, target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if args.max_grad_norm:
            nn.utils.clip_grad_norm_(self.critic.parameters(), args.max_grad_norm, foreach=True)
        self.critic_optimizer.step()
        return {
            "losses/qf_loss": critic_loss.detach(),
            "losses/qf_values": q_mean,
            "q/sigma_mean": sigma.mean(),
            "q/penalty_mean": torch.stack(penalties).mean(),
            "q/truncation_fraction": (history_std > args.truncation_threshold).float().mean(),
            "q/sigma_history_std": history_std.mean(),
        }, actor_obs

    def actor_and_alpha_step(self, obs) -> dict:
        """Alg. 1 l.21: an actor and a temperature step (towards -|A|) in one backward pass: no shared parameter."""
        args = self.args
        actor_loss, log_prob = self.actor_loss(obs, self.log_alpha.detach().exp())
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
    buffer: FrameStackReplayBuffer,
    optimizer: PerMemberAdam,
    args: Args,
    encode,
):
    """Distillation (paper, "Distillation Mutation"): --distill-steps Adam steps of every student on 0.5 *
    mean((a_student - a_teacher)^2) over --distill-batch-size replay states, then one more batch whose gradient g is
    not applied but left in each weight's .grad, where `mutate` reads it to steer the mutation.
    Independent noise for teacher and student (authors' code) gives a copy of its own teacher a gradient too. All
    students in one batched pass (disjoint weight slices: the summed loss gives each its own gradient). The states
    are the shared encoder's conv features of replayed observations (no augmentation, no next observations), so
    only the heads learn; every step encodes one batch that all students share, since the conv trunk is most of the
    cost and does not change here. Returns the per-student loss of the first and of the last batch."""
    steps, batch_size, noise_sharing = args.distill_steps, args.distill_batch_size, args.distill_noise
    students_t = torch.as_tensor(students, device=buffer.device)
    elite_mask = torch.as_tensor(teacher_is_elite, device=buffer.device).view(-1, 1, 1)
    n = len(students)
    losses = []
    for step in range(steps + 1):
        states = encode(buffer.sample_obs(batch_size))[None].expand(n, -1, -1)
        teacher_noise = torch.randn(n, batch_size, rl_actor.action_scale.shape[0], device=buffer.device)
        student_noise = teacher_noise if noise_sharing == "shared" else torch.randn_like(teacher_noise)
        with torch.no_grad():
            flat_states, flat_noise = states.reshape(1, n * batch_size, -1), teacher_noise.view(1, n * batch_size, -1)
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


# ---------------------------------------------------------------- the environment: a DMC task seen through its camera
class DMCPixels:
    """A DeepMind Control task seen through its camera: `frame_stack` rendered RGB frames stacked on the channel
    axis (uint8 [3*stack, size, size]), `action_repeat` physics steps per agent step with their rewards summed, and
    one render per agent step, after the repeat. The gymnasium-style step returns (obs, reward, terminated, truncated,
    info): a last step with discount 0 is a terminal state (terminated), any other last step or the
    `episode_steps`-th agent step a time-out (truncated, the target bootstraps)."""

    def __init__(
        self,
        env_id: str,
        seed: int,
        action_repeat: int = 0,
        frame_stack: int = 3,
        size: int = 84,
        fast_render: bool = False,
        extra_agent_steps: int = 0,
    ):
        domain, task = parse_env_id(env_id)
        self.env = import_suite().load(domain, task, task_kwargs={"random": seed})
        if extra_agent_steps:  # the Q-bias env: its episodes run on past the time limit (Monte-Carlo tails)
            limit = getattr(self.env, "_step_limit", math.inf)
            self.env = import_suite().load(
                domain,
                task,
                task_kwargs={
                    "random": seed,
                    "time_limit": (
                        (limit if math.isfinite(limit) else 1000)
                        + extra_agent_steps * (action_repeat or ACTION_REPEAT.get(domain, 1))
                    )
                    * self.env.control_timestep(),
                },
            )
        self.action_repeat = action_repeat or ACTION_REPEAT.get(domain, 1)
        self.size, self.camera_id = size, CAMERA_ID.get(domain, 0)
        spec = self.env.action_spec()
        self.action_low, self.action_high = spec.minimum.astype(np.float32), spec.maximum.astype(np.float32)
        self.frames = collections.deque(maxlen=frame_stack)
        self.camera = fast_camera(self.env, size, self.camera_id) if fast_render else None  # --fast-render (below)
        # agent steps per episode; a task without a time limit (dm_control's private _step_limit absent or infinite)
        # is cut at the suite's usual 1000 physics steps, so that a population's generation ends
        step_limit = getattr(self.env, "_step_limit", math.inf)
        self.episode_steps = int(round(step_limit if math.isfinite(step_limit) else 1000)) // self.action_repeat

    def render(self) -> np.ndarray:
        if self.camera is not None:
            return self.camera.render().transpose(2, 0, 1).copy()
        return self.env.physics.render(self.size, self.size, camera_id=self.camera_id).transpose(2, 0, 1).copy()

    def reset(self):
        self.env.reset()
        self.t, frame = 0, self.render()
        for _ in range(self.frames.maxlen):
            self.frames.append(frame)
        return np.concatenate(self.frames), {}

    def step(self, action):
        if not np.isfinite(action).all():
            fail("a policy's action is not finite (its weights diverged): lower the learning rates")
        reward = 0.0
        for _ in range(self.action_repeat):
            time_step = self.env.step(action)
            reward += time_step.reward or 0.0
            if time_step.last():
                break
        self.frames.append(self.render())
        self.t += 1
        terminated = time_step.last() and time_step.discount == 0  # dm_env: a termination has discount 0
        truncated = not terminated and (time_step.last() or self.t >= self.episode_steps)
        return np.concatenate(self.frames), reward, terminated, truncated, {}

    def close(self):
        if self.camera is not None:
            self.camera._render_context = None
        self.env.close()


# ---------------------------------------------------------------- rollouts and evaluation
def play_episodes(envs, policy, episodes_per_env=1, step_budget=None, buffer=None, on_step=None):
    """Step all `envs` side by side until each has finished `episodes_per_env` episodes or `step_budget` agent
    steps are spent, so that one batched forward picks every env's action: `policy(obs [n_envs, ...]) -> actions`.
    Every joint step of the active envs goes into `buffer` when given, env i as frame stream i (Alg. 1 l.7-11; a
    time-limit end is stored as not terminal; `first` marks the observations that open an episode, whose frame the
    frame-stack buffer stores too), and to `on_step(env_ids, obs, next_obs, actions, rewards, terminated, first)`.
    Returns each env's finished episodes' returns (an env that the budget stopped before it finished any episode
    gets its partial return), the agent steps played, and each env's buffer rows."""
    n = len(envs)
    rows = [[] for _ in range(n)]
    obs = np.stack([env.reset()[0] for env in envs])
    todo, first = np.full(n, episodes_per_env), np.ones(n, dtype=bool)
    running, returns, steps = np.zeros(n), [[] for _ in range(n)], 0
    while True:
        active = np.flatnonzero(todo > 0)
        if step_budget is not None:
            active = active[: max(step_budget - steps, 0)]
        if active.size == 0:
            break
        actions = policy(obs)
        next_obs, rewards = obs.copy(), np.zeros(n)
        terminated, done = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        for i in active:
            next_obs[i], rewards[i], terminated[i], truncated, _ = envs[i].step(actions[i])
            done[i] = terminated[i] or truncated
        steps += active.size
        running[active] += rewards[active]
        if buffer is not None:
            added = buffer.add(
                obs[active],
                next_obs[active],
                actions[active],
                rewards[active],
                terminated[active],
                first[active],
                active.tolist(),
            )
            for i, row in zip(active, added):
                rows[i].append(row)
        if on_step is not None:
            on_step(active, obs[active], next_obs[active], actions[active], rewards[active], terminated[active], first[active])
        first[active] = False
        for i in active[done[active]]:
            returns[i].append(running[i])
            running[i], todo[i] = 0.0, todo[i] - 1
            if todo[i] > 0:
                next_obs[i], first[i] = envs[i].reset()[0], True
        obs = next_obs
    for i in range(n):
        if not returns[i]:
            returns[i].append(running[i])
    return returns, steps, rows


def actor_policy(
    actor: Actor,
    encode,
    device,
    deterministic: bool,
    members=None,
    one_member_per_env: bool = False,
    generator: Optional[torch.Generator] = None,
):
    """Wrap an Actor as a `play_episodes` policy on pixels: one encoder pass for all envs, then env i is played by
    member i, or all envs by one actor. Sampled actions draw their noise from `generator` when one is given
    (diagnostics), else from torch's global state."""

    @torch.no_grad()
    def policy(obs):
        features = encode(torch.as_tensor(obs, device=device))
        features = features[:, None] if one_member_per_env else features[None]
        if deterministic:
            chosen = actor.deterministic_action(features, members)
        else:
            noise = (
                None
                if generator is None
                else torch.randn(*features.shape[:-1], actor.action_scale.shape[0], generator=generator, device=device)
            )
            chosen = actor.sample(features, noise, members)[0]
        return (chosen[:, 0] if one_member_per_env else chosen[0]).cpu().numpy()

    return policy


def evaluate(actor: Actor, encode, envs, device, members=None) -> float:
    """Mean return of deterministic episodes, one per evaluation env, played side by side."""
    returns, _, _ = play_episodes(envs, actor_policy(actor, encode, device, deterministic=True, members=members))
    return float(np.mean([r[0] for r in returns]))


# ---------------------------------------------------------------- one generation of the population
@dataclass
class Generation:
    """What one generation did, for logging and for the tests of its wiring (`steps`: agent steps played)."""

    steps: int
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
    args: Args, population: Actor, drq: EnsembleDrQ, distill_optimizer: PerMemberAdam, pop_envs, rng, step_budget: int
) -> Generation:
    """Steps (a)-(d) of one generation; the caller counts its frames (agent steps times the action repeat) and
    pays its agent steps in DrQ updates (step (f))."""
    buffer, device = drq.buffer, drq.buffer.device  # the replay buffer the population shares with DrQ (Alg. 1 l.5)
    # (a) every member plays its episodes with sampled actions; their frames go into the shared buffer (l.7-11)
    member_policy = actor_policy(population, drq.encode, device, deterministic=False, one_member_per_env=True)
    returns, steps, rows = play_episodes(pop_envs, member_policy, args.episodes_per_member, step_budget, buffer)
    # (b) fitness: mean return, plus (with probability q_fitness_prob) the mean ensemble Q of the member's (s, a),
    # the paper's "both evaluation methods simultaneously" (Alg. 1 l.23)
    fitness = np.array([np.mean(r) for r in returns])
    q_fitness = bool(rng.random() < args.q_fitness_prob)
    if q_fitness:
        with torch.no_grad():
            for member, member_rows in enumerate(rows):
                if member_rows:
                    q = []
                    for chunk in torch.stack(member_rows).split(256):  # 256 stacked observations at a time
                        q.append(drq.critic(buffer.stacked(buffer.obs_frames[chunk.cpu()]), buffer.actions[chunk]))
                    fitness[member] += float(torch.cat(q, 1).mean())
    # (c) rank, keep the elites, tournament selection, refill with copies of elite and RL actor (l.24-25)
    elites, survivors, replaced = select_next_generation(fitness, args.num_elites, args.tournament_size, rng)
    sources = refill_population(population, drq.actor, elites, replaced, distill_optimizer)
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
            drq.actor,
            buffer,
            distill_optimizer,
            args,
            drq.encode,
        )
    mutation_size = mutate(population, students, args.mutation, args.mutation_scale)
    return Generation(
        steps,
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

    frames: int = 0  # environment frames of every actor (agent steps x action repeat), the budget's unit
    rl_frames: int = 0
    population_frames: int = 0
    generation: int = 0
    elite: Optional[int] = None  # the index of the last generation's elite in the population
    owed_updates: int = 0  # step (f): the updates the last generation's population agent steps still pay for
    owed_batch: int = 0
    next_eval: float = math.inf  # frame marks of the schedules (inf: never)
    next_bias: float = math.inf
    next_print: float = math.inf
    next_checkpoint: float = math.inf
    checkpoint_frame: Optional[int] = None
    eval_history: list = field(default_factory=list)
    last_eval: float = math.nan


def pay_owed_updates(drq: EnsembleDrQ, state: LoopState, stop: StopRequest) -> None:
    """Step (f): as many DrQ updates as the population played agent steps, with the dynamic batch size (Alg. 1
    l.12-22)."""
    while state.owed_updates and stop.signum is None:
        drq.update(state.owed_batch)
        state.owed_updates -= 1


def main(args: Args) -> dict:
    args, run = start_run(args)  # argument checks, --resume, the run folder, seeds, threads (below the ruler)
    if run is None:
        return evaluate_checkpoint(args)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    rng = np.random.default_rng(args.seed)  # the EA's and the random phase's draws
    check_run_fits(args, device)  # a size that cannot fit: one line, before any environment is built
    env = make_env(args, args.seed)
    repeat = env.action_repeat  # frames are counted in environment steps, as in the paper
    obs_shape, act_dim = env.reset()[0].shape, env.action_low.shape[0]
    low, high = env.action_low, env.action_high
    learning_starts = 1000 * repeat if args.learning_starts < 0 else args.learning_starts  # DrQ: 1000 agent steps
    pop_envs = [make_env(args, args.seed + 1 + i) for i in range(args.pop_size)]
    eval_envs = [make_env(args, args.seed + 10_000 + j, run.video_dir if j == 0 else None) for j in range(args.eval_episodes)]

    buffer = FrameStackReplayBuffer(
        args.buffer_size,
        (3, args.image_size, args.image_size),
        args.frame_stack,
        act_dim,
        args.sigma_history_len,
        device,
        env.episode_steps,
        writers=max(args.pop_size, 1),
    )  # Alg. 1 l.5
    drq = EnsembleDrQ(obs_shape, act_dim, low, high, args, buffer, device)  # Alg. 1 l.1-3
    population, distill_optimizer = None, None
    if args.pop_size:  # Alg. 1 l.4: actor heads on the shared conv trunk
        population = new_actor(args.pop_size, drq.critic.encoder.out_dim, act_dim, low, high, args).to(device)
        if args.init == "orthogonal":
            drq_init(population)
        distill_optimizer = PerMemberAdam(population.parameters(), args.distill_lr)
    rl_policy = actor_policy(drq.actor, drq.encode, device, deterministic=False)
    state = LoopState(
        next_eval=args.eval_freq or math.inf,
        next_bias=args.bias_eval_freq or math.inf,
        next_print=args.print_freq or math.inf,
        next_checkpoint=args.checkpoint_freq or math.inf,
    )
    # checkpoints, signals and the NaN guard, logs, the evaluation schedules (below the ruler): built, not restored
    machinery = RunMachinery(
        args, run, state, drq, population, distill_optimizer, rng, env, pop_envs, eval_envs, learning_starts
    )
    if run.ckpt is not None:  # --resume: learner, buffer, population, optimiser, RNGs and loop state come back here
        machinery.checkpoints.restore(run.ckpt)
        pay_owed_updates(drq, state, machinery.stop)  # the step (f) a signal interrupted, finished before the next (a)
    machinery.logs.open()  # provenance, TensorBoard, wandb
    machinery.generation_boundary()  # log, checkpoint when due
    while state.frames < args.total_timesteps and machinery.stop.signum is None:
        # ---- (a)-(d) one generation of the population, once the random phase is over
        gen = None
        if population is not None and state.frames >= learning_starts:
            step_budget = math.ceil((args.total_timesteps - state.frames) / repeat)
            gen = run_generation(args, population, drq, distill_optimizer, pop_envs, rng, step_budget)
            state.elite = gen.elites[0]
            state.generation += 1
            state.frames += gen.steps * repeat
            state.population_frames += gen.steps * repeat
            machinery.log_generation(gen)
            machinery.evaluate_and_report()

        # ---- (e) the RL actor plays one episode, one DrQ update (batch `batch_size`) per agent step (Alg. 1 l.7-22)
        obs, first = env.reset()[0], True
        episode_return, episode_length, done = 0.0, 0, False
        while not done and state.frames < args.total_timesteps and machinery.stop.signum is None:
            if state.frames < learning_starts:  # uniform random actions before learning starts
                action = rng.uniform(low, high, size=(1, act_dim)).astype(np.float32)[0]
            else:
                action = machinery.guard.finite(rl_policy(obs[None])[0])
            next_obs, reward, terminated, truncated, _ = env.step(action)
            buffer.add(obs[None], next_obs[None], action[None], [reward], [terminated], [first], [-1])  # stream -1
            first = False
            state.frames += repeat
            state.rl_frames += repeat
            episode_return += float(reward)
            episode_length += 1
            machinery.evaluate_and_report()
            if state.frames >= learning_starts:
                drq.update(args.batch_size)
            obs, done = next_obs, terminated or truncated
        if episode_length and done:
            machinery.logs.episode(episode_return, episode_length)

        # ---- (f) the updates that pay for the population's agent steps, with the dynamic batch size
        state.owed_updates = gen.steps if gen else 0
        state.owed_batch = (
            dynamic_batch_size(buffer.size, buffer.capacity, args.batch_size) if args.dynamic_batch else args.batch_size
        )
        pay_owed_updates(drq, state, machinery.stop)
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
            f"{args.mutation}: use --pop-size {args.num_elites + 1} or more, or --pop-size 0 for plain DrQ"
        )


ENV_BYTES = 85_000_000  # one DMC task with its renderer in host memory (cartpole-swingup at 84 px measured at 85 MB)


def memory_needed(args: Args, act_dim: int, episode_steps: int) -> tuple:
    """A lower bound on the run's largest allocations, before any is made: (bytes on the learner's device, bytes in
    host memory), each dict keyed by the flags that set the size. float32 tensors; activations at one float a unit
    (the pixel script's update at batch 512 measured 1.4: peak RSS against batch 32)."""
    k, hidden, layers, feature = args.num_q, args.critic_hidden, args.critic_layers, args.feature_dim
    side = (args.image_size - 3) // 2 + 1  # the conv trunk's first map; the next three lose 2 pixels each
    conv_units = 32 * sum((side - 2 * i) ** 2 for i in range(4))
    encoder = 3 * args.frame_stack * 32 * 9 + 3 * 32 * 32 * 9 + 4 * 32 + (32 * (side - 6) ** 2 + 3) * feature  # and embedding
    heads = k * ((feature + act_dim) * hidden + (layers - 1) * hidden * hidden + (layers + 1) * hidden + 1)
    actor = (
        32 * (side - 6) ** 2 * feature + feature * args.actor_hidden + args.actor_hidden**2 + 2 * args.actor_hidden * act_dim
    )
    frames = args.buffer_size + args.buffer_size // max(episode_steps, 1)  # FrameStackReplayBuffer's frame ring
    transition = 16 * args.frame_stack + 4 * (act_dim + 2 + args.sigma_history_len) + 8
    views = 1 + args.num_augmentations  # s and the shifts of s' through the trunk
    networks = 5 * 4 * (encoder + heads)  # weights, targets, gradients and Adam's two moments
    actors = 4 * actor * (5 + 4 * args.pop_size)  # the RL actor's 4 copies, its target's 1, each member's 4
    update = 4 * args.batch_size * (views * conv_units + k * hidden * layers)
    distillation = 4 * args.distill_batch_size * (conv_units + args.pop_size * args.actor_hidden)
    on_device = {
        "--buffer-size, --image-size (the frames)": frames * 3 * args.image_size**2,
        "--buffer-size, --frame-stack, --sigma-history-len (the transitions)": args.buffer_size * transition,
        "--feature-dim, --num-q, --critic-hidden, --critic-layers (encoder and critics)": networks,
        "--actor-hidden, --feature-dim, --pop-size (the actors)": actors,
        "--batch-size, --image-size, --num-augmentations, --num-q, --critic-hidden (one update's activations)": update,
        "--distill-batch-size, --pop-size, --actor-hidden (one distillation step)": distillation,
        "--tournament-size (one tournament's draws)": 8 * args.tournament_size,
    }
    envs = 2 + args.pop_size + args.eval_episodes
    in_host = {
        "--pop-size, --eval-episodes (the environments)": ENV_BYTES * envs,
        "--frame-stack, --image-size (each environment's stacked frames)": envs
        * 2
        * args.frame_stack
        * 3
        * args.image_size**2,
    }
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


def in_chunks(forward, size: int):
    """--encoder-chunk: `forward` over pieces of `size` samples, concatenated. Each sample's values are its own; the
    weight gradients sum the pieces' (another order of float sums). A piece's activations stay in the CPU's cache,
    where the whole batch's (128 x 32 x 41 x 41 floats and more) do not."""
    if not size:
        return forward
    return lambda obs: forward(obs) if len(obs) <= size else torch.cat([forward(piece) for piece in obs.split(size)])


def check_run_fits(args: Args, device) -> None:
    """check_memory before any environment is built, since building one resets it (filling its --frame-stack): the
    action size and episode length come from the task itself, loaded without a camera."""
    task = DMCPixels(args.env_id, args.seed, args.action_repeat, args.frame_stack, args.image_size)
    check_memory(*memory_needed(args, task.action_low.shape[0], task.episode_steps), device)
    task.close()


def fail(message: str) -> None:
    sys.exit(f"{os.path.basename(sys.argv[0]) or 'erltd'}: error: {message}")


# ---- the environment: a DMC task from pixels, rendered with MuJoCo's GL
def gl_failure(error: Exception) -> str:
    return (
        f"cannot render with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} ({type(error).__name__}: {error}); "
        f"install Mesa (apt-get install libegl1 libgl1, or libosmesa6 for osmesa) and set MUJOCO_GL=egl or osmesa"
    )


def import_suite():
    """dm_control's suite, or a one-line error: it is missing, or MUJOCO_GL names no usable OpenGL."""
    try:
        from dm_control import suite
    except ImportError as error:
        fail(f"erltd_drq_pixels.py needs dm_control ({error}); pip install -r requirements.txt")
    except Exception as error:  # dm_control checks MUJOCO_GL and loads OpenGL when it is imported
        fail(gl_failure(error))
    return suite


def parse_env_id(env_id: str):
    """`domain-task` -> (domain, task), with a one-line error that lists the valid ones."""
    suite = import_suite()
    domain, _, task = env_id.partition("-")
    domains = sorted({d for d, _ in suite.ALL_TASKS})
    if domain not in domains:
        fail(f"unknown DMC domain {domain!r} in --env-id {env_id}; domains: {', '.join(domains)}")
    tasks = sorted(t for d, t in suite.ALL_TASKS if d == domain)
    if task not in tasks:
        fail(f"unknown task {task!r} for domain {domain} in --env-id {env_id}; tasks: {', '.join(tasks)}")
    return domain, task


def fast_camera(env, size: int, camera_id: int):
    """--fast-render: MSAA off (before the first render), shadows and reflections off, one camera (and scene) reused
    for every frame."""
    import mujoco
    from dm_control.mujoco.engine import Camera

    env.physics.model.vis.quality.offsamples = 0
    camera = Camera(env.physics, size, size, camera_id)
    camera._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    camera._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return camera


def make_env(args: Args, seed: int, video_dir: Optional[str] = None, extra_agent_steps: int = 0) -> DMCPixels:
    try:
        env = DMCPixels(
            args.env_id, seed, args.action_repeat, args.frame_stack, args.image_size, args.fast_render, extra_agent_steps
        )
        env.reset()
    except Exception as error:  # no usable OpenGL: say what to set or install, not a trace from inside mujoco
        if any(word in f"{type(error).__name__} {error}".lower() for word in ("gl", "render", "display", "context")):
            fail(gl_failure(error))
        raise
    if video_dir:
        env = VideoRecorder(env, video_dir)
    return env


class VideoRecorder:
    """Writes every episode of the wrapped env as an mp4 of the frames the agent sees (imageio)."""

    def __init__(self, env: DMCPixels, folder: str):
        self.env, self.folder, self.episode, self.images = env, folder, 0, []
        os.makedirs(folder, exist_ok=True)

    def reset(self):
        obs, info = self.env.reset()
        self.images = [obs[-3:].transpose(1, 2, 0)]
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.images.append(obs[-3:].transpose(1, 2, 0))
        if terminated or truncated:
            import imageio

            imageio.mimsave(os.path.join(self.folder, f"eval-episode-{self.episode}.mp4"), self.images, fps=30)
            self.episode += 1
        return obs, reward, terminated, truncated, info

    def __getattr__(self, name):
        return getattr(self.env, name)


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


def model_state(drq: EnsembleDrQ, population: Optional[Actor], elite, obs_shape, act_dim, args: Args) -> dict:
    """What --save-model writes; the training checkpoint holds it too."""
    return {
        "script": SCRIPT,
        "args": asdict(args),
        "obs_shape": list(obs_shape),
        "act_dim": act_dim,
        "elite_index": elite,
        "action_low": drq.actor.action_bias - drq.actor.action_scale,
        "action_high": drq.actor.action_bias + drq.actor.action_scale,
        "rl_actor": drq.actor.state_dict(),
        "critic": drq.critic.state_dict(),
        "population": None if population is None else population.state_dict(),
    }


# a buffer's preallocated rows: the field that counts the filled ones (transitions, and the frame ring's frames)
FILLED_ROWS = {"capacity": "size", "frame_capacity": "frames_filled"}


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


def buffer_bytes(buffer: FrameStackReplayBuffer) -> int:
    return sum(t.numel() * t.element_size() for t in vars(buffer).values() if isinstance(t, torch.Tensor))


def say_buffer_size(buffer: FrameStackReplayBuffer, transitions: int, repeat: int) -> None:
    nbytes = buffer_bytes(buffer)
    size = f"{nbytes:,} bytes ({nbytes / 2**30:.2f} GiB) for {transitions} transitions ({buffer.frame_capacity} frames)"
    print(f"replay buffer: {size}; action repeat {repeat}", flush=True)


def task_random(env) -> np.random.RandomState:
    """The DMC task's own random state (episode initialisation), under any wrapper."""
    while not isinstance(env, DMCPixels):
        env = env.env
    return env.env.task.random


def random_states(rng: np.random.Generator, bias_generator: torch.Generator, envs) -> dict:
    """Every random state a run draws from: python, numpy (global and the EA's Generator), torch CPU and CUDA, the
    Q-bias generator, and each DMC task's random state."""
    as_lists = lambda state: (state[0], state[1].tolist(), *state[2:])
    return {
        "python": random.getstate(),
        "numpy": as_lists(np.random.get_state()),
        "rng": rng.bit_generator.state,
        "torch": torch.get_rng_state(),
        "bias": bias_generator.get_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "envs": [as_lists(task_random(env).get_state()) for env in envs],
    }


def set_random_states(states: dict, rng: np.random.Generator, bias_generator: torch.Generator, envs) -> None:
    as_arrays = lambda state: (state[0], np.array(state[1], dtype=np.uint32), *state[2:])
    random.setstate(states["python"])
    np.random.set_state(as_arrays(states["numpy"]))
    rng.bit_generator.state = states["rng"]
    bias_generator.set_state(states["bias"])
    torch.set_rng_state(states["torch"])
    if states["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])
    for env, state in zip(envs, states["envs"]):
        task_random(env).set_state(as_arrays(state))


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
    None, critic with the encoder, the run's arguments as a dict). `flag` names the file in the one-line errors."""
    ckpt = read_checkpoint(path, flag)
    args = ckpt["args"]
    flags = Args(**{name: value for name, value in args.items() if name in asdict(Args())})
    critic = new_critic(ckpt["obs_shape"], ckpt["act_dim"], flags).to(device)
    critic.load_state_dict(ckpt["critic"])
    actor_spec = (critic.encoder.out_dim, ckpt["act_dim"], ckpt["action_low"], ckpt["action_high"], flags)
    rl_actor = new_actor(1, *actor_spec).to(device)
    rl_actor.load_state_dict(ckpt["rl_actor"])
    elite_actor = None
    if ckpt["population"] is not None and ckpt["elite_index"] is not None:
        population = new_actor(args["pop_size"], *actor_spec).to(device)
        population.load_state_dict(ckpt["population"])
        elite_actor = new_actor(1, *actor_spec).to(device)
        copy_member(elite_actor, 0, population, ckpt["elite_index"])
    return rl_actor, elite_actor, critic, args


def evaluate_checkpoint(args: Args) -> dict:
    rl_actor, elite_actor, critic, saved = load_checkpoint(args.evaluate_checkpoint, flag="--evaluate-checkpoint")
    known = {k: v for k, v in saved.items() if k in asdict(Args())}
    saved_args = Args(**{**known, "evaluate_checkpoint": None, "fast_render": args.fast_render})  # its env, image size
    envs = [make_env(saved_args, args.seed + 10_000 + j) for j in range(args.eval_episodes)]
    encode = lambda obs: critic.encoder(obs)
    with torch.no_grad():
        result = {"rl_return": evaluate(rl_actor, encode, envs, "cpu")}
        if elite_actor is not None:
            result["elite_return"] = evaluate(elite_actor, encode, envs, "cpu")
    print("evaluation " + json.dumps(strict_json(result)))
    return result


# ---- diagnostics: the critics' bias (paper Fig. 2 and 4), logging, the NaN guard
@torch.no_grad()
def q_bias(actor: Actor, critic: EnsembleCritic, encode, env, gamma: float, device, generator=None, keep=None):
    """Paper Fig. 2 and 4: mean_k Q_k(s, a) minus the discounted Monte-Carlo return of the current (stochastic)
    policy from each visited (s, a) of one episode. States closer to a time-limit cut than the horizon where
    gamma^h < 0.01 are left out, since their return is truncated (gamma = 1: every state of a cut episode; gamma = 0:
    none); DMC's episodes are shorter than that horizon, so `env` runs on past the time limit and only the first
    `keep` states (a training episode) are measured. The policy's noise comes from `generator`. Returns
    (bias, bias / |mean return|) or None."""
    visited = []
    on_step = lambda ids, obs, next_obs, actions, rewards, terminated, first: visited.append(
        (obs[0], actions[0], rewards[0], terminated[0])
    )
    play_episodes([env], actor_policy(actor, encode, device, deterministic=False, generator=generator), on_step=on_step)
    rewards = np.array([v[2] for v in visited])
    returns, g = np.zeros(len(rewards)), 0.0
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        returns[t] = g
    if visited[-1][3] or gamma == 0.0:
        cut = 0
    else:
        cut = len(rewards) if gamma >= 1.0 else math.ceil(math.log(0.01) / math.log(gamma))
    horizon = min(len(rewards) - cut, keep or len(rewards))
    if horizon <= 0:
        return None
    q = []
    for start in range(0, horizon, 256):  # the critic on at most 256 frame stacks at a time
        rows = visited[start : min(start + 256, horizon)]
        obs = torch.as_tensor(np.stack([v[0] for v in rows]), device=device)
        actions = torch.as_tensor(np.stack([v[1] for v in rows]), dtype=torch.float32, device=device)
        q.append(critic(obs, actions).mean(0).cpu().numpy())
    bias = float(np.mean(np.concatenate(q) - returns[:horizon]))
    return bias, bias / max(abs(float(np.mean(returns[:horizon]))), 1e-6)


def take_update_stats(drq: EnsembleDrQ) -> dict:
    """Means of the update statistics since the last call (logging's host syncs, one per statistic)."""
    out = {key: float(torch.stack(values).mean()) for key, values in drq.stats.items()}
    out["losses/alpha"] = float(drq.log_alpha.detach().exp())
    drq.stats = {}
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
    parse_env_id(args.env_id)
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
    torch.backends.cudnn.benchmark = not args.torch_deterministic  # the fastest conv kernels, when allowed to vary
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

    def __init__(self, run, state, drq: EnsembleDrQ):
        self.run, self.state, self.drq = run, state, drq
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
            self.check(take_update_stats(self.drq))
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

    def __init__(self, args, state, drq, population, eval_envs, learning_starts: int, env):
        self.args, self.state, self.drq, self.population, self.eval_envs = args, state, drq, population, eval_envs
        self.learning_starts, self.device = learning_starts, drq.buffer.device
        self.repeat, self.episode_steps = env.action_repeat, env.episode_steps
        self.bias_generator = torch.Generator(device=self.device).manual_seed(args.seed + 20_000)
        bias_tail = math.ceil(math.log(0.01) / math.log(args.gamma)) if 0 < args.gamma < 1 else 0  # gamma^tail = 1%
        self.bias_env = make_env(args, args.seed + 20_000, extra_agent_steps=bias_tail) if args.bias_eval_freq else None

    def run_due(self, writer: SummaryWriter, final: bool = False) -> None:
        """Evaluation and Q bias, whichever is due at this frame (the evaluation at the end, if not yet made)."""
        args, state, drq, population = self.args, self.state, self.drq, self.population
        final_unrecorded = final and (not state.eval_history or state.eval_history[-1]["frames"] != state.frames)
        if due(state, "eval", args.eval_freq) or final_unrecorded:
            record = {"frames": state.frames, "rl_return": evaluate(drq.actor, drq.encode, self.eval_envs, self.device)}
            if state.elite is not None:
                record["elite_return"] = evaluate(population, drq.encode, self.eval_envs, self.device, members=[state.elite])
                writer.add_scalar("eval/elite_return", record["elite_return"], state.frames)
                writer.add_scalar("eval/elite_beats_rl", float(record["elite_return"] > record["rl_return"]), state.frames)
            record["return"] = state.last_eval = max(record["rl_return"], record.get("elite_return", -math.inf))
            writer.add_scalar("eval/rl_return", record["rl_return"], state.frames)
            writer.add_scalar("eval/return", record["return"], state.frames)  # the max, as ERL-Re2 reports
            state.eval_history.append(record)
        if drq.buffer.size >= self.learning_starts // self.repeat and due(state, "bias", args.bias_eval_freq):
            bias = q_bias(
                drq.actor,
                drq.critic,
                drq.encode,
                self.bias_env,
                args.gamma,
                self.device,
                self.bias_generator,
                keep=self.episode_steps,
            )
            if bias is not None:
                writer.add_scalar("q/bias", bias[0], state.frames)
                writer.add_scalar("q/normalized_bias", bias[1], state.frames)


class RunMachinery:
    """Everything around the algorithm's loop, in four parts that each own their state: `checkpoints` (checkpoint
    and --resume), `guard` (signals and the NaN guard), `logs` (progress and logging), `evaluations` (the evaluation
    and Q-bias schedules); here, what main calls at each point of the loop, and the final summary."""

    def __init__(self, args, run, state, drq, population, distill_optimizer, rng, env, pop_envs, eval_envs, learning_starts):
        self.args, self.run, self.state, self.drq, self.population = args, run, state, drq, population
        self.repeat = env.action_repeat
        say_buffer_size(drq.buffer, args.buffer_size, self.repeat)
        self.evaluations = Evaluations(args, state, drq, population, eval_envs, learning_starts, env)
        bias_env = self.evaluations.bias_env
        self.all_envs = [env, *pop_envs, *eval_envs] + ([bias_env] if bias_env else [])
        frames = drq.buffer.frames  # an observation is `stack` frames on the channel axis
        dims = (drq.buffer.stack * frames.shape[1], *frames.shape[2:]), env.action_low.shape[0]
        models = lambda: model_state(drq, population, state.elite, *dims, args)
        objects = dict(learner=drq, buffer=drq.buffer, population=population, distill_optimizer=distill_optimizer)
        random_sources = (rng, self.evaluations.bias_generator, self.all_envs)
        self.checkpoints = Checkpoints(run, state, objects, random_sources, models)
        self.guard = Guard(run, state, drq)
        self.stop = self.guard.stop
        self.logs = Logs(args, run, state, drq.buffer.device, learning_starts, resumed=run.ckpt is not None)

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
        stats = take_update_stats(self.drq) if self.drq.stats else None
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
            "updates": self.drq.num_updates,
            "learning_sps": learning_sps,
            "final_return": state.last_eval,
            "eval_history": state.eval_history,
            "run_name": self.run.name,
            "action_repeat": self.repeat,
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
