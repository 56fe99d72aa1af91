"""CAST-BCQ for continuous actions: counterfactual sample-average approximation with subteam masking.

Ma & Wu, "Learning to Coordinate from Offline Datasets with Uncoordinated
Behavior Policies", AAMAS 2023, Algorithm 1 with BCQ's continuous-action models.
Per agent i: a conditional VAE G_i(a_i | o_i), a perturbation model xi_i
(with a target copy) and twin individual values Q~_i(o_i, a_i). Shared by the
team: ONE pair of joint critics Q(o, a; phi^k), k = 1, 2, over the joint
observation and joint action, with target copies phi'^k.

One update on a batch (o, a, r, o', done), the same rows for every agent:
  Eq. 3  G_i <- reconstruction + kl_weight * KL on (o_i, a_i)
  Eq. 10 Q_lam(o, a) = lam * min_k Q(o, a; phi^k) + (1 - lam) * max_k Q(o, a; phi^k)
  Eq. 6  y = r + gamma * (1 - done) * max_j Q_lam'(o', a'_j), n candidate joint actions
         a'_j = (xi'_i(o'_i, G_i sample))_i, every agent sampling its own VAE
         Q(o, a; phi^k) <- y
  Eq. 8  Delta_i = 1/M sum_m [ Q_lam(o, (a_i, a^m_-i)) - Q_lam(o, (a^d_i, a^m_-i)) ],
         a_i agent i's dataset action, a^m_-i the others' actions (`partners`, below)
         with subteam m of them set to the default action a^d (zero vector); every
         subteam of the others enumerated (the exact expectation that sampling
         estimates) whenever that takes no more joint values than sampling does
         (2 N M), else M drawn uniformly per agent and row
  Eq. 9  Q~^k_i(o_i, a_i) <- Delta_i (no gradient through Delta_i); optionally weighted
         by clip(exp(Delta_i), 0, 10) (the release's weighting, off by default)
  actor  xi_i <- maximize Q~^1_i(o_i, xi_i(o_i, a~)), a~ ~ G_i(o_i): the value agent i
         acts on (the paper leaves the actor's objective unstated; BCQ uses its first critic)
  soft updates of phi' and xi'
Execution, agent i on o_i alone: n candidates xi_i(o_i, G_i sample), argmax of Q~^1_i.

Partners (`partners`), where a^m_-i comes from (Eq. 8, Algorithm 1 lines 9-11):
- "joint" (default, the paper's reading: "the agents that are not in the subteam
  st follow the joint policy pi", Section 3; Eq. 7's a_-i = pi_-i(o_-i), "only
  possible in centralized training"): pi(o) is Eq. 6's selection taken at o, the
  best under Q_lam(o, .; phi) of `partner_candidates` candidate joint actions, each
  agent's part a perturbed sample of its own VAE (xi_i(o_i, G_i sample)), no
  gradient; a^m_-i = pi(o)_-i with subteam m at default;
- "policy": agent j's action is its own decentralized execution policy at o_j, the
  best under Q~^1_j of `partner_candidates` perturbed samples of G_j(o_j) (the
  `act` rule, with fewer candidates), no gradient (this learner's earlier default;
  it feeds Q~_j back into Delta_i);
- "data": the dataset's a_-i, as the release's code does (lines 9-11 read with
  the batch's joint action as the partners' sample).
Both "joint" and "policy" decode `partner_candidates` more VAE samples per row at
o (in the same decoder call as Eq. 6's); "joint" scores them with the joint critic
(`partner_candidates` more joint rows per sample), "policy" with the Q~_j.

Controls (`controls()`, evaluated beside the policy on the same episodes):
`vae_mode`, every agent decodes its VAE at z = 0, no perturbation and no Q~
choice (what the actions would be if Q~_i chose nothing); `joint_greedy`, the
joint critic's best of `act_candidates` candidate joint actions (centralized
execution, a diagnostic of the critic, not a decentralized policy).

`observations="state"`: every agent's networks read the global state instead of
o_i (the release's CAST-BCQ and MABCQ scripts), and so does the joint critic
(one copy of the state per agent); execution then needs the state.

Where the release's code and its text (or comments) disagree, the defaults (the
"paper" preset) take the code's value: the decode-time latent clip is 0.05
(its comment and BCQ say 0.5, which this learner used before).

With enumerated subteams Eq. 8 is a fixed linear map of joint values, each
joint action (which agents are at default, which act as in the data, which as
their policy) evaluated once, whatever number of agents' sums it enters: with
data partners the 2^N values Q_lam(o, a^S), S the agents at default, give
Delta_i = 2^-(N-1) * sum_S (-1)^[i in S] Q_lam(o, a^S); with policy partners
N 2^(N-1) + 2^N - 1 values.

Ablations (flags): csaa=False regresses Q~_i to Q_lam(o, a) (w/o CSAA);
subteams=False keeps only the empty subteam (w/o ST); clipped_double_q=False
uses one joint Q with lam = 1 (w/o CD).

One backward pass per update: the losses are summed, and the actor's loss runs
through Q~_i with detached weights (`frozen=True`) and through detached VAE
samples, so no network gets gradients it does not use. The per-agent networks of
all agents run as one batched matmul per layer (`StackedMLP`).
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import TorchLearner, acting_inputs, network_inputs, setup_continuous
from learners.common.bcq import StackedPerturbation, StackedVAE
from learners.common.config import CPU_NETWORKS, build_config
from learners.common.evaluation import Control
from learners.common.networks import AMX_WIDTH, StackedMLP, adam, soft_update
from learners.common.precision import autocast
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch

PARTNERS = ("joint", "policy", "data")
JointValue = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (rows, joint obs), (rows, joint action) -> (rows,)


@dataclass(frozen=True)
class CastBCQContinuousConfig:
    """Defaults are the release's MuJoCo hyperparameters (the "paper" preset)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": dict(CPU_NETWORKS)}

    vae_hidden: tuple[int, ...] = (750, 750)  # encoder and decoder hidden layers
    latent_dim: int | None = None  # None: 2 x the action dimension (the widest agent's)
    kl_weight: float = 0.5
    log_std_min: float = -4.0  # VAE log-std clamp
    log_std_max: float = 15.0
    # sampled latents clipped to [-clip, clip] at decode time: the release's code uses 0.05, its comment
    # says 0.5 (BCQ's value, which this learner used before); the code's value is the paper preset's
    latent_clip: float = 0.05
    actor_hidden: tuple[int, ...] = (400, 300)  # perturbation model
    phi: float = 0.001  # perturbation range, times half the action range (BCQ's default is 0.05)
    critic_hidden: tuple[int, ...] = (400, 300)  # joint critics and individual values Q~_i
    lr: float = 1e-3  # every network
    gamma: float = 0.99
    tau: float = 0.005  # target soft-update rate
    lam: float = 0.9  # Eq. 10
    target_candidates: int = 10  # n in Eq. 6
    act_candidates: int = 100  # n at execution
    subteam_samples: int = 6  # M; subteams are enumerated where that needs no more joint values than 2 N M samples
    partners: str = "joint"  # a^m_-i in Eq. 8: "joint" (pi(o), the paper), "policy" (each partner's own Q~_j) or "data"
    partner_candidates: int = 10  # candidates at o for the partners' actions: joint actions ("joint"), per partner ("policy")
    observations: str = "own"  # what every agent's networks read: "own" (o_i) or "state" (the global state, the release's)
    csaa: bool = True  # False: w/o CSAA
    subteams: bool = True  # False: w/o ST
    clipped_double_q: bool = True  # False: w/o CD
    advantage_weighting: bool = False  # the release's clip(exp(Delta_i), 0, 10) weights in Eq. 9
    bf16: bool | None = None  # bf16 autocast; None: where the hardware has fast bf16
    device: str = "auto"  # "auto" (CUDA when present), "cpu" or "cuda"

    def __post_init__(self) -> None:
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lam must be in [0, 1], got {self.lam}")
        if self.partners not in PARTNERS:
            raise ValueError(f"partners must be one of {', '.join(map(repr, PARTNERS))}, got {self.partners!r}")
        for name in ("target_candidates", "act_candidates", "subteam_samples", "partner_candidates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.phi < 0 or self.lr <= 0:
            raise ValueError(f"phi must be >= 0 and lr > 0, got phi={self.phi}, lr={self.lr}")


class CastBCQContinuous(TorchLearner):
    name = "cast-bcq"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(CastBCQContinuousConfig, preset, config)
        init = setup_continuous(self, spec, seed, cfg)
        n, width, act_width = len(self.agents), self.encoder.width, self.actions.width
        low, high = self.actions.low.cpu(), self.actions.high.cpu()
        self.latent_dim = cfg.latent_dim or 2 * act_width
        self.vae = StackedVAE(
            n, width, low, high, tuple(cfg.vae_hidden), self.latent_dim,
            log_std_range=(cfg.log_std_min, cfg.log_std_max), latent_clip=cfg.latent_clip,
            execution_samples=cfg.act_candidates, generator=init,
        ).to(self.device)  # fmt: skip
        self.perturb = StackedPerturbation(n, width, low, high, tuple(cfg.actor_hidden), cfg.phi, init).to(self.device)
        self.perturb_target = copy.deepcopy(self.perturb)
        heads = 2 if cfg.clipped_double_q else 1
        joint_in = self.encoder.joint_width + self.actions.joint_width
        hidden = tuple(cfg.critic_hidden)
        self.q_joint = StackedMLP(heads, joint_in, hidden, 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        self.q_joint_target = copy.deepcopy(self.q_joint)
        # twin Q~_i, head-major: member k * N + i is head k of agent i
        self.q_individual = StackedMLP(2 * n, width + act_width, hidden, 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        params = [*self.vae.parameters(), *self.perturb.parameters(), *self.q_joint.parameters(), *self.q_individual.parameters()]
        self.optimizer = adam(params, cfg.lr)
        defaults = [np.asarray(spec.default_actions[a], dtype=np.float32).reshape(-1) for a in self.agents]
        self.default = self.actions.stacked({a: d[None] for a, d in zip(self.agents, defaults, strict=True)})[:, 0]  # (N, W)
        self.own = torch.eye(n, dtype=torch.bool, device=self.device)  # own[i, j]: j is agent i itself
        self.enumerated = self._enumerate_variants(n)
        self.partners_at_o = cfg.partners != "data" and cfg.csaa  # Eq. 8's partners act at o: decode candidates there

    def components(self) -> dict[str, Any]:
        return {
            "vae": self.vae,
            "perturb": self.perturb,
            "perturb_target": self.perturb_target,
            "q_joint": self.q_joint,
            "q_joint_target": self.q_joint_target,
            "q_individual": self.q_individual,
            "optimizer": self.optimizer,
        }

    # --- Eq. 10 and the joint critic's input -------------------------------------
    def combined(self, q: torch.Tensor) -> torch.Tensor:
        """Eq. 10 over the heads: (heads, rows, 1) -> (rows,); one head means lam = 1."""
        lam = self.config.lam
        return (lam * q.min(dim=0).values + (1 - lam) * q.max(dim=0).values).squeeze(-1)

    def _joint_value(self, network: StackedMLP) -> JointValue:
        return lambda joint_obs, joint_action: self.combined(network(torch.cat([joint_obs, joint_action], dim=-1)))

    # --- Eq. 8 -------------------------------------------------------------------
    def _enumerate_variants(self, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """Eq. 8 with every subteam listed, as (masks (V, 1, N), own (V, 1, N), coefficients (N, V)), or None to sample.

        A variant is a joint action: agent j at default where masks[v, 0, j], else its
        dataset action where own[v, 0, j], else its partner-policy action. Agent i's
        terms are (a_i, a^S_-i) and (a^d_i, a^S_-i) over subteams S of the others, with
        weight +-1 / (number of subteams); equal joint actions are merged, so with
        data partners only the 2^N sets of agents at default remain.
        """
        cfg, data = self.config, self.config.partners == "data"
        subteams = list(itertools.product([False, True], repeat=n)) if cfg.subteams else [(False,) * n]
        weights: dict[tuple[tuple[bool, ...], tuple[bool, ...]], list[float]] = {}
        for i in range(n):
            others = [s for s in subteams if not s[i]]
            for s in others:
                for at_default, sign in ((False, 1.0), (True, -1.0)):
                    mask = tuple(m or (j == i and at_default) for j, m in enumerate(s))
                    own = tuple((data or j == i) and not mask[j] for j in range(n))
                    weights.setdefault((mask, own), [0.0] * n)[i] += sign / len(others)
        if len(weights) > 2 * n * cfg.subteam_samples and cfg.subteams:
            return None
        masks, own = (torch.tensor([key[k] for key in weights]).unsqueeze(1).to(self.device) for k in (0, 1))
        return masks, own, torch.tensor(list(weights.values())).T.to(self.device)

    def _sampled_variants(self, batch: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(V = 2 N M, batch, N) masks, M uniform subteams per agent and row, own (V, 1, N) and coefficients (N, V)."""
        n, m = len(self.agents), self.config.subteam_samples
        coins = torch.rand(n, m, batch, n, generator=self.generator, device=self.device) < 0.5
        subteam = coins & ~self.own.view(n, 1, 1, n)  # agent i's teammates at default
        masks = torch.stack([subteam, subteam | self.own.view(n, 1, 1, n)], dim=1)  # (N, 2, M, B, N): (a_i, .), (a^d_i, .)
        own = self.own.view(n, 1, 1, 1, n) | (self.config.partners == "data")  # agent i's own dataset action in its variants
        sign = torch.tensor([1.0, -1.0], device=self.device).view(1, 2, 1) / m
        coeff = torch.kron(torch.eye(n, device=self.device), sign.expand(1, 2, m).reshape(1, 2 * m))  # (N, N * 2M)
        return masks.reshape(n * 2 * m, batch, n), own.expand(n, 2, m, 1, n).reshape(n * 2 * m, 1, n), coeff

    def counterfactual(
        self, joint_value: JointValue, joint_obs: torch.Tensor, actions: torch.Tensor, partners: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Eq. 8: Delta_i for every agent, (N, batch), from joint observations (batch, J_o), dataset actions
        (N, batch, W) and the partners' actions (N, batch, W; None: the dataset's), all variants in one call."""
        n, batch, width = actions.shape
        masks, own, coeff = self.enumerated if self.enumerated is not None else self._sampled_variants(batch)
        v = masks.shape[0]
        team = actions.transpose(0, 1).unsqueeze(0)  # (1, B, N, W)
        if partners is not None:
            team = torch.where(own.unsqueeze(-1), team, partners.transpose(0, 1).unsqueeze(0))
        variants = torch.where(masks.unsqueeze(-1), self.default.view(1, 1, n, width), team)  # (V, B, N, W)
        values = joint_value(joint_obs.repeat(v, 1), self.actions.joint(variants).reshape(v * batch, -1))
        with torch.autocast(values.device.type, enabled=False):  # differences of values need float32, not bf16
            return coeff @ values.view(v, batch).float()

    # --- Algorithm 1 -------------------------------------------------------------
    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        cfg = self.config
        batch = network_inputs(batch, cfg.observations)
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)  # (N, B, W_o)
        joint_obs, joint_next_obs = self.encoder.joint(batch.observations), self.encoder.joint(batch.next_observations)
        actions = self.actions.stacked(batch.actions)  # (N, B, W)
        n, b, _ = actions.shape
        k, kp = cfg.target_candidates, cfg.partner_candidates if self.partners_at_o else 1
        with autocast(self.device, self.bf16):
            # Eq. 3: every agent's VAE
            noise = torch.randn(n, b, self.latent_dim, generator=self.generator, device=self.device)
            vae_loss = self.vae.loss(obs, actions, noise, self.actions.dim_counts, cfg.kl_weight)

            with torch.no_grad():
                # one decoder pass: k candidates at every o' (Eq. 6) and kp at every o (the partners'; the first
                # is the actor's proposal)
                next_rows, obs_rows = next_obs.repeat_interleave(k, dim=1), obs.repeat_interleave(kp, dim=1)  # (N, B k, W_o)
                rows = torch.cat([next_rows, obs_rows], dim=1)
                proposals = self.vae.decode(rows, self.vae.prior(n, rows.shape[1], self.generator))
                candidates = self.perturb_target(next_rows, proposals[:, : b * k])
                here = proposals[:, b * k :].view(n, b, kp, -1)
                partners = None
                if self.partners_at_o and cfg.partners == "joint":
                    partners = self._joint_greedy(
                        self._joint_value(self.q_joint), joint_obs, self.perturb(obs_rows, here.flatten(1, 2)), kp
                    )
                elif self.partners_at_o:
                    partners = self._policy_actions(obs_rows, here)
                # Eq. 6 with Eq. 10: the best of the k candidate joint actions under the target critics
                next_value = self._joint_value(self.q_joint_target)(
                    joint_next_obs.repeat_interleave(k, dim=0), self.actions.joint(candidates.transpose(0, 1))
                )
                y = batch.rewards + cfg.gamma * batch.not_done * next_value.view(b, k).max(dim=1).values
            q = self.q_joint(torch.cat([joint_obs, self.actions.joint(actions.transpose(0, 1))], dim=-1)).squeeze(-1)  # (heads, B)
            joint_loss = (q - y).square().mean(dim=1).sum()

            # Eq. 8 (or the plain joint value, w/o CSAA), then Eq. 9
            with torch.no_grad():
                if cfg.csaa:
                    target = self.counterfactual(self._joint_value(self.q_joint), joint_obs, actions, partners)
                else:
                    target = self.combined(q.unsqueeze(-1)).expand(n, b)
                weights = target.exp().clamp(0, 10) if cfg.advantage_weighting else None
            own_inputs = torch.cat([obs, actions], dim=-1)
            q_ind = self.q_individual(own_inputs.repeat(2, 1, 1)).view(2, n, b)
            errors = (q_ind - target).square()
            individual_loss = (errors if weights is None else weights * errors).mean(dim=-1).sum()

            # actor: each agent's perturbation raises its own Q~^1_i (weights frozen)
            perturbed = self.perturb(obs, here[:, :, 0])
            actor_value = self.q_individual(torch.cat([obs, perturbed], dim=-1), members=slice(0, n), frozen=True)
            actor_loss = -actor_value.mean(dim=1).sum()

        self.optimizer.zero_grad(set_to_none=True)
        (vae_loss + joint_loss + individual_loss + actor_loss).backward()
        self.optimizer.step()
        soft_update(self.q_joint_target, self.q_joint, cfg.tau)
        soft_update(self.perturb_target, self.perturb, cfg.tau)
        return {
            "vae_loss": vae_loss.detach(),
            "joint_q_loss": joint_loss.detach(),
            "individual_q_loss": individual_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "joint_q_mean": q.mean().detach(),
            "individual_target_mean": target.mean(),
        }

    def _joint_greedy(self, joint_value: JointValue, joint_obs: torch.Tensor, options: torch.Tensor, kp: int) -> torch.Tensor:
        """pi(o), (N, B, W): the best under `joint_value` of the kp candidate joint actions `options` (N, B kp, W) at every o."""
        n, rows, width = options.shape
        b = rows // kp
        values = joint_value(joint_obs.repeat_interleave(kp, dim=0), self.actions.joint(options.transpose(0, 1))).view(b, kp)
        best = values.argmax(dim=1)  # (B,)
        return options.view(n, b, kp, width)[:, torch.arange(b, device=options.device), best]

    def _policy_actions(self, obs_rows: torch.Tensor, proposals: torch.Tensor) -> torch.Tensor:
        """Each agent's execution policy at its o_i: the best of the perturbed `proposals` (N, B, kp, W) under Q~^1_i."""
        n, b, kp, width = proposals.shape
        options = self.perturb(obs_rows, proposals.reshape(n, b * kp, width))
        values = self.q_individual(torch.cat([obs_rows, options], dim=-1), members=slice(0, n)).view(n, b, kp)
        best = values.argmax(dim=-1)  # (N, B)
        return options.view(n, b, kp, width).gather(2, best.view(n, b, 1, 1).expand(n, b, 1, width)).squeeze(2)

    # --- decentralized execution ----------------------------------------------
    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Agent i: the best of n perturbed samples of G_i(o_i) under Q~^1_i(o_i, .); uses o_i alone (the state with
        observations="state")."""
        n, k = len(self.agents), self.config.act_candidates
        obs = self._one_step(observations, state).expand(n, k, -1)
        with autocast(self.device, self.bf16):
            candidates = self.perturb(obs, self.vae.decode(obs, self.vae.execution_latents))
            values = self.q_individual(torch.cat([obs, candidates], dim=-1), members=slice(0, n)).squeeze(-1)  # (N, k)
        best = candidates[torch.arange(n, device=self.device), values.argmax(dim=1)]  # (N, W)
        return self._as_actions(best)

    def _one_step(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None) -> torch.Tensor:
        """(N, 1, W_o): one step's inputs of every agent's networks."""
        inputs = acting_inputs(observations, state, self.config.observations)
        return self.encoder.stacked({a: np.asarray(inputs[a])[None] for a in self.agents})

    def _as_actions(self, per_agent: torch.Tensor) -> dict[str, np.ndarray]:
        return {agent: a.cpu().numpy() for agent, a in self.actions.split(per_agent).items()}

    # --- controls: what the scores would be without Q~, and with the joint critic acting ------------
    def controls(self) -> dict[str, Control]:
        return {"vae_mode": Control(self.vae_mode_act), "joint_greedy": Control(self.joint_greedy_act)}

    @torch.no_grad()
    def vae_mode_act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Every agent decodes its VAE at z = 0: no perturbation, no choice by Q~_i."""
        obs = self._one_step(observations, state)
        with autocast(self.device, self.bf16):
            mode = self.vae.decode(obs, torch.zeros(len(self.agents), 1, self.latent_dim, device=self.device))
        return self._as_actions(mode[:, 0])

    @torch.no_grad()
    def joint_greedy_act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """pi(o): the joint critic's best of n candidate joint actions (every agent's n execution candidates), centralized."""
        n, k = len(self.agents), self.config.act_candidates
        obs = self._one_step(observations, state)
        inputs = acting_inputs(observations, state, self.config.observations)
        joint_obs = self.encoder.joint({a: np.asarray(inputs[a])[None] for a in self.agents})  # (1, J_o)
        with autocast(self.device, self.bf16):
            rows = obs.expand(n, k, -1)
            candidates = self.perturb(rows, self.vae.decode(rows, self.vae.execution_latents))  # (N, k, W)
            best = self._joint_greedy(self._joint_value(self.q_joint), joint_obs, candidates, k)  # (N, 1, W)
        return self._as_actions(best[:, 0])
