"""CAST-BCQ for many agents with discrete, masked actions (SMAX): no joint action is ever listed.

Ma & Wu, "Learning to Coordinate from Offline Datasets with Uncoordinated
Behavior Policies", AAMAS 2023, Algorithm 1, in the discrete form of
`learners.cast_bcq_discrete` (BCQ's classifier in place of the VAE), rebuilt
for joint-action spaces too large to enumerate (SMAX's 10m_vs_11m: 16^10).
Per agent i: a behavior classifier G_i(a_i | o_i) and an individual value
Q~_i(o_i, .). Shared: joint values Q(s, a; phi^k), k = 1, 2, on the global
state s and the concatenated one-hot actions onehot(a_1) ... onehot(a_N), with
target copies phi'^k. Availability masks (a batch's `action_masks` at s and
`next_action_masks` at s'; ``infos[agent]["action_mask"]`` at execution)
restrict every choice of an action to the available ones.

One update on a batch (s, o, a, r, s', o', done):
  Eq. 3  G_i <- cross-entropy on (o_i, a_i), logits of unavailable actions at -inf
  pi_i(o_i, m_i) = argmax of Q~_i(o_i, .) over the actions that are available (m_i) and
         pass agent i's BCQ threshold G_i(a|o_i) / max_available G_i > tau: the execution policy
  Eq. 10 Q_lam(s, a) = lam * min_k Q(s, a; phi^k) + (1 - lam) * max_k Q(s, a; phi^k)
  Eq. 6  y = r + gamma * (1 - done) * Q_lam'(s', (pi_1(o'_1, m'_1), ..., pi_N(o'_N, m'_N)))
  Eq. 8  Delta_i = 1/M sum_m [ Q_lam(s, (a_i, a^m_-i)) - Q_lam(s, (a^d_i, a^m_-i)) ],
         a_i the dataset action, a^m_-i the partners' actions with a subteam of them
         (drawn from the subsets of the others) masked to their default action a^d
  Eq. 9  Q~_i(o_i, a_i) <- Delta_i (no gradient through Delta_i)
Execution: agent i takes pi_i(o_i, m_i), from its own observation and mask alone.

Departures from the paper, and why:
- Eq. 6's max over candidate joint actions is replaced by the joint action the
  agents' execution policies pick at s' (each agent's masked, BCQ-filtered argmax
  of its own Q~_i). Algorithm 1 line 5 maximises over n sampled joint proposals,
  and `learners.cast_bcq_discrete` over every joint action the BCQ filters pass;
  here that set has up to 17^10 members. The target is then the value of the
  policy the agents will execute, a SARSA-like evaluation of the decentralized
  policy rather than a max over the centralized critic.
- Networks are MLPs on the current observation. The paper's SMAC learners are
  recurrent (pymarl-style agents); SMAX's "unit_list" observation already holds
  every visible unit's health, position, cooldown and last action, and the
  offline batches are flat transitions shared by every learner here, so we
  keep the sampler (and the other learners' MLPs) and leave a recurrent form open.
- Separate weights per agent (one `StackedMLP` member each, evaluated in one
  batched matmul per layer), not the shared network with an agent-id input of
  pymarl's SMAC learners: per-agent G_i and Q~_i are the paper's notation and
  what our other learners do, and the batching already removes the Python loop.
- The joint critic's first layer is written as W_s s + sum_i W_i[a_i] + b (an
  `embedding_bag` sum of one row per agent) instead of a matmul with the
  concatenated one-hots: the same function, N adds per row instead of N x |A|
  multiplications, which is what lets Eq. 8 score 2 N M joint actions per row.

Where the partners' actions in Eq. 8 come from (`partners`), as in
`learners.cast_bcq_discrete`: "joint" (default, the paper's reading: the partners
"follow the joint policy pi", Section 3, Eq. 7): pi(s) is the joint critic's
greedy choice at s, the best under Q_lam(s, .; phi) of `partner_candidates`
joint actions, each agent's part drawn from its behavior model G_i among its
available actions that pass its BCQ threshold, plus the joint action of the
execution policies (so pi(s) is never worse under Q than what the agents would
do; the joint space cannot be listed, so candidates are sampled as Algorithm 1
line 5 samples its proposals), no gradient; "policy": partner j plays its own
execution policy pi_j(o_j, m_j); "data": the dataset's a_j (the release's code).
Subteams are enumerated when the 2^(N-1) subsets of the others number at most
M, else M are drawn per row.

Controls (`controls()`, evaluated beside the policy on the same episodes):
`vae_mode`, every agent's behavior model's most likely available action;
`joint_greedy`, pi(s) at execution (centralized: it reads the global state).

Ablations (flags): csaa=False regresses Q~_i to Q_lam(s, a) (w/o CSAA);
subteams=False keeps only the empty subteam (w/o ST); clipped_double_q=False
uses one joint Q, lam = 1 (w/o CD). The enumerating learner's `joint_support`
and `counterfactual_from_target` options are not carried over (the first needs
a classifier over every joint action).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from learners.cast_bcq_discrete import PARTNERS  # one list of readings for both discrete forms
from learners.common.base import TorchLearner, pick_device
from learners.common.config import build_config
from learners.common.discrete import (
    action_counts,
    available_actions,
    bcq_allowed,
    enumerate_subteams,
    masked_argmax,
    subteam_masks,
    valid_action_mask,
)
from learners.common.encoding import ObservationEncoder, encode, encoded_dim, stack_actions
from learners.common.evaluation import Control
from learners.common.networks import StackedMLP, adam_foreach, soft_update
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class CastBCQManyDiscreteConfig:
    """Our settings (the paper gives none for MLP agents); both presets are these defaults.

    The presets exist so that `ma-offline sweep`, which always passes one, runs
    this learner; they differ only in the training batch they set (TRAIN_PRESETS).
    """

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {}}

    hidden: tuple[int, ...] = (64, 64)  # G_i and Q~_i
    critic_hidden: tuple[int, ...] = (128, 128)  # the joint critic on (s, one-hot joint action): 2 N M rows per sample in Eq. 8
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005  # target soft-update rate
    threshold: float = 0.3  # BCQ: keep actions with G(a|o) / max G > threshold
    lam: float = 0.9  # Eq. 10
    subteam_samples: int = 6  # M; subteams are enumerated when there are at most M of them
    csaa: bool = True  # False: w/o CSAA
    subteams: bool = True  # False: w/o ST
    clipped_double_q: bool = True  # False: w/o CD
    advantage_weighting: bool = False  # the release's clip(exp(Delta_i), 0, 10) weights in Eq. 9
    partners: str = "joint"  # Eq. 8's a_-i: "joint" (pi(s), the paper), "policy" (each partner's own Q~_j) or "data"
    partner_candidates: int = 10  # sampled candidate joint actions for pi(s) ("joint" partners and the joint_greedy control)
    device: str = "cpu"  # "cpu", "cuda" or "auto"

    def __post_init__(self) -> None:
        if self.partners not in PARTNERS:
            raise ValueError(f"partners must be one of {', '.join(map(repr, PARTNERS))}, got {self.partners!r}")
        if self.partner_candidates < 1:
            raise ValueError(f"partner_candidates must be positive, got {self.partner_candidates}")
        if not self.critic_hidden:
            raise ValueError("critic_hidden needs at least one layer (its first layer reads the one-hot actions)")
        if not 0.0 <= self.lam <= 1.0 or self.subteam_samples < 1:
            raise ValueError(f"lam must be in [0, 1] and subteam_samples positive, got {self.lam}, {self.subteam_samples}")


class JointActionCritic(nn.Module):
    """`heads` MLPs Q(s, onehot(a_1), ..., onehot(a_N)), evaluated for many joint actions per state at once.

    The first layer, W [s; onehot(a_1); ...; onehot(a_N)] + b, is computed as
    s W_s + b + sum_i W_i[a_i] (rows of W picked by the actions, summed by
    `embedding_bag`); initialised as `nn.Linear` on the concatenated input.
    """

    def __init__(self, heads: int, state_dim: int, counts: list[int], hidden: tuple[int, ...], generator: torch.Generator):
        super().__init__()
        self.heads, width = heads, hidden[0]
        n_actions = max(counts)
        bound = 1.0 / math.sqrt(state_dim + len(counts) * n_actions)
        self.state_weight = nn.Parameter(torch.empty(state_dim, heads * width).uniform_(-bound, bound, generator=generator))
        self.action_rows = nn.Parameter(torch.empty(len(counts) * n_actions, heads * width).uniform_(-bound, bound, generator=generator))
        self.bias = nn.Parameter(torch.empty(heads * width).uniform_(-bound, bound, generator=generator))
        self.rest = StackedMLP(heads, width, hidden[1:], 1, generator)
        self.register_buffer("offsets", torch.arange(len(counts)) * n_actions)  # agent i's rows start at i * |A|

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """states (B, S), actions (K, B, N) long: K joint actions per state -> values (heads, K, B)."""
        k, b, n = actions.shape
        from_state = torch.addmm(self.bias, states, self.state_weight)  # (B, heads * width)
        from_actions = F.embedding_bag((actions + self.offsets).reshape(k * b, n), self.action_rows, mode="sum")
        hidden = torch.relu(from_actions.view(k, b, -1) + from_state)  # (K, B, heads * width)
        hidden = hidden.view(k * b, self.heads, -1).transpose(0, 1)  # (heads, K * B, width)
        return self.rest(hidden).view(self.heads, k, b)


class CastBCQManyDiscrete(TorchLearner):
    name = "cast-bcq-many"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(CastBCQManyDiscreteConfig, preset, config)
        self.spec, self.agents = spec, list(spec.agents)
        self.device = pick_device(cfg.device)
        self.generator = torch.Generator().manual_seed(seed)
        counts = action_counts(spec)
        self.valid = valid_action_mask(counts, self.device)  # (N, A)
        self.encoder = ObservationEncoder(self.agents, spec.observation_spaces, self.device)
        n, width, hidden = len(self.agents), self.encoder.width, tuple(cfg.hidden)
        self.bc = StackedMLP(n, width, hidden, max(counts), self.generator).to(self.device)
        self.q_individual = StackedMLP(n, width, hidden, max(counts), self.generator).to(self.device)
        heads = 2 if cfg.clipped_double_q else 1
        state_dim = encoded_dim(spec.state_space)
        self.q_joint = JointActionCritic(heads, state_dim, counts, tuple(cfg.critic_hidden), self.generator).to(self.device)
        self.q_joint_target = copy.deepcopy(self.q_joint)
        params = [*self.bc.parameters(), *self.q_individual.parameters(), *self.q_joint.parameters()]
        self.optimizer = adam_foreach(params, cfg.lr)
        self.default = torch.as_tensor(np.array([spec.default_actions[a] for a in self.agents]), device=self.device).long()
        self.own = torch.eye(n, dtype=torch.bool, device=self.device)  # own[i, j]: j is agent i itself
        self.enumerated_subteams = enumerate_subteams(n, cfg.subteam_samples, cfg.subteams, self.device)

    def components(self) -> dict[str, Any]:
        return {
            "bc": self.bc,
            "q_individual": self.q_individual,
            "q_joint": self.q_joint,
            "q_joint_target": self.q_joint_target,
            "optimizer": self.optimizer,
        }

    # --- pieces of the update ------------------------------------------------
    def _states(self, states: Any) -> torch.Tensor:
        return encode(self.spec.state_space, torch.as_tensor(states, device=self.device))

    def _bc_logits(self, obs: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        return self.bc(obs).masked_fill(~available, float("-inf"))

    def _allowed(self, obs: torch.Tensor, available: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """G_i's logits among the available actions, and the available actions that pass the BCQ threshold, (N, B, A) each."""
        logits = self._bc_logits(obs, available)
        return logits, bcq_allowed(logits, self.config.threshold) & available

    def policy_actions(self, obs: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        """(N, batch): every agent's execution policy, argmax of Q~_i over its available actions that pass its BCQ threshold."""
        return masked_argmax(self.q_individual(obs), self._allowed(obs, available)[1])

    def joint_policy(
        self, states: torch.Tensor, obs: torch.Tensor, available: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """pi(s), (N, batch): the best under Q_lam(s, .; phi) of the execution policies' joint action and
        `partner_candidates` joint actions drawn from the agents' behavior models (BCQ-filtered, available);
        drawn with `generator` (default: the training stream's)."""
        n, b, _ = obs.shape
        logits, allowed = self._allowed(obs, available)
        probs = torch.softmax(logits.masked_fill(~allowed, float("-inf")), dim=-1).reshape(n * b, -1)
        k = self.config.partner_candidates
        drawn = torch.multinomial(probs, k, replacement=True, generator=generator or self.generator).view(n, b, k)  # (N, B, K)
        own = masked_argmax(self.q_individual(obs), allowed).unsqueeze(-1)  # (N, B, 1)
        candidates = torch.cat([own, drawn], dim=-1).permute(2, 1, 0)  # (K + 1, B, N)
        best = self.combined(self.q_joint(states, candidates)).argmax(dim=0)  # (B,)
        return candidates[best, torch.arange(b, device=self.device)].T  # (N, B)

    def combined(self, q: torch.Tensor) -> torch.Tensor:
        """Eq. 10 over the heads: (heads, ...) -> (...); one head means lam = 1."""
        lam = self.config.lam
        return lam * q.min(dim=0).values + (1 - lam) * q.max(dim=0).values

    def partner_teams(self, states: torch.Tensor, obs: torch.Tensor, actions: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        """(N, batch, N): the joint action agent i scores in Eq. 8 before masking, its own part its dataset action a_i."""
        n, b = actions.shape
        if self.config.partners == "data":
            return actions.T.unsqueeze(0).expand(n, b, n)
        partners = self.joint_policy(states, obs, available) if self.config.partners == "joint" else self.policy_actions(obs, available)
        return torch.where(self.own.unsqueeze(1), actions.T.unsqueeze(0), partners.T.unsqueeze(0))  # teams[i, :, i] = a_i

    def counterfactual(self, states: torch.Tensor, teams: torch.Tensor) -> torch.Tensor:
        """Eq. 8: Delta_i for every agent, (N, batch), from the states (B, S) and `partner_teams` (N, B, N).

        Every (a_i, a^m_-i) and (a^d_i, a^m_-i) of every agent and subteam, 2 N M joint
        actions per row, is scored in one call of the critic phi.
        """
        n, batch, _ = teams.shape
        masks = subteam_masks(self.enumerated_subteams, n, self.config.subteam_samples, batch, self.generator, self.device)
        default = self.default.view(1, 1, 1, n)
        masked = torch.where(masks, default, teams.unsqueeze(1))  # (N, M, B, N): a^m, agent i's own part kept
        with_default = torch.where(self.own.view(n, 1, 1, n), default, masked)  # (a^d_i, a^m_-i)
        m = masks.shape[1]
        variants = torch.cat([masked, with_default]).reshape(2 * n * m, batch, n)
        q = self.combined(self.q_joint(states, variants)).view(2, n, m, batch)
        return (q[0] - q[1]).mean(dim=1)

    # --- Algorithm 1 -------------------------------------------------------------
    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        cfg = self.config
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)
        states, next_states = self._states(batch.states), self._states(batch.next_states)
        actions = stack_actions(self.agents, batch.actions)  # (N, B)
        n, b = actions.shape
        available = available_actions(self.agents, batch.action_masks, self.valid, b)  # (N, B, A) at s
        next_available = available_actions(self.agents, batch.next_action_masks, self.valid, b)  # at s'

        # Eq. 3 (discrete): behavior cloning of every agent among its available actions
        bc_loss = F.cross_entropy(self._bc_logits(obs, available).reshape(n * b, -1), actions.reshape(-1))

        # Eq. 6 with Eq. 10: the target critics at the joint action the execution policies pick at s'
        with torch.no_grad():
            next_actions = self.policy_actions(next_obs, next_available)  # (N, B)
            next_value = self.combined(self.q_joint_target(next_states, next_actions.T.unsqueeze(0)))[0]
            y = batch.rewards + cfg.gamma * batch.not_done * next_value
        q_taken = self.q_joint(states, actions.T.unsqueeze(0))[:, 0]  # (heads, B)
        joint_loss = F.mse_loss(q_taken, y.expand_as(q_taken), reduction="none").mean(dim=1).sum()

        # Eq. 8 (or the plain joint value, w/o CSAA), then Eq. 9
        with torch.no_grad():
            if cfg.csaa:
                target = self.counterfactual(states, self.partner_teams(states, obs, actions, available))
            else:
                target = self.combined(q_taken).expand(n, b)
            weights = target.exp().clamp(0, 10) if cfg.advantage_weighting else torch.ones_like(target)
        q_ind = self.q_individual(obs).gather(2, actions.unsqueeze(-1)).squeeze(-1)  # (N, B)
        individual_loss = (weights * (q_ind - target) ** 2).mean(dim=1).sum()

        self.optimizer.zero_grad(set_to_none=True)
        (bc_loss + joint_loss + individual_loss).backward()
        self.optimizer.step()
        soft_update(self.q_joint_target, self.q_joint, cfg.tau)
        return {
            "bc_loss": bc_loss.detach(),
            "joint_q_loss": joint_loss.detach(),
            "individual_q_loss": individual_loss.detach(),
            "joint_q_mean": q_taken.mean().detach(),
        }

    # --- decentralized execution ----------------------------------------------
    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], action_masks: Mapping[str, np.ndarray] | None = None) -> dict[str, int]:
        """Agent i: pi_i(o_i, m_i), from o_i and its ``infos[agent]["action_mask"]`` m_i alone (all actions without masks)."""
        obs = self.encoder.stacked({a: np.asarray(observations[a])[None] for a in self.agents})  # (N, 1, W)
        chosen = self.policy_actions(obs, available_actions(self.agents, action_masks, self.valid, 1))[:, 0]
        return self._as_actions(chosen)

    def _as_actions(self, chosen: torch.Tensor) -> dict[str, int]:
        return {agent: int(a) for agent, a in zip(self.agents, chosen.tolist(), strict=True)}

    # --- controls: what the scores would be without Q~, and with the joint critic acting ------------
    def controls(self) -> dict[str, Control]:
        return {"vae_mode": Control(self.behavior_mode_act), "joint_greedy": Control(self.joint_greedy_act)}

    @torch.no_grad()
    def behavior_mode_act(
        self, observations: Mapping[str, np.ndarray], action_masks: Mapping[str, np.ndarray] | None = None
    ) -> dict[str, int]:
        """Every agent's behavior model's most likely available action: no value at all."""
        obs = self.encoder.stacked({a: np.asarray(observations[a])[None] for a in self.agents})
        available = available_actions(self.agents, action_masks, self.valid, 1)
        return self._as_actions(self._bc_logits(obs, available).argmax(dim=-1)[:, 0])

    @torch.no_grad()
    def joint_greedy_act(
        self, observations: Mapping[str, np.ndarray], action_masks: Mapping[str, np.ndarray] | None = None, state: np.ndarray | None = None
    ) -> dict[str, int]:
        """pi(s) at execution: the joint critic's choice (centralized; it reads the global state)."""
        if state is None:
            raise ValueError("joint_greedy reads the global state: call it with state=env.state()")
        obs = self.encoder.stacked({a: np.asarray(observations[a])[None] for a in self.agents})
        available = available_actions(self.agents, action_masks, self.valid, 1)
        draws = torch.Generator().manual_seed(0)  # evaluation never advances the training stream
        return self._as_actions(self.joint_policy(self._states(np.asarray(state)[None]), obs, available, draws)[:, 0])
