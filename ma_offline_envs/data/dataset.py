"""The multi-agent offline dataset: flat per-agent arrays with episode boundaries.

Transitions are stored flat, one row per environment step, with the next
observation of every row taken from the same episode: the last row of an
episode points at that episode's final observation, never at the next
episode's first one. `terminations` (the episode ended in a terminal state:
do not bootstrap) and `truncations` (time limit: bootstrap) stay separate.

Where the environment reports PettingZoo's ``infos[agent]["action_mask"]``
(Discrete actions), `action_masks` and `next_action_masks` hold each agent's
available actions at s and at s' (bool, one row per transition, like the
observations); they are None for datasets without masks.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from gymnasium import spaces

AgentArrays = dict[str, np.ndarray]


@dataclass(frozen=True)
class TransitionBatch:
    """A minibatch of joint transitions, the same rows for every agent."""

    observations: AgentArrays
    actions: AgentArrays
    rewards: np.ndarray
    next_observations: AgentArrays
    terminations: np.ndarray
    truncations: np.ndarray
    states: np.ndarray
    next_states: np.ndarray
    next_actions: AgentArrays  # the action taken at the next step (SARSA-style targets)
    has_next_action: np.ndarray  # False on an episode's last step, where next_actions is filler
    action_masks: AgentArrays | None = None  # bool (B, n_actions) per agent: the actions available at s; None without masks
    next_action_masks: AgentArrays | None = None  # the same at s' (an episode's last step: the mask at its final observation)

    @property
    def not_done(self) -> np.ndarray:
        """1 - termination as float32: the TD bootstrap mask (truncation still bootstraps)."""
        return 1.0 - self.terminations.astype(np.float32)

    def __len__(self) -> int:
        return len(self.rewards)

    def to_torch(self, device: Any = "cpu") -> TorchBatch:
        """The same batch as torch tensors on `device` (float observations)."""
        import torch

        def tensor(x: np.ndarray, dtype=None):
            return torch.as_tensor(x, dtype=dtype, device=device)

        floats = torch.float32
        return TorchBatch(
            observations={a: tensor(v, floats) for a, v in self.observations.items()},
            actions={a: tensor(v) for a, v in self.actions.items()},
            rewards=tensor(self.rewards, floats),
            next_observations={a: tensor(v, floats) for a, v in self.next_observations.items()},
            not_done=tensor(self.not_done, floats),
            truncations=tensor(self.truncations),
            states=tensor(self.states, floats),
            next_states=tensor(self.next_states, floats),
            next_actions={a: tensor(v) for a, v in self.next_actions.items()},
            has_next_action=tensor(self.has_next_action),
            action_masks=None if self.action_masks is None else {a: tensor(v) for a, v in self.action_masks.items()},
            next_action_masks=None if self.next_action_masks is None else {a: tensor(v) for a, v in self.next_action_masks.items()},
        )


@dataclass(frozen=True)
class TorchBatch:
    """`TransitionBatch` as tensors; `not_done` replaces `terminations`."""

    observations: dict[str, Any]
    actions: dict[str, Any]
    rewards: Any
    next_observations: dict[str, Any]
    not_done: Any
    truncations: Any
    states: Any
    next_states: Any
    next_actions: dict[str, Any]
    has_next_action: Any
    action_masks: dict[str, Any] | None = None  # bool tensors (B, n_actions) per agent; None without masks
    next_action_masks: dict[str, Any] | None = None

    def take(self, rows: Any) -> TorchBatch:
        """The batch of the given rows (a tensor of indices on the batch's device) of every tensor."""

        def pick(value: Any) -> Any:
            if value is None:
                return None
            if isinstance(value, dict):
                return {key: v.index_select(0, rows) for key, v in value.items()}
            return value.index_select(0, rows)

        return TorchBatch(**{f.name: pick(getattr(self, f.name)) for f in fields(self)})


# `MultiAgentDataset.torch_sampler` keeps a dataset up to this size (its NumPy arrays) as tensors too
TORCH_SAMPLER_BYTES = 64 * 2**20


@dataclass(frozen=True)
class Episode:
    """One episode; observations and states have one more row than actions."""

    index: int
    seed: int | None
    behavior: dict[str, str]
    observations: AgentArrays
    actions: AgentArrays
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    states: np.ndarray
    success: bool | None = None  # the environment's "is_success" at the end, where it reports one
    action_masks: AgentArrays | None = None  # bool (len + 1, n_actions) per agent, like observations; None without masks
    agent_rewards: AgentArrays | None = None  # float64 (len,) per agent, where `rewards` is a team-reward rule's; None: all equal

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def episode_return(self) -> float:
        return float(self.rewards.sum())


class NotedEpisodes(list):
    """A recipe's episodes plus notes on how this build went, which the metadata keeps as ``recipe.build_notes``."""

    def __init__(self, episodes: list[Episode], notes: dict[str, Any]):
        super().__init__(episodes)
        self.notes = notes


def normalized_score(metadata: Mapping[str, Any], returns: float | np.ndarray, dataset_id: str) -> float | np.ndarray:
    """100 * (R - random) / (expert - random) from a dataset's metadata.

    Minari keeps `ref_min_score` / `ref_max_score` at the top level only for datasets with a Gymnasium
    environment spec; the copy under `ma_offline_envs.reference_scores` is there for every dataset (SMAX too).
    """
    ours = metadata.get("ma_offline_envs", {}).get("reference_scores", {})
    lo, hi = (metadata.get(k, ours.get(k)) for k in ("ref_min_score", "ref_max_score"))
    if lo is None or hi is None:
        raise ValueError(f"{dataset_id} has no reference scores")
    return 100.0 * (np.asarray(returns) - lo) / (hi - lo)


@dataclass(frozen=True)
class MultiAgentDataset:
    """An offline dataset of a cooperative multi-agent task.

    Build one with `ma_offline_envs.load_dataset(id)`; the constructor takes
    the flat arrays (see the module docstring) and checks their shapes.
    """

    dataset_id: str
    agents: list[str]
    observation_spaces: dict[str, spaces.Space]
    action_spaces: dict[str, spaces.Space]
    state_space: spaces.Space
    observations: AgentArrays
    actions: AgentArrays
    rewards: np.ndarray
    next_observations: AgentArrays
    terminations: np.ndarray
    truncations: np.ndarray
    states: np.ndarray
    next_states: np.ndarray
    episode_starts: np.ndarray  # (num_episodes + 1,) row offsets
    episode_seeds: list[int | None]
    episode_behavior: dict[str, list[str]]  # agent -> label per episode
    metadata: Mapping[str, Any] = field(default_factory=dict)
    action_masks: AgentArrays | None = None  # bool (rows, n_actions) per agent: available actions at s; None without masks
    next_action_masks: AgentArrays | None = None  # the same at s' (same episode)
    agent_rewards: AgentArrays | None = None  # float64 (rows,) per agent where `rewards` is made by a rule (`team_reward`)
    next_actions: AgentArrays = field(init=False, repr=False)  # derived: the next row's action, same episode
    has_next_action: np.ndarray = field(init=False, repr=False)  # derived: False on each episode's last row

    def __post_init__(self) -> None:
        n = len(self.rewards)
        columns = {
            "terminations": self.terminations,
            "truncations": self.truncations,
            "states": self.states,
            "next_states": self.next_states,
        }
        for agent in self.agents:
            columns |= {
                f"observations[{agent}]": self.observations[agent],
                f"actions[{agent}]": self.actions[agent],
                f"next_observations[{agent}]": self.next_observations[agent],
            }
        if (self.action_masks is None) != (self.next_action_masks is None):
            raise ValueError("action_masks and next_action_masks come together (both or neither)")
        if self.action_masks is not None:
            for agent in self.agents:
                columns |= {
                    f"action_masks[{agent}]": self.action_masks[agent],
                    f"next_action_masks[{agent}]": self.next_action_masks[agent],
                }
        for agent in self.agents if self.agent_rewards is not None else ():
            columns[f"agent_rewards[{agent}]"] = self.agent_rewards[agent]
        bad = {name: len(col) for name, col in columns.items() if len(col) != n}
        if bad:
            raise ValueError(f"every column needs {n} rows (one per transition), got {bad}")
        starts = self.episode_starts
        if starts[0] != 0 or starts[-1] != n or np.any(np.diff(starts) <= 0):
            raise ValueError("episode_starts must rise strictly from 0 to the number of transitions")
        # Derived once: the next step's action within the same episode.
        has_next = np.ones(n, dtype=bool)
        has_next[starts[1:] - 1] = False
        next_actions = {}
        for agent in self.agents:
            shifted = np.zeros_like(self.actions[agent])
            shifted[:-1] = self.actions[agent][1:]
            shifted[~has_next] = 0
            next_actions[agent] = shifted
        object.__setattr__(self, "has_next_action", has_next)
        object.__setattr__(self, "next_actions", next_actions)
        if len(self.episode_seeds) != self.num_episodes or any(len(v) != self.num_episodes for v in self.episode_behavior.values()):
            raise ValueError("episode_seeds and episode_behavior need one entry per episode")

    # --- sizes -----------------------------------------------------------
    @property
    def num_episodes(self) -> int:
        return len(self.episode_starts) - 1

    @property
    def num_transitions(self) -> int:
        return len(self.rewards)

    def __len__(self) -> int:
        return self.num_transitions

    @property
    def episode_returns(self) -> np.ndarray:
        return np.add.reduceat(self.rewards.astype(np.float64), self.episode_starts[:-1])

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self.episode_starts)

    @property
    def reference_scores(self) -> dict[str, float]:
        """`ref_min_score` / `ref_max_score` as Minari stores them, plus any others recorded."""
        return dict(self.metadata.get("ma_offline_envs", {}).get("reference_scores", {}))

    def normalized_score(self, returns: float | np.ndarray) -> float | np.ndarray:
        """100 * (R - random) / (expert - random), D4RL's convention, with this dataset's references."""
        return normalized_score(self.metadata, returns, self.dataset_id)

    @property
    def pettingzoo_env_id(self) -> str:
        """The PettingZoo ID of the environment the data came from."""
        env_id = self.metadata.get("ma_offline_envs", {}).get("pettingzoo_env_id")
        if not env_id:
            raise ValueError(f"{self.dataset_id} does not record its PettingZoo environment")
        return str(env_id)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of the environment the data came from (grid size, MuJoCo options, ...)."""
        return dict(self.metadata.get("ma_offline_envs", {}).get("env_kwargs") or {})

    def make_env(self, **overrides: Any) -> Any:
        """The PettingZoo parallel environment the data came from, with its recorded arguments (`overrides` win)."""
        from ma_offline_envs.envs import make_parallel_env

        return make_parallel_env(self.pettingzoo_env_id, **{**self.env_kwargs, **overrides})

    @property
    def episode_success(self) -> np.ndarray | None:
        """Per episode, whether it ended in success (the grid world: reached the goal); None if not recorded."""
        stored = self.metadata.get("ma_offline_envs", {}).get("episode_success")
        return None if stored is None else np.asarray(stored, dtype=bool)

    @property
    def team_reward(self) -> str:
        """How `rewards` comes from the agents' rewards: "equal" (they were equal at every step; datasets that record no
        rule), "sum", "mean" or an agent's name; every agent's own reward is in `agent_rewards` unless "equal"."""
        return str(self.metadata.get("ma_offline_envs", {}).get("team_reward", "equal"))

    @property
    def default_actions(self) -> dict[str, np.ndarray]:
        """Each agent's "do nothing" action (the counterfactual baseline of CAST-BCQ)."""
        stored = self.metadata.get("ma_offline_envs", {}).get("default_actions", {})
        return {a: np.asarray(stored[a], dtype=self.actions[a].dtype) for a in self.agents}

    # --- access ------------------------------------------------------------
    def sample(self, batch_size: int, rng: np.random.Generator) -> TransitionBatch:
        """`batch_size` transitions drawn uniformly with replacement."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        return self.transitions(rng.integers(0, self.num_transitions, size=batch_size))

    def torch_sampler(
        self, batch_size: int, device: Any = "cpu", max_bytes: int = TORCH_SAMPLER_BYTES
    ) -> Callable[[np.random.Generator], TorchBatch]:
        """A function `rng` -> ``self.sample(batch_size, rng).to_torch(device)``: the same draws from `rng`, the same batch.

        A dataset whose arrays take up to `max_bytes` becomes tensors on `device` once (`to_torch`) and
        each batch is indexed from them: a dozen torch calls instead of a NumPy gather and a new tensor
        per array per batch (at grid-world sizes, a tenth of an update's time); a larger one is sampled
        as `sample` does, so that it is never held twice.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        ours = all(getattr(type(self), name) is getattr(MultiAgentDataset, name) for name in ("sample", "transitions", "to_torch"))
        if not ours or self.nbytes > max_bytes:
            return lambda rng: self.sample(batch_size, rng).to_torch(device)
        import torch

        whole = self.to_torch(device)
        device = whole.rewards.device

        def sample(rng: np.random.Generator) -> TorchBatch:
            return whole.take(torch.as_tensor(rng.integers(0, self.num_transitions, size=batch_size), device=device))

        return sample

    @property
    def nbytes(self) -> int:
        """The bytes of the arrays that batches are drawn from."""
        arrays = [self.rewards, self.terminations, self.truncations, self.states, self.next_states, self.has_next_action]
        for group in (self.observations, self.next_observations, self.actions, self.next_actions):
            arrays += group.values()
        for group in (self.action_masks, self.next_action_masks):
            arrays += (group or {}).values()
        return int(sum(np.asarray(a).nbytes for a in arrays))

    def transitions(self, rows: np.ndarray) -> TransitionBatch:
        """The transitions at the given flat row indices."""
        masks, next_masks = self.action_masks, self.next_action_masks
        return TransitionBatch(
            observations={a: v[rows] for a, v in self.observations.items()},
            actions={a: v[rows] for a, v in self.actions.items()},
            rewards=self.rewards[rows],
            next_observations={a: v[rows] for a, v in self.next_observations.items()},
            terminations=self.terminations[rows],
            truncations=self.truncations[rows],
            states=self.states[rows],
            next_states=self.next_states[rows],
            next_actions={a: v[rows] for a, v in self.next_actions.items()},
            has_next_action=self.has_next_action[rows],
            action_masks=None if masks is None else {a: v[rows] for a, v in masks.items()},
            next_action_masks=None if next_masks is None else {a: v[rows] for a, v in next_masks.items()},
        )

    def episode(self, index: int) -> Episode:
        if not -self.num_episodes <= index < self.num_episodes:
            raise IndexError(f"episode {index} out of range for {self.num_episodes} episodes")
        index %= self.num_episodes
        lo, hi = int(self.episode_starts[index]), int(self.episode_starts[index + 1])

        def with_final(rows: np.ndarray, nxt: np.ndarray) -> np.ndarray:
            return np.concatenate([rows[lo:hi], nxt[hi - 1 : hi]])

        return Episode(
            index=index,
            seed=self.episode_seeds[index],
            behavior={a: labels[index] for a, labels in self.episode_behavior.items()},
            observations={a: with_final(self.observations[a], self.next_observations[a]) for a in self.agents},
            actions={a: self.actions[a][lo:hi] for a in self.agents},
            rewards=self.rewards[lo:hi],
            terminations=self.terminations[lo:hi],
            truncations=self.truncations[lo:hi],
            states=with_final(self.states, self.next_states),
            success=None if self.episode_success is None else bool(self.episode_success[index]),
            action_masks=None
            if self.action_masks is None
            else {a: with_final(self.action_masks[a], self.next_action_masks[a]) for a in self.agents},
            agent_rewards=None if self.agent_rewards is None else {a: v[lo:hi] for a, v in self.agent_rewards.items()},
        )

    def episodes(self) -> Iterator[Episode]:
        for i in range(self.num_episodes):
            yield self.episode(i)

    def to_torch(self, device: Any = "cpu") -> TorchBatch:
        """Every transition as one `TorchBatch` of tensors (e.g. for sampling on a GPU)."""
        return self.transitions(np.arange(self.num_transitions)).to_torch(device)

    def __repr__(self) -> str:
        sizes = f"episodes={self.num_episodes}, transitions={self.num_transitions}"
        return f"MultiAgentDataset({self.dataset_id!r}, agents={self.agents}, {sizes})"
