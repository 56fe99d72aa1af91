"""CAST-BCQ for discrete actions: counterfactual sample-average approximation with subteam masking.

Ma & Wu, "Learning to Coordinate from Offline Datasets with Uncoordinated
Behavior Policies", AAMAS 2023, Algorithm 1, with discrete BCQ's classifier in
place of the VAE. Per agent i: a behavior-cloning classifier G_i(a_i | o_i)
and an individual value Q~_i(o_i, .). Shared: joint values Q(o, a; phi^k),
k = 1, 2, over every joint action a, with target copies phi'^k.

One update on a batch (o, a, r, o', done):
  Eq. 3  G_i <- cross-entropy on (o_i, a_i)
  Eq. 10 Q_lam(o, a) = lam * min_k Q(o, a; phi^k) + (1 - lam) * max_k Q(o, a; phi^k)
  Eq. 6  y = r + gamma * (1 - done) * max over candidates a' of Q_lam'(o', a'),
         candidates (Algorithm 1 line 5): joint actions whose every part passes
         agent i's BCQ threshold on o'_i
  Eq. 8  Delta_i = 1/M sum_m [ Q_lam(o, (a_i, a^m_-i)) - Q_lam(o, (a^d_i, a^m_-i)) ],
         a_i the dataset action; a^m_-i the partners' actions with a subteam drawn
         from the subsets of the others masked to their default actions a^d
  Eq. 9  Q~_i(o_i, a_i) <- Delta_i (no gradient through Delta_i)
Execution: agent i takes argmax of Q~_i(o_i, .) over the actions passing its threshold.

Where the partners' actions in Eq. 8 come from (`partners`):
  "joint" (default, the paper's reading: "the agents that are not in the
    subteam follow the joint policy pi", Section 3; Eq. 7's a_-i = pi_-i(o_-i),
    "only possible in centralized training"): pi(o) is the joint critic's greedy
    joint action at o, the argmax of Q_lam(o, .) over the same candidate set as
    Eq. 6's (every part passing its agent's BCQ threshold at o_i), read from the
    critic phi that Eq. 8 itself evaluates, no gradient; a^m_-i = pi(o)_-i with
    subteam m at default.
  "policy": partner j acts with its own decentralized execution policy, the
    argmax of Q~_j(o_j, .) over its BCQ candidates (this learner's earlier
    default; it feeds Q~_j back into Delta_i, which is how the grid world's
    "both stay" equilibrium can form).
  "data": the dataset's actions a_-i (the behavior policies), masked the same
    way, as the release's code does; Eq. 8 then scores a_i against the
    uncoordinated behavior partners.

Controls (`controls()`, evaluated beside the policy on the same episodes):
`vae_mode`, every agent's behavior model's most likely action (no Q~ at all);
`joint_greedy`, the joint critic's argmax over the candidate joint actions
(centralized execution: a diagnostic of the critic, not a decentralized policy).
`joint_support=True` departs from Algorithm 1 line 5: a joint behavior
classifier G(a | o) on the joint observation (as centralized BCQ has) keeps the
joint actions with G(a|o) / max G > threshold, and only those are Eq. 6's
candidates; the partners' actions are also taken from them: with "joint",
pi(o) is the best supported joint action; with "policy", agent i's partners
play the supported joint action containing a_i with the largest sum of their
Q~_j (their own policies where none is supported).

`counterfactual_from_target=True` evaluates Eq. 8 on the slowly moving target
critics phi' rather than phi (phi, the default, is our reading of Eq. 8): a
stabilizer tried against the greedy policy's flips.

Ablations (flags, with either `partners`): csaa=False regresses Q~_i to
Q_lam(o, a) (w/o CSAA; no partners are involved); subteams=False keeps only
the empty subteam (w/o ST); clipped_double_q=False uses one joint Q with
lam = 1 (w/o CD).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from learners.common.base import TorchLearner, pick_device
from learners.common.discrete import (
    MAX_JOINT_ACTIONS,
    action_counts,
    bcq_allowed,
    enumerate_subteams,
    masked_argmax,
    masked_max,
    subteam_masks,
    valid_action_mask,
)
from learners.common.encoding import JointActions, ObservationEncoder, stack_actions
from learners.common.evaluation import Control
from learners.common.networks import StackedMLP, adam_foreach, soft_update
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch

PARTNERS = ("joint", "policy", "data")


@dataclass(frozen=True)
class CastBCQDiscreteConfig:
    hidden: tuple[int, ...] = (64, 64)  # every network's hidden layers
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
    partners: str = "joint"  # Eq. 8's a_-i: "joint" (pi(o), the paper), "policy" (each partner's own Q~_j) or "data" (dataset's)
    counterfactual_from_target: bool = False  # True: Eq. 8 reads the target critics phi' instead of phi (a stabilizer)
    joint_support: bool = False  # True: Eq. 6 candidates (and partners) from a joint behavior classifier; not Algorithm 1 line 5
    max_joint_actions: int = MAX_JOINT_ACTIONS  # the joint Q enumerates joint actions; refuse larger spaces
    device: str = "cpu"  # "cpu", "cuda" or "auto"

    def __post_init__(self) -> None:
        if self.partners not in PARTNERS:
            raise ValueError(f"partners must be one of {', '.join(map(repr, PARTNERS))}, got {self.partners!r}")


class CastBCQDiscrete(TorchLearner):
    name = "cast-bcq"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, **config: Any):
        self.config = cfg = CastBCQDiscreteConfig(**config)
        self.spec, self.agents = spec, list(spec.agents)
        self.device = pick_device(cfg.device)
        self.generator = torch.Generator().manual_seed(seed)
        counts = action_counts(spec)
        if math.prod(counts) > cfg.max_joint_actions:  # checked before the table of every joint action is made
            raise ValueError(
                f"{math.prod(counts)} joint actions exceed max_joint_actions={cfg.max_joint_actions}; "
                "learners.cast_bcq_many_discrete never lists joint actions"
            )
        self.joint = JointActions(counts, self.device)
        self.valid = valid_action_mask(counts, self.device)  # (N, A)
        self.encoder = ObservationEncoder(self.agents, spec.observation_spaces, self.device)
        n, width, hidden = len(self.agents), self.encoder.width, tuple(cfg.hidden)
        self.bc = StackedMLP(n, width, hidden, max(counts), self.generator).to(self.device)
        self.q_individual = StackedMLP(n, width, hidden, max(counts), self.generator).to(self.device)
        heads = 2 if cfg.clipped_double_q else 1
        # Q(o, a) takes the joint action as input (one-hot per agent), so that values of joint
        # actions the data never shows at o are filled in from each agent's part (Eq. 8 reads them).
        self.joint_action_codes = torch.cat(
            [F.one_hot(self.joint.table[:, i], max(counts)).float() for i in range(len(self.agents))], dim=1
        )  # (J, N * A)
        in_dim = self.encoder.joint_width + self.joint_action_codes.shape[1]
        self.q_joint = StackedMLP(heads, in_dim, hidden, 1, self.generator).to(self.device)
        self.q_joint_target = copy.deepcopy(self.q_joint)
        # joint_support: G(a | o) over the joint actions, centralized BCQ's classifier
        self.joint_bc = (
            StackedMLP(1, self.encoder.joint_width, hidden, self.joint.size, self.generator).to(self.device) if cfg.joint_support else None
        )
        params = [*self.bc.parameters(), *self.q_individual.parameters(), *self.q_joint.parameters()]
        if self.joint_bc is not None:
            params += [*self.joint_bc.parameters()]
        self.optimizer = adam_foreach(params, cfg.lr)
        self.default = torch.as_tensor(np.array([spec.default_actions[a] for a in self.agents]), device=self.device).long()
        self.own = torch.eye(n, dtype=torch.bool, device=self.device)  # own[i, j]: j is agent i itself
        self.enumerated_subteams = enumerate_subteams(n, cfg.subteam_samples, cfg.subteams, self.device)

    def components(self) -> dict[str, Any]:
        parts = {
            "bc": self.bc,
            "q_individual": self.q_individual,
            "q_joint": self.q_joint,
            "q_joint_target": self.q_joint_target,
            "optimizer": self.optimizer,
        }
        if self.joint_bc is not None:
            parts["joint_bc"] = self.joint_bc
        return parts

    # --- pieces of the update ------------------------------------------------
    def _bc_logits(self, stacked_obs: torch.Tensor) -> torch.Tensor:
        return self.bc(stacked_obs).masked_fill(~self.valid.unsqueeze(1), float("-inf"))

    def _allowed(self, stacked_obs: torch.Tensor, bc_logits: torch.Tensor | None = None) -> torch.Tensor:
        """(N, batch, A): every agent's BCQ candidates at o_i; `bc_logits`, `_bc_logits(stacked_obs)` where already computed."""
        logits = self._bc_logits(stacked_obs) if bc_logits is None else bc_logits
        return bcq_allowed(logits, self.config.threshold) & self.valid.unsqueeze(1)

    def _joint_allowed(self, joint_obs: torch.Tensor) -> torch.Tensor:
        """(batch, J): joint actions the joint classifier supports at o (joint_support=True)."""
        return bcq_allowed(self.joint_bc(joint_obs.unsqueeze(0))[0], self.config.threshold)

    def policy_actions(
        self, stacked_obs: torch.Tensor, q_individual: torch.Tensor | None = None, allowed: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(N, batch): every agent's current execution policy, argmax of Q~_i over its BCQ candidates.

        `q_individual` (N, batch, A) and `allowed` (`_allowed`): those of `stacked_obs`, where the caller has them already.
        """
        q = self.q_individual(stacked_obs) if q_individual is None else q_individual
        return masked_argmax(q, self._allowed(stacked_obs) if allowed is None else allowed)

    def joint_values(self, network: StackedMLP, joint_obs: torch.Tensor) -> torch.Tensor:
        """Q(o, a) for every joint action a: (heads, batch, J), one batched forward pass."""
        b, j = joint_obs.shape[0], self.joint.size
        rows = torch.cat([joint_obs.unsqueeze(1).expand(b, j, -1), self.joint_action_codes.unsqueeze(0).expand(b, j, -1)], dim=-1)
        return network(rows.reshape(b * j, -1)).view(-1, b, j)

    def combined(self, q: torch.Tensor) -> torch.Tensor:
        """Eq. 10 over the heads: (heads, batch, J) -> (batch, J); one head means lam = 1."""
        lam = self.config.lam
        return lam * q.min(dim=0).values + (1 - lam) * q.max(dim=0).values

    def _subteam_masks(self, batch: int) -> torch.Tensor:
        """(N, M, batch, N): which of agent i's teammates are masked to the default action."""
        n, m = len(self.agents), self.config.subteam_samples
        return subteam_masks(self.enumerated_subteams, n, m, batch, self.generator, self.device)

    def candidates(self, stacked_obs: torch.Tensor, joint_obs: torch.Tensor, allowed: torch.Tensor | None = None) -> torch.Tensor:
        """(batch, J): Eq. 6's candidate joint actions at o (every part passing its BCQ threshold, or the joint support).

        `allowed`: `_allowed(stacked_obs)`, where the caller has it already.
        """
        if self.joint_bc is not None:
            return self._joint_allowed(joint_obs)
        return self.joint.allowed(self._allowed(stacked_obs) if allowed is None else allowed)

    def joint_policy(self, q: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """pi(o), (batch, N): the best of the `candidates` (batch, J) under the joint values `q` (batch, J)."""
        return self.joint.table[masked_argmax(q, candidates)]

    def partner_teams(
        self,
        stacked_obs: torch.Tensor,
        actions: torch.Tensor,
        supported: torch.Tensor | None = None,
        joint_policy: torch.Tensor | None = None,
        q_individual: torch.Tensor | None = None,
        allowed: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(N, batch, N): the joint action agent i scores in Eq. 8 before masking, its own part its dataset action.

        partners="data": the dataset's joint action for every i. partners="joint":
        `joint_policy` (batch, N), pi(o) from `joint_policy()`, with a_i in place of
        agent i's part. partners="policy": partner j's part is its current policy's
        action at o_j (`policy_actions`); with `supported` (batch, J), agent i's
        partners play the supported joint action containing a_i with the largest sum
        of their Q~_j, or their policies where the support holds no joint action containing a_i.
        `q_individual` (N, batch, A) and `allowed`: Q~ and `_allowed` at `stacked_obs`, where the caller has them already.
        """
        n, b = actions.shape
        data = actions.T.unsqueeze(0).expand(n, b, n)
        if self.config.partners == "data":
            return data
        if self.config.partners == "joint":
            return torch.where(self.own.unsqueeze(1), data, joint_policy.unsqueeze(0))  # teams[i, :, i] = a_i
        q_ind = self.q_individual(stacked_obs) if q_individual is None else q_individual  # (N, B, A)
        teams = self.policy_actions(stacked_obs, q_ind, allowed).T.unsqueeze(0).expand(n, b, n).clone()
        teams[self.own.unsqueeze(1).expand(n, b, n)] = actions.reshape(-1)  # teams[i, :, i] = a_i
        if supported is None:
            return teams
        table = self.joint.table  # (J, N)
        at_joint = q_ind.gather(2, table.T.unsqueeze(1).expand(n, b, -1))  # (N, B, J): Q~_k at joint action j's part k
        partners_value = at_joint.sum(dim=0, keepdim=True) - at_joint  # (N, B, J): sum over k != i
        contains_own = table.T.unsqueeze(1) == actions.unsqueeze(-1)  # (N, B, J): joint action j has a_i
        candidates = contains_own & supported.unsqueeze(0)
        best = table[masked_argmax(partners_value, candidates)]  # (N, B, N)
        return torch.where(candidates.any(dim=-1, keepdim=True), best, teams)

    def counterfactual(self, q: torch.Tensor, teams: torch.Tensor) -> torch.Tensor:
        """Eq. 8: Delta_i for every agent, (N, batch), from joint values q (batch, J) and `partner_teams` (N, batch, N)."""
        n, batch, _ = teams.shape
        masks = self._subteam_masks(batch)  # (N, M, B, N)
        masked = torch.where(masks, self.default.view(1, 1, 1, n), teams.unsqueeze(1))  # a^m, agent i's own part kept
        with_default = torch.where(self.own.view(n, 1, 1, n), self.default.view(1, 1, 1, n), masked)  # (a^d_i, a^m_-i)
        q_rows = q.view(1, 1, batch, -1).expand(n, masks.shape[1], batch, -1)
        own_value = q_rows.gather(3, self.joint.index(masked).unsqueeze(-1)).squeeze(-1)
        default_value = q_rows.gather(3, self.joint.index(with_default).unsqueeze(-1)).squeeze(-1)
        return (own_value - default_value).mean(dim=1)

    # --- Algorithm 1 -------------------------------------------------------------
    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        cfg = self.config
        obs, joint_obs = self.encoder.views(batch.observations)
        next_obs, joint_next_obs = self.encoder.views(batch.next_observations)
        actions = stack_actions(self.agents, batch.actions)  # (N, B)
        joint_action = self.joint.index(actions.T)  # (B,)
        n, b = actions.shape

        # Eq. 3 (discrete): behavior cloning of every agent (and of the joint action, joint_support)
        bc_logits = self._bc_logits(obs)  # also the BCQ candidates at o below (the same values, computed once)
        bc_loss = F.cross_entropy(bc_logits.reshape(n * b, -1), actions.reshape(-1))
        if self.joint_bc is not None:
            bc_loss = bc_loss + F.cross_entropy(self.joint_bc(joint_obs.unsqueeze(0))[0], joint_action)

        # Eq. 6 with Eq. 10: target over the candidate joint actions at o'
        with torch.no_grad():
            candidates = self.candidates(next_obs, joint_next_obs)  # (B, J)
            next_value = masked_max(self.combined(self.joint_values(self.q_joint_target, joint_next_obs)), candidates)
            y = batch.rewards + cfg.gamma * batch.not_done * next_value
        q_all = self.joint_values(self.q_joint, joint_obs)  # (heads, B, J)
        q_taken = q_all.gather(2, joint_action.view(1, b, 1).expand(q_all.shape[0], b, 1)).squeeze(-1)
        joint_loss = F.mse_loss(q_taken, y.expand_as(q_taken), reduction="none").mean(dim=1).sum()
        q_ind_all = self.q_individual(obs)  # (N, B, A); with partners="policy" also the partners' policies, detached

        # Eq. 8 (or the plain joint value, w/o CSAA), then Eq. 9
        with torch.no_grad():
            q_now = self.combined(self.joint_values(self.q_joint_target, joint_obs) if cfg.counterfactual_from_target else q_all)
            if cfg.csaa:
                allowed = self._allowed(obs, bc_logits.detach())
                here = self.candidates(obs, joint_obs, allowed)  # (B, J)
                supported = here if self.joint_bc is not None else None
                greedy = self.joint_policy(q_now, here) if cfg.partners == "joint" else None
                teams = self.partner_teams(obs, actions, supported, greedy, q_ind_all.detach(), allowed)
                target = self.counterfactual(q_now, teams)
            else:
                target = q_now.gather(1, joint_action.unsqueeze(1)).squeeze(1).expand(n, b)
            weights = target.exp().clamp(0, 10) if cfg.advantage_weighting else torch.ones_like(target)
        q_ind = q_ind_all.gather(2, actions.unsqueeze(-1)).squeeze(-1)  # (N, B)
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
    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        """Agent i: argmax of Q~_i(o_i, .) over its BCQ candidates; uses o_i alone."""
        obs = self.encoder.stacked({a: np.asarray(observations[a])[None] for a in self.agents})  # (N, 1, W)
        chosen = masked_argmax(self.q_individual(obs), self._allowed(obs))[:, 0]
        return self._as_actions(chosen)

    def _as_actions(self, chosen: torch.Tensor) -> dict[str, int]:
        return {agent: int(a) for agent, a in zip(self.agents, chosen.tolist(), strict=True)}

    # --- controls: what the scores would be without Q~, and with the joint critic acting ------------
    def controls(self) -> dict[str, Control]:
        return {"vae_mode": Control(self.behavior_mode_act), "joint_greedy": Control(self.joint_greedy_act)}

    @torch.no_grad()
    def behavior_mode_act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        """Every agent's behavior model's most likely action at o_i: no value at all."""
        obs = self.encoder.stacked({a: np.asarray(observations[a])[None] for a in self.agents})
        return self._as_actions(self._bc_logits(obs).argmax(dim=-1)[:, 0])

    @torch.no_grad()
    def joint_greedy_act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        """pi(o): the joint critic's best candidate joint action at the joint observation (centralized)."""
        obs, joint_obs = self.encoder.views({a: np.asarray(observations[a])[None] for a in self.agents})
        greedy = self.joint_policy(self.combined(self.joint_values(self.q_joint, joint_obs)), self.candidates(obs, joint_obs))
        return self._as_actions(greedy[0])
